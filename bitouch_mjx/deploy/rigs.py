"""What the control loop drives: the real pair of MG400s with their TacTip cameras, or the simulator.

A rig has poses() → (2, 4) Dobot flange poses (mm, degrees, arm1 first), images() → (2, H, W) tactile
images in [0, 1], and act(action, dobot_targets) for one control step. The simulator rig runs the task's
env itself (the same physics, renderer and controller as training), so a policy, goal tracker and loop can
be checked end to end, with the true object poses beside the tracker's estimate, before the arms move.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from bitouch_mjx.deploy.arms import ArmBridge

# Dobot's robot modes (its TCP/IP protocol's RobotMode table) in which the arm follows ServoP.
MODES_OK = {5: "enabled", 7: "running"}


def dobot_limits(bridge: ArmBridge, margin_mm: float = 1.0) -> list[np.ndarray]:
    """Each arm's workspace box as the MG400 client's limits_mm ((3, 2): x, y, z ranges in mm): the task's
    TCP box in the arm's own frame, through the same conversion as the targets, widened by margin_mm. The
    TCP lies on the flange's axis, so the box does not depend on the yaw."""
    low, high = np.asarray(bridge.controller.low), np.asarray(bridge.controller.high)
    bits = (np.arange(8)[:, None] >> np.arange(3)) & 1  # the box's 8 corners
    corners = np.where(bits[:, None, :], high[None, :, :3], low[None, :, :3])  # (8, 2, 3)
    yaw = np.broadcast_to((low[:, 3] + high[:, 3]) / 2, (8, 2))[..., None]
    dobot = bridge.dobot_poses(np.concatenate([corners, yaw], -1))  # (8, 2, 4)
    return [np.stack([dobot[:, arm, :3].min(0) - margin_mm, dobot[:, arm, :3].max(0) + margin_mm], -1)
            for arm in range(2)]


class RealRig:
    """Two MG400 clients (deploy.mg400.MG400, each made with limits_mm) and two tactile cameras
    (deploy.camera.TactileCamera, whose read() is already preprocessed), arm1's first. Poses come from the
    8 ms feedback stream, which must show each arm enabled."""

    def __init__(self, arms, cameras):
        if len(arms) != 2 or len(cameras) != 2:
            raise ValueError("a rig has two arms and two cameras")
        self.arms, self.cameras = list(arms), list(cameras)

    def poses(self) -> np.ndarray:
        poses = []
        for i, arm in enumerate(self.arms):
            feedback = arm.feedback()
            if feedback.robot_mode not in MODES_OK:
                raise RuntimeError(f"arm{i + 1} reports robot mode {feedback.robot_mode}, not "
                                   + " or ".join(f"{k} ({v})" for k, v in MODES_OK.items()))
            poses.append(np.asarray(feedback.pose[:4], float))
        return np.stack(poses)

    def images(self) -> np.ndarray:
        return np.stack([cam.read() for cam in self.cameras])

    def act(self, action, dobot_targets) -> None:
        for arm, target in zip(self.arms, np.asarray(dobot_targets)):
            arm.servo_p(*target)


class SimRig:
    """The task's env as the robot: act() is one env.step of the action; the episode is the env's reset
    (or eval_reset) for `seed`. objects() gives the true object poses (task frame); end_step and
    end_metrics where the env's own episode ended (it steps on past that, as the robot would)."""

    def __init__(self, bridge: ArmBridge, seed: int = 0, episode_index: int | None = None):
        self.env, self.bridge = bridge.env, bridge
        env = self.env
        reset = (jax.jit(env.reset) if episode_index is None
                 else jax.jit(lambda k: env.eval_reset(k, episode_index)))
        self.state = reset(jax.random.PRNGKey(seed))
        self._step = jax.jit(env.step)
        self.reset_info = jax.device_get(self.state.info)
        self.steps, self.end_step, self.end_metrics = 0, None, None

    def poses(self) -> np.ndarray:
        return self.bridge.dobot_poses(self.env.world_frame(self.env.measured_tcp(self.state.pipeline_state)))

    def images(self) -> np.ndarray:
        return np.asarray(self.state.obs["tactile"])

    def act(self, action, dobot_targets) -> None:
        self.state = self._step(self.state, jnp.asarray(action, jnp.float32))
        self.steps += 1
        if self.end_step is None and float(self.state.done) > 0:  # success or the task's failure
            self.end_step, self.end_metrics = self.steps, self.metrics

    def objects(self) -> np.ndarray:
        return np.asarray(self.env.object_poses(self.state.pipeline_state))

    @property
    def metrics(self) -> dict[str, float]:
        return {k: float(v) for k, v in jax.device_get(self.state.metrics).items()}
