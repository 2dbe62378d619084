"""Render a task's scene offscreen to a PNG: `python -m bitouch_mjx.render --task bi_reorient --out scene.png`."""
from __future__ import annotations

import argparse
import os
import sys

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402


def render_task(task: str, width: int = 960, height: int = 720, seed: int = 0) -> np.ndarray:
    """RGB image (H, W, 3) of the task's scene after a reset."""
    import mujoco

    from bitouch_mjx import envs
    from bitouch_mjx.models.scene import scene_camera

    env = envs.make(task)
    model, data = env.reset_mj_data(seed)
    with mujoco.Renderer(model, height=height, width=width) as r:
        r.update_scene(data, camera=scene_camera())
        return r.render()


PROG = "python -m bitouch_mjx.render"


def build_parser() -> argparse.ArgumentParser:
    from bitouch_mjx.ppo import cli

    p = cli.OneLineParser(prog=PROG, description=__doc__)
    p.add_argument("--task", default="bi_reorient")
    p.add_argument("--out", default="scene.png")
    p.add_argument("--width", type=int, default=960)
    p.add_argument("--height", type=int, default=720)
    p.add_argument("--seed", type=int, default=0)
    return p


def main(argv=None) -> int:
    from bitouch_mjx import envs
    from bitouch_mjx.ppo import cli

    a = build_parser().parse_args(argv)
    try:
        if a.task not in envs.TASKS:
            raise cli.UsageError(f"unknown task {a.task!r}; choose from {', '.join(envs.TASKS)}")
        if a.width <= 0 or a.height <= 0:
            raise cli.UsageError("--width and --height must be positive")
        # Before rendering: a path that cannot take the PNG should not cost the scene's build.
        cli.check_output_path(a.out, "--out", cli.IMAGE_SUFFIXES)
    except cli.UsageError as e:
        return cli.fail(PROG, str(e))
    import imageio.v3 as iio

    iio.imwrite(a.out, render_task(a.task, a.width, a.height, a.seed))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
