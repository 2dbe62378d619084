"""Shared test set-up: a persistent JAX compilation cache outside the repository, so that MJX's slow CPU
compiles are paid once per machine rather than once per run."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
import tiny  # noqa: E402  (the suite's XLA flags)

os.environ.setdefault("XLA_FLAGS", tiny.xla_flags())

import jax  # noqa: E402

from bitouch_mjx.envs import TASKS as _TASKS  # noqa: E402
from bitouch_mjx.ppo import cli  # noqa: E402

cli.use_compilation_cache()  # the CLIs' cache (~/.cache/bitouch_mjx/jax; JAX_COMPILATION_CACHE_DIR moves it)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_collection_modifyitems(config, items):
    """xdist groups: a test_envs test goes with the other tests of its task (they share that task's compiled
    step), a test_gym test with its task's; every other test with the rest of its file (module fixtures:
    compiled models, a trained run)."""
    import pytest

    for item in items:
        module = item.path.name
        if module == "test_envs.py":
            group = next((t for t in _TASKS if t in item.nodeid), module)
        elif module == "test_gym.py":  # one compile per task: spread over the workers
            group = module + next((t for t in _TASKS if t in item.nodeid), "")
        elif module == "test_train_tasks.py":
            group = item.nodeid  # each task's tiny training compiles its own graphs
        else:
            group = module
        item.add_marker(pytest.mark.xdist_group(group))
    # The longest groups first (pyproject's --no-loadscope-reorder keeps this order), so that no worker starts
    # one near the end while the others sit idle: on a cold cache the tiny trainings take 120-260 s each, the
    # notebooks 170 s, test_ppo 140 s, each task's test_envs group 80-140 s (bi_gather's graphs are the
    # largest). Other files keep their order, and every file its own (module fixtures need it).
    first = {"test_train_tasks.py": 0, "test_notebooks.py": 1, "test_envs.py": 2, "test_ppo.py": 3}

    def order(item):
        rank = first.get(item.path.name, len(first))
        return rank, rank in (0, 2) and "bi_gather" not in item.nodeid

    items.sort(key=order)
