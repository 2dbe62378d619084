"""The package as a user installs it: build the wheel, install it (no -e) into a fresh venv and, from an empty
directory outside the repository, make each task, run a few env steps and render the scene.

    .venv/bin/python .ci/wheel_check.py [--keep]

Run by .ci/run after the test suite, not inside it (it installs a whole stack). Fast where it can be: the
wheel is built from a copy of the checkout's files (a stale build/ cannot leak into it), the venv gets no pip
of its own (this interpreter's pip installs into it), the dependencies are pinned to the versions of the
venv running this (`pip freeze`) and installed from wheels kept in ~/.cache/bitouch_mjx/wheels (downloaded
on the first run), and the env steps are tests/test_envs.py's bi_reorient rollout, whose programs
`make test` has left in JAX's persistent cache. Exit 0 when every check passes, 1 otherwise, with one line
saying which failed.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MJCF = ("bitouch_mjx/assets/mjcf/mg400.xml", "bitouch_mjx/assets/mjcf/tactip.xml")
# pip caches no download on this kind of machine, so the dependencies' wheels are kept here between runs,
# and the venv installs from them without asking an index.
WHEELS = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "bitouch_mjx" / "wheels"

# Runs in the fresh venv, from an empty directory, with the repository's path in argv[1].
SMOKE = r'''
import sys, sysconfig, time
from pathlib import Path

repo = Path(sys.argv[1]).resolve()
site = Path(sysconfig.get_paths()["purelib"]).resolve()
for entry in sys.path:
    if entry and Path(entry).resolve().is_relative_to(repo):
        sys.exit(f"the repository is on sys.path: {entry}")

import jax
import jax.numpy as jnp
import numpy as np

import bitouch_mjx
from bitouch_mjx import envs
from bitouch_mjx.envs.wrappers import wrap_for_training
from bitouch_mjx.models import scene
from bitouch_mjx.observation import TACTILE_KEY
from bitouch_mjx.ppo import cli, evaluation

if not Path(bitouch_mjx.__file__).resolve().is_relative_to(site):
    sys.exit(f"bitouch_mjx imported from {bitouch_mjx.__file__}, not from the venv's {site}")
if not Path(str(scene.ASSETS)).resolve().is_relative_to(site):
    sys.exit(f"the MJCF files are read from {scene.ASSETS}, not from the installed package")
print("bitouch_mjx from", bitouch_mjx.__file__)
cli.use_compilation_cache()

t = time.perf_counter()
made = {task: envs.make(task, image_size=32) for task in envs.TASKS}
print(f"made {', '.join(made)} in {time.perf_counter() - t:.1f} s")

# tests/test_envs.py's rollout shapes (image_size 32, 4 envs, episodes of 25 steps): the same programs,
# so that they come from JAX's persistent cache once the suite has run.
t = time.perf_counter()
env = made["bi_reorient"]
wrapped = wrap_for_training(env, episode_length=25)
reset, step = jax.jit(wrapped.reset), jax.jit(wrapped.step)
state = reset(jax.random.split(jax.random.PRNGKey(0), 4))
first = state
for _ in range(3):
    state = step(state, jnp.zeros((4, env.action_size), jnp.float32))
jax.block_until_ready(state)
if not np.all(np.asarray(state.info["steps"]) == 3) or not np.isfinite(np.asarray(state.reward)).all():
    sys.exit(f"3 env steps: steps {np.asarray(state.info['steps'])}, reward {np.asarray(state.reward)}")
tactile = np.asarray(state.obs[TACTILE_KEY])
if tactile.shape != (4, 2, 32, 32):
    sys.exit(f"tactile images of shape {tactile.shape}")
print(f"bi_reorient: reset and 3 steps of 4 envs in {time.perf_counter() - t:.1f} s (compiles included)")

t = time.perf_counter()
one = lambda s: jax.tree.map(lambda x: x[0], s)
frames = evaluation.scene_render_fn(env, height=48, width=64)([one(first), one(state)])
if len(frames) != 2 or frames[0].shape != (48, 64, 3) or frames[0].std() == 0:
    sys.exit(f"scene rendering: {len(frames)} frames, shape {frames[0].shape}, std {frames[0].std()}")
import imageio.v3 as iio
iio.imwrite("scene.png", frames[-1])
print(f"rendered the scene ({frames[-1].shape}) in {time.perf_counter() - t:.1f} s")
'''


def run(cmd, what: str, **kwargs) -> float:
    """Runs cmd; returns its seconds, or exits 1 saying `what` failed."""
    t = time.perf_counter()
    done = subprocess.run([str(c) for c in cmd], **kwargs)
    if done.returncode != 0:
        print(f"wheel check: {what} failed (exit {done.returncode})", file=sys.stderr)
        sys.exit(1)
    return time.perf_counter() - t


def copy_checkout(dest: Path):
    """The files a clone of this checkout has (tracked, plus new ones git does not ignore), as they are now."""
    listed = subprocess.run(["git", "-C", REPO, "ls-files", "-z", "-c", "-o", "--exclude-standard"],
                            capture_output=True)
    if listed.returncode != 0:
        print(f"wheel check: {REPO} is not a git checkout", file=sys.stderr)
        sys.exit(1)
    for rel in filter(None, listed.stdout.decode().split("\0")):
        src = REPO / rel
        if src.is_file():  # a tracked file deleted in the work tree is skipped
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def pinned_versions(path: Path) -> bool:
    """Writes this interpreter's installed versions (name==version, bitouch_mjx left out) as pip constraints."""
    out = subprocess.run([sys.executable, "-m", "pip", "freeze", "--exclude-editable", "--exclude", "bitouch_mjx"],
                         capture_output=True, text=True)
    lines = [line for line in out.stdout.splitlines() if "==" in line and " @ " not in line]
    path.write_text("\n".join(lines) + "\n")
    return bool(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--keep", action="store_true", help="keep the temporary directory (its path is printed)")
    args = p.parse_args(argv)
    sys.stdout.reconfigure(line_buffering=True)  # its lines in order with the commands' own in a CI log
    start = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="bitouch_wheel_"))
    try:
        src, dist, venv, work = tmp / "src", tmp / "dist", tmp / "venv", tmp / "work"
        work.mkdir()
        copy_checkout(src)
        s = run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", dist, src], "building the wheel")
        wheel = next(dist.glob("bitouch_mjx-*.whl"))
        names = set(zipfile.ZipFile(wheel).namelist())
        missing = [m for m in MJCF if m not in names]
        if missing:
            print(f"wheel check: {wheel.name} lacks {', '.join(missing)}", file=sys.stderr)
            return 1
        if any(n.startswith(("policies/", "tests/", "assets/")) for n in names):
            print(f"wheel check: {wheel.name} holds files outside the package", file=sys.stderr)
            return 1
        print(f"wheel check: built {wheel.name} in {s:.1f} s")

        t = time.perf_counter()
        run([sys.executable, "-m", "venv", "--without-pip", venv], "creating the venv")
        python = venv / "bin" / "python"
        constraints = tmp / "constraints.txt"
        pin = ["-c", constraints] if pinned_versions(constraints) else []
        pip = [sys.executable, "-m", "pip"]
        # --no-compile: byte-compiling every installed module costs 30 s; Python compiles what it imports.
        install = [*pip, "--python", python, "install", "-qq", "--no-compile", *pin]
        offline = [*install, "--no-index", "--find-links", WHEELS, wheel]
        if subprocess.run([str(c) for c in offline], capture_output=True).returncode != 0:
            print(f"wheel check: downloading the dependencies into {WHEELS}")
            run([*pip, "download", "-qq", *pin, "-d", WHEELS, wheel], "downloading the dependencies")
            for own in WHEELS.glob("bitouch_mjx-*"):
                own.unlink()  # the wheel under test is given by path; an old copy has no place there
            run(offline, "installing the wheel")
        print(f"wheel check: a fresh venv with the wheel and its dependencies in {time.perf_counter() - t:.1f} s"
              f"{' (versions pinned to this venv)' if pin else ''}")

        env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
        env.setdefault("MUJOCO_GL", "egl")
        s = run([python, "-I", "-c", SMOKE, REPO], "the installed package's smoke run", cwd=work, env=env)
        print(f"wheel check: the smoke run took {s:.1f} s")
    finally:
        if args.keep:
            print(f"wheel check: kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"wheel check: passed in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
