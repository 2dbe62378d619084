"""Checkpoints: Orbax params plus the run's config as JSON; loading rebuilds the network from the config.

Layout of a run's logdir:

    LOGDIR/config.json                      the run: task, ppo config, env overrides, network, obs sizes
    LOGDIR/config.until-000000409600.json   a resumed run's earlier config, used up to that step
    LOGDIR/checkpoints/000000409600/        one checkpoint per epoch, named by cumulative env steps
        params/                             Orbax pytree: normalizer statistics, policy, value params
        config.json                         the run's config plus "step" (the checkpoint is self-contained)

brax's own `checkpoint.load_policy` does not work with these networks (docs/reference.md §8), so `load` builds
the networks from the saved config, makes a template of the parameters by initialising them, and casts
the restored arrays onto it.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import logging
import re
import sys
import warnings
from pathlib import Path
from typing import Any, Callable

import flax.serialization
import jax
import numpy as np
import orbax.checkpoint as ocp
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import networks as ppo_networks

from bitouch_mjx.ppo import networks

CONFIG_NAME = "config.json"
PARAMS_NAME = "params"
CHECKPOINTS_DIR = "checkpoints"
_STEP_DIR = re.compile(r"^\d+$")
_NETWORK_KEYS = ("task", "network", "observation_size", "action_size", "normalize_observations")
RUN_KEYS = ("ppo", "env_config")  # what training and evaluation read besides the network
# Env config keys that change what the policy observes. A run keeps its own value of each (its saved env
# config's) where its overrides do not name it, so a later change of the default does not hand an older
# policy an observation its network was not built for.
OBSERVATION_KEYS = ("goal_in_tcp_frame", "tactip")


class CheckpointError(ValueError):
    """A path that is not a checkpoint or a run directory, or a checkpoint that does not fit."""


@dataclasses.dataclass
class Checkpoint:
    path: Path
    config: dict[str, Any]  # the run config saved with the checkpoint (JSON types)
    params: tuple[Any, Any, Any]  # (normalizer statistics, policy params, value params), brax's layout
    networks: ppo_networks.PPONetworks

    @property
    def step(self) -> int:
        return int(self.config.get("step", 0))

    def make_policy(self, deterministic: bool = True) -> Callable:
        """brax-style policy(obs, key) -> (action, extras) for batched observations (not jitted)."""
        return ppo_networks.make_inference_fn(self.networks)(self.params, deterministic=deterministic)


def build_networks(run_config: dict[str, Any]) -> ppo_networks.PPONetworks:
    """The PPO networks described by a run config (observation sizes, action size, network section)."""
    normalize = running_statistics.normalize if run_config["normalize_observations"] else (lambda x, y: x)
    obs_size = {k: tuple(v) for k, v in run_config["observation_size"].items()}
    return networks.make_ppo_networks(obs_size, int(run_config["action_size"]), preprocess_observations_fn=normalize,
                                      **networks.normalised_network_config(run_config["network"]))


def initial_params(run_config: dict[str, Any], key: jax.Array, nets: ppo_networks.PPONetworks | None = None):
    """(normalizer, policy, value) of an untrained agent of the run's networks, as brax initialises them:
    empty running statistics and freshly initialised weights."""
    nets = nets or build_networks(run_config)
    obs_size = {k: tuple(v) for k, v in run_config["observation_size"].items()}
    stats_shapes = {k: specs.Array(s[-1:], np.dtype("float32")) for k, s in obs_size.items()
                    if not k.startswith("pixels/")}
    key_policy, key_value = jax.random.split(key)
    return (running_statistics.init_state(stats_shapes), nets.policy_network.init(key_policy),
            nets.value_network.init(key_value))


def params_template(run_config: dict[str, Any], nets: ppo_networks.PPONetworks | None = None):
    """(normalizer, policy, value) with the structure, shapes and dtypes of saved ones (abstract leaves)."""
    nets = nets or build_networks(run_config)
    return jax.eval_shape(lambda key: initial_params(run_config, key, nets), jax.random.PRNGKey(0))


def save(ckpt_dir: str | Path, params: tuple[Any, Any, Any], run_config: dict[str, Any]) -> Path:
    """Write params (Orbax) and run_config (JSON) into ckpt_dir, which must not exist yet."""
    ckpt_dir = Path(ckpt_dir).absolute()
    if ckpt_dir.exists():
        raise CheckpointError(f"checkpoint {ckpt_dir} already exists; not overwriting it")
    ckpt_dir.mkdir(parents=True)
    save_arrays(ckpt_dir / PARAMS_NAME, tuple(params))
    # Written last and renamed into place: a checkpoint with its config.json is whole (list_checkpoints).
    tmp = ckpt_dir / f".{CONFIG_NAME}.tmp"
    tmp.write_text(json.dumps(run_config, indent=2, sort_keys=True))
    tmp.replace(ckpt_dir / CONFIG_NAME)
    return ckpt_dir


def read_config(ckpt_dir: str | Path, also: tuple[str, ...] = ()) -> dict[str, Any]:
    """A checkpoint's config.json; CheckpointError if it is unreadable or lacks the keys that rebuild its
    network, or those in `also`."""
    path = Path(ckpt_dir) / CONFIG_NAME
    try:
        config = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"cannot read {path}: {e}") from None
    keys = _NETWORK_KEYS + tuple(also)
    missing = [k for k in keys if k not in config] if isinstance(config, dict) else list(keys)
    if missing:
        raise CheckpointError(f"{path} is not a run config (no {', '.join(missing)})")
    return with_current_names(config)


def with_current_names(run_config: dict[str, Any]) -> dict[str, Any]:
    """A run config whose env keys have today's names and units (envs.RENAMED_KEYS)."""
    from bitouch_mjx import envs

    return {**run_config, **{k: envs.renamed(run_config[k]) for k in ("env_overrides", "env_config") if k in run_config}}


def run_env_overrides(run_config: dict[str, Any], default=None) -> dict[str, Any]:
    """The env overrides a run trained with, plus its saved value of each OBSERVATION_KEYS key, and of each
    key whose default has changed since (envs.former_defaults; dotted keys into sections) where that value
    is not today's default (`default`: the task's default config, if built already): the former default where
    the saved config lacks the key."""
    from bitouch_mjx import envs

    run_config = with_current_names(run_config)
    overrides = copy.deepcopy(dict(run_config.get("env_overrides", {})))
    saved = run_config.get("env_config", {})
    for key in OBSERVATION_KEYS:
        if key in saved and key not in overrides:
            overrides[key] = saved[key]
    try:
        former, default = envs.former_defaults(run_config["task"]), default or envs.default_config(run_config["task"])
    except (KeyError, ValueError):  # a task that is not one of the project's (e.g. registered by a test)
        return overrides
    default = default.to_dict()
    for key, old in former.items():
        *parents, leaf = key.split(".")
        value = _at(saved, parents)
        value = value[leaf] if isinstance(value, dict) and leaf in value else old
        node = _at(overrides, parents)
        if isinstance(node, dict) and leaf in node:
            continue  # the run's own override
        if _same(value, _at(default, [*parents, leaf])):
            continue
        node = overrides
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return overrides


def _at(tree: Any, path: list[str]) -> Any:
    for part in path:
        tree = tree.get(part) if isinstance(tree, dict) else None
    return tree


def _same(a: Any, b: Any) -> bool:
    as_list = lambda x: list(x) if isinstance(x, (list, tuple)) else x  # noqa: E731  (JSON lists, config tuples)
    return as_list(a) == as_list(b)


def start_step(run_config: dict) -> int:
    """The step a run started at: its config's start_step, else (a run written before that key existed) the
    name of the checkpoint it resumed from."""
    if "start_step" in run_config:
        return int(run_config["start_step"])
    name = Path(run_config.get("resumed_from") or "").name
    return int(name) if name.isdigit() else 0


def check_logdir(logdir: str | Path, restored_step: int | None) -> None:
    """Refuse a logdir whose files a run would mix with its own: a checkpoint itself, a run's dir holding
    checkpoints when not resuming, or (a fork from an earlier checkpoint) checkpoints past the restored
    step, whose names the new run's would take."""
    logdir = Path(logdir)
    if (logdir / PARAMS_NAME).is_dir():
        raise CheckpointError(f"logdir {logdir} is a checkpoint, not a run directory; pass another --logdir")
    found = list_checkpoints(logdir)
    if found and restored_step is None:
        raise CheckpointError(f"logdir {logdir} already holds checkpoints; pass --resume or another --logdir")
    later = [p for p in found if restored_step is not None and int(p.name) > restored_step]
    if later:
        raise CheckpointError(f"logdir {logdir} holds checkpoints past step {restored_step} (latest {later[-1].name}); "
                              f"pass --logdir for a run from that earlier checkpoint")


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """A run's checkpoints, oldest first."""
    root = Path(run_dir) / CHECKPOINTS_DIR
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.is_dir() and _STEP_DIR.match(p.name) and (p / PARAMS_NAME).is_dir()
             and (p / CONFIG_NAME).is_file()]
    return sorted(found, key=lambda p: int(p.name))


def resolve(path: str | Path) -> Path:
    """A checkpoint dir given itself or a run's logdir (its latest checkpoint)."""
    path = Path(path)
    if (path / PARAMS_NAME).is_dir() and (path / CONFIG_NAME).is_file():
        return path
    found = list_checkpoints(path)
    if found:
        return found[-1]
    if not path.exists():
        raise CheckpointError(f"no such checkpoint or run directory: {path}")
    raise CheckpointError(f"{path} holds no checkpoint (expected {PARAMS_NAME}/ and {CONFIG_NAME}, "
                          f"or {CHECKPOINTS_DIR}/<step>/)")


def save_arrays(path: Path, tree: Any) -> None:
    """A pytree of arrays (Flax params, normaliser state) as an Orbax checkpoint of numpy arrays at `path`."""
    with _local_checkpointer() as checkpointer:
        checkpointer.save(path, jax.tree_util.tree_map(
            np.asarray, flax.serialization.to_state_dict(jax.device_get(tree))))


def _local_checkpointer() -> ocp.Checkpointer:
    """Orbax's PyTree checkpointer for this process alone. By default Orbax waits at a barrier for every
    process of a distributed run, but process 0 alone saves (brax calls policy_params_fn there) and each
    process reads on its own, so the default would wait forever."""
    me = jax.process_index()
    options = ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})
    return ocp.Checkpointer(ocp.PyTreeCheckpointHandler(multiprocessing_options=options),
                            multiprocessing_options=options)


def restore_arrays(params_dir: Path):
    """What save_arrays wrote, as a state dict of numpy arrays (on the host, whatever device saved it)."""
    absl_logger = logging.getLogger("absl")
    level = absl_logger.level
    absl_logger.setLevel(logging.ERROR)  # Orbax warns of a damaged file before it raises; the raise is reported
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _without_closed_loop_reports(previous_hook)
    # The same abandoned reads can also end as asyncio tasks whose error nobody retrieves, which asyncio logs
    # with a traceback when they are collected, during the restore or after it: drop those naming this directory.
    abandoned = _AbandonedReads(str(Path(params_dir).resolve()))
    logging.getLogger("asyncio").addFilter(abandoned)
    try:
        with _local_checkpointer() as checkpointer:
            restored = _restore(checkpointer, params_dir)
    finally:
        absl_logger.setLevel(level)
    sys.unraisablehook = previous_hook  # a whole read leaves no reads behind; a failed one keeps both filters
    logging.getLogger("asyncio").removeFilter(abandoned)
    return restored


def _without_closed_loop_reports(previous):
    """When a restore fails, the reads Orbax abandoned finish on TensorStore's threads, during the restore or
    after it, and each reports 'Event loop is closed' through sys.unraisablehook: a traceback apiece, noise
    beside the one error the caller reports. This hook drops those, and only those."""

    def hook(report):
        if isinstance(report.exc_value, RuntimeError) and "Event loop is closed" in str(report.exc_value):
            return
        previous(report)

    return hook


class _AbandonedReads(logging.Filter):
    """asyncio's 'Task exception was never retrieved' records of reads under one directory."""

    def __init__(self, path: str):
        super().__init__()
        self.path = path

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        return not (text.startswith("Task exception was never retrieved") and self.path in text)


def _restore(checkpointer, params_dir: Path):
    try:
        metadata = checkpointer.metadata(params_dir)
        metadata = getattr(metadata, "item_metadata", metadata)
        restore_args = jax.tree_util.tree_map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), metadata)
        return checkpointer.restore(params_dir, ocp.args.PyTreeRestore(restore_args=restore_args))
    except (AttributeError, TypeError):  # an Orbax without this API: plain restore
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return checkpointer.restore(params_dir)


def load(path: str | Path, also: tuple[str, ...] = (), config: dict[str, Any] | None = None) -> Checkpoint:
    """Load a checkpoint (or a run's latest) by rebuilding its networks from the saved config (which must
    also hold the keys in `also`; `config`: that config, read already)."""
    ckpt_dir = resolve(path)
    config = config if config is not None else read_config(ckpt_dir, also)
    nets = build_networks(config)
    template = params_template(config, nets)
    params_dir = (ckpt_dir / PARAMS_NAME).absolute()
    if not any(params_dir.iterdir()):
        raise CheckpointError(f"checkpoint {ckpt_dir} has an empty {PARAMS_NAME}/ (an interrupted save or copy?)")
    try:
        raw = restore_arrays(params_dir)
    except Exception as e:  # noqa: BLE001 - Orbax and TensorStore raise OSError, ValueError, ... for bad files
        first = (str(e).strip().splitlines() or [""])[0][:200]
        raise CheckpointError(f"cannot read the parameters in {params_dir} (incomplete or damaged?): "
                              f"{type(e).__name__}: {first}") from None

    def cast(t, x):
        x = np.asarray(x)
        if x.shape != tuple(t.shape):
            raise CheckpointError(f"checkpoint {ckpt_dir} does not fit its config: array of shape {x.shape} "
                                  f"where the network has {t.shape}")
        dtype = t.dtype
        if dtype == np.float64 and not jax.config.jax_enable_x64:
            dtype = np.float32  # e.g. the normalizer's std_eps, a Python float when initialised
        return x.astype(dtype)

    template_state = flax.serialization.to_state_dict(template)
    try:
        restored_state = jax.tree_util.tree_map(cast, template_state, raw)
    except ValueError as e:
        if isinstance(e, CheckpointError):
            raise
        raise CheckpointError(f"checkpoint {ckpt_dir} does not fit its config: {e}") from None
    params = flax.serialization.from_state_dict(template, restored_state)
    return Checkpoint(path=ckpt_dir, config=config, params=tuple(params), networks=nets)


def load_policy(path: str | Path, deterministic: bool = True) -> tuple[Callable, dict[str, Any]]:
    """(jitted policy(obs, key) -> (action, extras), run config). Observations may be batched or single."""
    ckpt = load(path)
    policy = ckpt.make_policy(deterministic=deterministic)
    return jax.jit(policy), ckpt.config
