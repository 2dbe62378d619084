"""The robot's control loop: tactile images and arm poses in, one TCP target per arm out, at 10 Hz.

Each step does what env.step and the env's observation do in training, in the same order:

    images  = the rig's two tactile images (real: preprocessed, then the GAN) at the policy's size
    proprio = both arms' TCP features (measured) + the goal tracker's goal (deploy.goals)
    action  = policy(images, proprio)                   # NumpyPolicy, its deterministic action
    target  = bridge.integrate(target, action)          # from the last target, clamped to the workspace
    rig.act(action, bridge.dobot_poses(target))         # real: one queued MovL per arm; sim: env.step
    ... wait for the next tick, measure, tracker.update(measured TCPs, object poses)

`run` returns the log of every step taken, whatever stopped it: the task's success or failure as the
tracker reads it (a success read from the TCPs' estimate only where the tracker trusts it), `max_steps`,
the arms straying from their targets (or measured at a non-finite pose), Ctrl-C, SIGTERM (as
KeyboardInterrupt) or any error (then in `log.error`). Then, on every one of those paths, it calls the
rig's stop() (real: both arms stopped and their queues cleared, deploy.rigs.RealRig.stop) and keeps what
did not confirm in `log.stop_notes`. `save_log` writes the log. A rig is anything with poses(), images(),
act(), and optionally stop(): see deploy.rigs.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path
from typing import Callable

import numpy as np

from bitouch_mjx.deploy import goals as goals_lib
from bitouch_mjx.deploy.arms import ArmBridge, arm_features
from bitouch_mjx.envs.geometry import wrap_angle
from bitouch_mjx.observation import PROPRIO_KEY, TACTILE_KEY


def resize(images: np.ndarray, size: int) -> np.ndarray:
    """(2, H, W) → (2, size, size) by area averaging (cv2.INTER_AREA), as the real frames are shrunk."""
    if images.shape[-1] == size and images.shape[-2] == size:
        return images
    import cv2

    return np.stack([cv2.resize(np.asarray(im, np.float32), (size, size), interpolation=cv2.INTER_AREA)
                     for im in images])


@dataclasses.dataclass
class Log:
    """Per control step: what the policy saw and did, and the measurements after it."""
    task: str
    tactile: list = dataclasses.field(default_factory=list)  # (2, s, s) the policy's input
    proprio: list = dataclasses.field(default_factory=list)
    action: list = dataclasses.field(default_factory=list)
    target_world: list = dataclasses.field(default_factory=list)  # (2, 4) the TCP targets sent
    measured_task: list = dataclasses.field(default_factory=list)  # (2, 4) the TCPs after the step
    objects: list = dataclasses.field(default_factory=list)  # (n_obj, 4) the object poses the tracker was given
    # (n_obj,) steps since each object was last seen, 0 for measured this step; from a tracker that holds poses
    # (aruco.ObjectTracker's `missed`), else empty
    objects_missed: list = dataclasses.field(default_factory=list)
    compute_s: list = dataclasses.field(default_factory=list)  # the loop's own work a step, rig calls excluded
    overruns: int = 0  # steps that took longer than the period (the next then waited a whole period)
    metrics: dict = dataclasses.field(default_factory=dict)  # the env's eval metrics on `objects`, at the end
    metrics_measured: bool = True  # False where `objects` is a TCP estimate the task's tracker does not trust
    success: bool = False
    stopped_by: str = ""
    error: BaseException | None = None  # what stopped the run, if not the loop itself
    stop_notes: list = dataclasses.field(default_factory=list)  # the rig's stop: what did not confirm
    stop_s: float = 0.0  # how long the rig's stop took

    def __len__(self):
        return len(self.action)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(getattr(self, k), np.float32) for k in
               ("tactile", "proprio", "action", "target_world", "measured_task", "objects", "compute_s")}
        out["objects_missed"] = np.asarray(self.objects_missed, np.int32)
        out.update(task=np.asarray(self.task), success=np.asarray(self.success), stopped_by=np.asarray(self.stopped_by),
                   overruns=np.asarray(self.overruns), stop_notes=np.asarray(self.stop_notes, dtype=str),
                   stop_s=np.asarray(self.stop_s))
        out.update({f"metric_{k}": np.asarray(v) for k, v in self.metrics.items()})
        return out


def save_log(log: Log, path: str | Path) -> Path:
    """The log as one .npz, written next to `path` and then moved there, so a crash leaves no half file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial.npz")
    try:
        np.savez_compressed(tmp, **log.arrays())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


class ControlLoop:
    def __init__(self, policy, bridge: ArmBridge, rig, tracker_factory: Callable, *,
                 translate: Callable | None = None, objects: Callable | None = None, period_s: float = 0.1,
                 max_tracking_error: tuple[float, float] | None = None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        """policy: NumpyPolicy-like (obs dict → action); tracker_factory(tcp_task) → the episode's
        GoalTracker; translate: real-to-sim images (B, H, W) → (B, H', W') or None (sim images);
        objects(tcp_task, tracker) → (n_obj, 4) object poses, default tracker.estimate; period_s: the
        control period, the env's ctrl_dt_s on the robot (0: no waiting, as against the simulator);
        max_tracking_error: (mm, degrees) a measured TCP may be from its target before the run stops."""
        if not (math.isfinite(period_s) and period_s >= 0):
            raise ValueError(f"the control period must be a finite number of seconds ≥ 0, got {period_s}")
        self.policy, self.bridge, self.rig = policy, bridge, rig
        self.env = bridge.env
        self.tracker_factory, self.translate = tracker_factory, translate
        self.tracked = objects is not None
        self.objects = objects or (lambda tcp, tracker: tracker.estimate(tcp))
        self.period_s, self.max_tracking_error = float(period_s), max_tracking_error
        self.clock, self.sleep = clock, sleep
        self.image_size = int(self.env.config.image_size)

    def prepare(self, images) -> np.ndarray:
        """The rig's (2, H, W) images as the policy takes them: translated, at its size, in [0, 1]."""
        images = np.asarray(images, np.float32)
        if images.ndim != 3 or images.shape[0] != 2:
            raise ValueError(f"the rig gave tactile images of shape {images.shape}, not (2, H, W)")
        if self.translate is not None:
            images = np.asarray(self.translate(images), np.float32)
        return np.clip(resize(images, self.image_size), 0.0, 1.0)

    def _decide(self, raw, tcp, tracker, target):
        tactile = self.prepare(raw)
        proprio = np.concatenate([np.asarray(arm_features(tcp)), tracker.observation(target)])
        action = np.asarray(self.policy({PROPRIO_KEY: proprio, TACTILE_KEY: tactile}), np.float32)
        target = self.bridge.integrate(target, action)
        return tactile, proprio, action, target, self.bridge.dobot_poses(target)

    def _strayed(self, tcp, target) -> str | None:
        tcp = np.asarray(tcp)
        for arm in range(2):
            if not np.all(np.isfinite(tcp[arm])):
                return f"arm{arm + 1}'s measured TCP is not finite: {tcp[arm].tolist()}"
        if self.max_tracking_error is None:
            return None
        mm = 1e3 * np.linalg.norm(tcp[:, :3] - np.asarray(self.env.task_frame(target))[:, :3], axis=-1)
        deg = np.rad2deg(np.abs(np.asarray(wrap_angle(tcp[:, 3] - np.asarray(target)[:, 3]))))
        limit_mm, limit_deg = self.max_tracking_error
        for arm in range(2):
            if not (mm[arm] <= limit_mm and deg[arm] <= limit_deg):  # written so that NaN counts as strayed
                return f"arm{arm + 1} is {mm[arm]:.1f} mm and {deg[arm]:.1f}° from its target"
        return None

    def run(self, max_steps: int) -> Log:
        log = Log(self.env.task)
        try:
            poses = np.asarray(self.rig.poses())
            target = self.bridge.start(poses)
            tcp = self.bridge.tcp_task(poses)
            tracker = self.tracker_factory(tcp)
            self._decide(self.rig.images(), tcp, tracker, target)  # compiles everything once, acting on nothing
            tick = self.clock()
            for _ in range(max_steps):
                raw = self.rig.images()
                t0 = self.clock()
                tactile, proprio, action, target, dobot = self._decide(raw, tcp, tracker, target)
                log.compute_s.append(self.clock() - t0)
                self.rig.act(action, dobot)
                if self.period_s > 0:
                    tick += self.period_s
                    wait = tick - self.clock()
                    if wait < 0:  # late: give the arms a whole period after this act anyway
                        log.overruns += 1
                        self.sleep(self.period_s)
                        tick = self.clock()
                    else:
                        self.sleep(wait)
                tcp = self.bridge.tcp_task(self.rig.poses())
                objects = np.asarray(self.objects(tcp, tracker))
                if getattr(self.objects, "missed", None) is not None:
                    log.objects_missed.append(np.array(self.objects.missed, np.int32))
                tracker.update(tcp, objects)
                for name, value in (("tactile", tactile), ("proprio", proprio), ("action", action),
                                    ("target_world", np.asarray(target)), ("measured_task", tcp), ("objects", objects)):
                    getattr(log, name).append(value)
                log.success, log.metrics = tracker.success, dict(tracker.metrics)
                log.metrics_measured = self.tracked or tracker.estimate_ends_run
                how = "" if self.tracked else " (estimated)"
                strayed = self._strayed(tcp, target)
                if strayed:
                    log.stopped_by = strayed
                    break
                if tracker.failed:
                    log.stopped_by = "failure" + how
                    break
                if tracker.success and (self.tracked or tracker.estimate_ends_run):
                    log.stopped_by = "success" + how
                    break
            else:
                log.stopped_by = "max_steps"
        except BaseException as e:  # noqa: BLE001 - Ctrl-C included: the log so far is the caller's
            log.stopped_by, log.error = f"{type(e).__name__}: {e}", e
        self._stop_rig(log)
        return log

    def _stop_rig(self, log: Log) -> None:
        stop = getattr(self.rig, "stop", None)
        if stop is None:
            return
        t0 = time.monotonic()
        try:
            log.stop_notes = list(stop() or [])
        except BaseException as e:  # noqa: BLE001 - a second Ctrl-C here: the log is still returned
            log.stop_notes = [f"the stop itself was interrupted: {type(e).__name__}: {e}"]
        log.stop_s = time.monotonic() - t0


def tracker_factory(env, objects: Callable | None = None, **goal) -> Callable:
    """tcp_task → goals.start(env, tcp_task, **goal): the episode's tracker from the first measurement, and
    from the first object poses where `objects` (as ControlLoop's) measures them."""
    return lambda tcp: goals_lib.start(env, tcp, None if objects is None else objects(tcp, None), **goal)
