"""How long a control step waits for its camera frames: each camera read in turn with `fresh_frame` on the
capture itself, against the same reads on `camera.BackgroundCapture` (a benchmark: prints numbers).

    python benchmarks/camera_wait.py [--fps 30] [--cameras 3] [--steps 50]

The cameras are simulated: each delivers a frame at its own rate with its own phase, and a read blocks until
the next one (as a V4L2 capture does once its one buffered frame has been dropped by grab()). The loop asks
for every camera's frame once a 100 ms period, as the robot loop does (two TacTips and the overhead camera).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from bitouch_mjx.deploy import camera

SIZE = (640, 480)


class SimulatedCamera:
    def __init__(self, fps: float, phase: float):
        self.period, self.t0 = 1.0 / fps, time.monotonic() + phase / fps
        self.frame = np.zeros(SIZE[::-1], np.uint8)

    def isOpened(self):  # noqa: N802 - cv2's name
        return True

    def set(self, *args):
        return True

    def grab(self):  # drops the buffered frame: at once
        return True

    def read(self):  # the next frame: wait for it
        now = time.monotonic()
        time.sleep(self.period - (now - self.t0) % self.period)
        return True, self.frame

    def release(self):
        pass


def step_waits(captures, steps: int) -> np.ndarray:
    waits, tick = [], time.monotonic()
    for _ in range(steps):
        start = time.monotonic()
        for capture in captures:
            camera.fresh_frame(capture, SIZE)
        waits.append(time.monotonic() - start)
        tick += 0.1
        time.sleep(max(0.0, tick - time.monotonic()))
    return 1e3 * np.asarray(waits)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--cameras", type=int, default=3)
    p.add_argument("--steps", type=int, default=50)
    args = p.parse_args()
    rng = np.random.default_rng(0)
    phases = rng.uniform(0, 1, args.cameras)
    print(f"{args.cameras} cameras at {args.fps:g} fps, {args.steps} steps of 100 ms")
    plain = step_waits([SimulatedCamera(args.fps, ph) for ph in phases], args.steps)
    background = [camera.BackgroundCapture(SimulatedCamera(args.fps, ph)) for ph in phases]
    time.sleep(0.2)
    threaded = step_waits(background, args.steps)
    for capture in background:
        capture.release()
    for name, w in (("read in turn", plain), ("background threads", threaded)):
        print(f"{name:20s} wait per step: mean {w.mean():5.1f} ms, p95 {np.percentile(w, 95):5.1f} ms, max {w.max():5.1f} ms")


if __name__ == "__main__":
    main()
