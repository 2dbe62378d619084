"""What the control loop drives: the real pair of MG400s with their TacTip cameras, or the simulator.

A rig has poses() → (2, 4) Dobot flange poses (mm, degrees, arm1 first), images() → (2, H, W) tactile
images in [0, 1], act(action, dobot_targets) for one control step, and may have stop(), which the loop
calls whatever ends a run. The simulator rig runs the task's env itself (the same physics, renderer and
controller as training), so a policy, goal tracker and loop can be checked end to end, with the true
object poses beside the tracker's estimate, before the arms move.
"""
from __future__ import annotations

import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from bitouch_mjx.deploy.arms import ArmBridge
from bitouch_mjx.deploy.mg400 import ROBOT_MODES
from bitouch_mjx.observation import TACTILE_KEY

# Dobot's robot modes (the guide's RobotMode table) in which the arm runs its queued moves.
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


def sensor_payload(model, arm: str = "arm1") -> tuple[float, np.ndarray]:
    """The TacTip and its mount as EnableRobot's payload: (mass kg, centre of mass mm) in the flange frame
    (tool frame 0: x along the tool's heading, z up), from the scene's model (an env's mj_model) of the sensor."""
    import mujoco

    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    body, site = model.body(f"{arm}/mount").id, model.site(f"{arm}/flange").id
    rot = data.site_xmat[site].reshape(3, 3)
    centre = rot.T @ (data.subtree_com[body] - data.site_xpos[site])
    return float(model.body_subtreemass[body]), 1e3 * centre


class RealRig:
    """Two MG400 clients (deploy.mg400.MG400, each made with limits_mm) and two tactile cameras
    (deploy.camera.TactileCamera, whose read() is already preprocessed), arm1's first. Poses come from the
    8 ms feedback stream, which must show each arm enabled."""

    def __init__(self, arms, cameras):
        if len(arms) != 2 or len(cameras) != 2:
            raise ValueError("a rig has two arms and two cameras")
        self.arms, self.cameras = list(arms), list(cameras)

    def prepare(self, payload_kg: float, centre_mm) -> None:
        """Each arm's start-up checks (MG400.prepare), arm1 first; the first failure raises."""
        for arm in self.arms:
            arm.prepare(payload_kg, centre_mm)

    def poses(self) -> np.ndarray:
        poses = []
        for arm in self.arms:
            feedback = arm.feedback()
            if feedback.robot_mode not in MODES_OK or feedback.error:
                mode = f"{feedback.robot_mode} ({ROBOT_MODES.get(feedback.robot_mode, 'unknown')})"
                raise RuntimeError(f"{arm.name} reports robot mode {mode}{', an alarm' if feedback.error else ''}, not "
                                   + " or ".join(f"{k} ({v})" for k, v in MODES_OK.items()))
            poses.append(np.asarray(feedback.pose[:4], float))
        return np.stack(poses)

    def images(self) -> np.ndarray:
        return np.stack([cam.read() for cam in self.cameras])

    def act(self, action, dobot_targets) -> None:
        """Both arms' moves checked (MG400.check_move) before either is sent."""
        targets = np.asarray(dobot_targets, float)
        for arm, target in zip(self.arms, targets):
            arm.check_move(*target)
        for arm, target in zip(self.arms, targets):
            arm.move(*target)

    def stop(self, bound_s: float | None = None) -> list[str]:
        """Both arms stopped at once (stop_arms); what did not confirm, one line an arm."""
        return stop_arms(self.arms, bound_s)


def stop_arms(arms, bound_s: float | None = None) -> list[str]:
    """Each arm's MG400.stop (ResetRobot: stop and clear the queue) in its own thread, so that a dead link
    does not delay the other arm's stop, all within bound_s (default: the slowest arm's stop timeout and
    0.1 s). What did not confirm, one line an arm."""
    bound_s = bound_s or max(a.timeouts.stop_s for a in arms) + 0.1
    results: dict[int, str | None] = {}

    def one(i, arm):
        try:
            results[i] = arm.stop()
        except Exception as e:  # noqa: BLE001 - the other arm is stopped regardless
            results[i] = f"{arm.name}: {e}"

    threads = [threading.Thread(target=one, args=(i, arm), daemon=True) for i, arm in enumerate(arms)]
    end = time.monotonic() + bound_s
    for t in threads:
        t.start()
    for t in threads:
        t.join(max(end - time.monotonic(), 0.0))
    notes = []
    for i, arm in enumerate(arms):
        if i not in results:
            notes.append(f"{arm.name}: stop not confirmed within {bound_s:g} s")
        elif results[i]:
            notes.append(results[i])
    return notes


class BlankCameras:
    """Stand-in TacTip cameras for a rehearsal without hardware (run_robot --fake-arms): every frame is
    the preprocessed image of an untouched, dark sensor."""

    def __init__(self, size: int):
        self.size = int(size)

    def read(self) -> np.ndarray:
        return np.zeros((self.size, self.size), np.float32)

    def close(self) -> None:
        pass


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
        return np.asarray(self.state.obs[TACTILE_KEY])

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
