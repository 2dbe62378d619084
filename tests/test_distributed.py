"""Training as two processes on JAX's distributed runtime, on localhost with one CPU device each (the CPU
collectives are Gloo's, JAX's default): both end with the same parameters, the env steps are the global
count, and process 0 alone writes the run directory."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fake_env
from tiny import NO_CALLBACK, set_args, TINY_SETTINGS, xla_flags
from bitouch_mjx import train

TESTS_DIR = Path(__file__).resolve().parent
REPO = TESTS_DIR.parent
fake_env.register()

# Each process runs train.main as `python -m bitouch_mjx.train` would, keeping what driver.train returned.
# Gloo listens on the address of the machine's hostname unless told another: here, loopback only.
WORKER = """
import functools, json, sys
import numpy as np
import fake_env
from jax._src import xla_bridge
xla_bridge._jax.make_gloo_tcp_collectives = functools.partial(xla_bridge._jax.make_gloo_tcp_collectives,
                                                              hostname="127.0.0.1")
fake_env.register()
from bitouch_mjx import train
from bitouch_mjx.ppo import driver
results = []
train_once = driver.train


def keep(*args, **kwargs):
    results.append(train_once(*args, **kwargs))
    return results[-1]


driver.train = keep
code = train.main(sys.argv[1:])
if results:
    import jax
    np.savez("params.npz", *[np.asarray(x) for x in jax.tree_util.tree_leaves(results[0].params)])
    with open("result.json", "w") as f:
        json.dump(dict(process=jax.process_index(), processes=jax.process_count(), env_steps=results[0].env_steps), f)
sys.exit(code)
"""
TIMEOUT_S = 240  # each process; both compile the training step, 30-100 s on a 2-core CPU


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _gloo_takes_a_hostname() -> bool:
    from jax._src import xla_bridge

    make = getattr(getattr(xla_bridge, "_jax", None), "make_gloo_tcp_collectives", None)
    return "hostname" in (getattr(make, "__doc__", None) or "")


needs_loopback_gloo = pytest.mark.skipif(not _gloo_takes_a_hostname(),
                                         reason="this jaxlib's Gloo collectives cannot be held to 127.0.0.1")


def _run_two(tmp_path: Path, argv: list[str]) -> list[subprocess.CompletedProcess]:
    """Processes 0 and 1 of one run, each in its own working directory (tmp_path/p0, p1), as on two hosts."""
    port = _free_port()
    env = dict(os.environ, XLA_FLAGS=xla_flags(), JAX_PLATFORMS="cpu",
               JAX_COORDINATOR_BIND_ADDRESS=f"127.0.0.1:{port}",  # not JAX's default of every interface
               # No compilation cache: JAX writes it from process 0 alone, so process 0 would load what process 1
               # compiles, and Gloo gives a process 30 s to reach a collective that another is waiting at.
               JAX_COMPILATION_CACHE_DIR="",
               PYTHONPATH=os.pathsep.join([str(TESTS_DIR), str(REPO), os.environ.get("PYTHONPATH", "")]))
    procs = []
    for rank in (0, 1):
        cwd = tmp_path / f"p{rank}"
        cwd.mkdir()
        flags = ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(rank)]
        procs.append(subprocess.Popen([sys.executable, "-c", WORKER, *flags, *argv], cwd=cwd, env=env, text=True,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    try:
        outs = [p.communicate(timeout=TIMEOUT_S) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return [subprocess.CompletedProcess(p.args, p.returncode, out, err) for p, (out, err) in zip(procs, outs)]


@needs_loopback_gloo
def test_two_processes_train_one_run_to_the_same_parameters(tmp_path):
    argv = ["--task", fake_env.FAKE_TASK, "--num-envs", "8", "--num-timesteps", "2048", "--image-size", "16",
            "--logdir", "run", "--no-progress",
            # No evaluation: process 0 alone would compile and run it between epochs (see the Gloo note above).
            *set_args([*TINY_SETTINGS, NO_CALLBACK, "num_eval_episodes=0"])]
    first, second = _run_two(tmp_path, argv)
    assert first.returncode == 0 and second.returncode == 0, first.stderr[-3000:] + second.stderr[-3000:]
    results = [json.loads((tmp_path / f"p{rank}" / "result.json").read_text()) for rank in (0, 1)]
    assert [r["process"] for r in results] == [0, 1] and all(r["processes"] == 2 for r in results)
    # 8 x 4 trajectories of 8 steps per update, 4 updates in each of 2 epochs: the steps of both processes.
    assert [r["env_steps"] for r in results] == [2048, 2048]
    params = [np.load(tmp_path / f"p{rank}" / "params.npz") for rank in (0, 1)]
    assert len(params[0].files) > 4 and params[0].files == params[1].files
    for name in params[0].files:
        np.testing.assert_array_equal(params[0][name], params[1][name])
    # Process 0 alone writes the run and reports it.
    run = tmp_path / "p0" / "run"
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [f"{1024:012d}", f"{2048:012d}"]
    config = json.loads((run / "config.json").read_text())
    assert config["processes"] == 2 and config["devices"] == 1
    assert sorted(p.name for p in (tmp_path / "p1").iterdir()) == ["params.npz", "result.json"]
    assert "done: 2,048 env steps" in first.stdout and "in each of 2 processes" in first.stdout
    assert "training" not in second.stdout and "done:" not in second.stdout  # Gloo's own lines aside


@needs_loopback_gloo
def test_num_envs_the_global_device_count_does_not_divide_is_one_line_on_every_process(tmp_path):
    for proc in _run_two(tmp_path, ["--task", fake_env.FAKE_TASK, "--num-envs", "7", "--logdir", "run"]):
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-3000:]
        assert "not divisible by the 2 devices of 2 processes" in lines[0]
    assert not (tmp_path / "p0" / "run").exists() and not (tmp_path / "p1" / "run").exists()


@pytest.mark.parametrize("argv, message", [
    (["--coordinator", "127.0.0.1:1"], "--num-processes, --process-id missing"),
    (["--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "2"], "must be below --num-processes 2"),
    (["--num-processes", "0"], "must be positive"),
], ids=["partial", "id-too-large", "zero-processes"])
def test_incomplete_distributed_flags_are_one_line_and_exit_2(argv, message, capsys, tmp_path):
    try:
        code = train.main(["--task", fake_env.FAKE_TASK, "--logdir", str(tmp_path / "run"), *argv])
    except SystemExit as e:  # argparse's own errors
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and message in err
    assert not (tmp_path / "run").exists()
