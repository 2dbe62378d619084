"""What the control loop drives: the real pair of MG400s with their TacTip cameras, or the simulator.

A rig has poses() → (2, 4) Dobot flange poses (mm, degrees, arm1 first), images() → (2, H, W) tactile
images in [0, 1], and act(action, dobot_targets) for one control step. The simulator rig runs the task's
env itself (the same physics, renderer and controller as training), so a policy, goal tracker and loop can
be checked end to end, with the true object poses beside the tracker's estimate, before the arms move.
"""
from __future__ import annotations

import jax
import numpy as np

from bitouch_mjx.deploy import camera as camera_lib
from bitouch_mjx.deploy.arms import ArmBridge


def dobot_limits(bridge: ArmBridge, margin_mm: float = 1.0) -> list[np.ndarray]:
    """Each arm's workspace box as the MG400 client's limits_mm: the task's TCP box in the arm's own frame
    (the box's corners through the same conversion as the targets), widened by margin_mm."""
    c = bridge.controller
    low, high = np.asarray(c.low), np.asarray(c.high)
    corners = np.array([[[(low, high)[(k >> j) & 1][arm, j] for j in range(3)] for k in range(8)] for arm in range(2)])
    limits = []
    for arm in range(2):
        world = np.concatenate([corners[arm], np.full((8, 1), (low[arm, 3] + high[arm, 3]) / 2)], -1)
        both = np.repeat(world[:, None], 2, 1)  # dobot_poses takes both arms; this arm's column is kept
        dobot = np.stack([bridge.dobot_poses(p)[arm] for p in both])
        limits.append(np.stack([dobot[:, :3].min(0) - margin_mm, dobot[:, :3].max(0) + margin_mm], -1))
    return limits


class RealRig:
    """Two MG400 clients (deploy.mg400.MG400, each made with limits_mm) and two tactile cameras
    (deploy.camera.TactileCamera), arm1's first. Poses come from the 8 ms feedback stream."""

    def __init__(self, arms, cameras, camera_config: camera_lib.CameraConfig = camera_lib.CameraConfig()):
        if len(arms) != 2 or len(cameras) != 2:
            raise ValueError("a rig has two arms and two cameras")
        self.arms, self.cameras, self.camera_config = list(arms), list(cameras), camera_config

    def poses(self) -> np.ndarray:
        return np.stack([np.asarray(arm.feedback().pose[:4], float) for arm in self.arms])

    def images(self) -> np.ndarray:
        return np.stack([camera_lib.preprocess(cam.read(), self.camera_config) for cam in self.cameras])

    def act(self, action, dobot_targets) -> None:
        for arm, target in zip(self.arms, np.asarray(dobot_targets)):
            arm.servo_p(*target)


class SimRig:
    """The task's env as the robot: act() is one env.step of the action; the episode is the env's reset
    (or eval_reset) for `seed`. objects() gives the true object poses (task frame); end_step and
    end_metrics where the env's own episode ended (it steps on past that, as the robot would)."""

    def __init__(self, env, seed: int = 0, episode_index: int | None = None):
        self.env, self.bridge = env, ArmBridge(env)
        key = jax.random.PRNGKey(seed)
        reset = (jax.jit(env.reset) if episode_index is None
                 else jax.jit(lambda k: env.eval_reset(k, episode_index)))
        self.state = reset(key)
        self._step = jax.jit(env.step)
        self.reset_info = jax.device_get(self.state.info)
        self.steps, self.end_step, self.end_metrics = 0, None, None  # where the env itself ended the episode

    def _tcp_world(self):
        return self.env.world_frame(self.env.measured_tcp(self.state.pipeline_state))

    def poses(self) -> np.ndarray:
        return self.bridge.dobot_poses(self._tcp_world())

    def images(self) -> np.ndarray:
        return np.asarray(self.state.obs["tactile"])

    def act(self, action, dobot_targets) -> None:
        self.state = self._step(self.state, jax.numpy.asarray(action, jax.numpy.float32))
        self.steps += 1
        if self.end_step is None and float(self.state.done) > 0:  # success or the task's failure
            self.end_step, self.end_metrics = self.steps, self.metrics

    def objects(self) -> np.ndarray:
        return np.asarray(self.env.object_poses(self.state.pipeline_state))

    @property
    def metrics(self) -> dict[str, float]:
        return {k: float(v) for k, v in jax.device_get(self.state.metrics).items()}
