"""Each task's goal on the robot: the goal part of `proprio`, advanced as the env advances it in training.

In simulation a task's subgoals advance on the object's true pose (bi_reorient on its angle, bi_push on its
position, bi_lift on its height), and its episode ends on the object too (drift, leaving the path, a drop).
The robot has no such measurement, so each tracker here takes an object estimate: by default the one the
two TCPs give (the object sits between the sensors: its angle is the normal to the line through them, its
position their midpoint pushed out to the faces they touch), or any better source the user has, e.g. an
overhead ArUco tracker, in the same (n_obj, 4) form. bi_gather needs no estimate to act: its target line
runs through the TCPs (the paper's real-world choice); the estimate only says when the cubes met.

    tracker = goals.start(env, tcp_task, goal_angle=np.deg2rad(60))   # bi_reorient; see start()
    proprio_goal = tracker.observation(target_world)                  # as env.goal_obs(info)
    tracker.update(tcp_task, tracker.estimate(tcp_task))              # after each control step
    tracker.success, tracker.failed                                   # as the env's episode would end

The observation is the env's own `goal_obs` on an info dict built as reset_task builds it, and a goal
advances and an episode ends by the task's own functions (bi_reorient.subgoal_step, bi_push.goal_step, ...),
the ones its env steps, so neither can drift from training's; tests/test_envs.py checks the trackers step by
step against the env fed the same object poses. Poses are task frame (x, y, z, yaw), metres and radians.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from bitouch_mjx.envs import bi_gather, bi_lift, bi_push, bi_reorient


# numpy twins of envs.geometry's wrap_angle, unit and mean_angle: the trackers run on the host in float64
# every control step, where the JAX versions would add dispatch and float32 rounding.
def _wrap(a):
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def _unit(a):
    return np.stack([np.cos(a), np.sin(a)], -1)


def _mean_angle(a):
    return float(np.arctan2(np.sin(a).sum(), np.cos(a).sum()))


def _held_object(tcp) -> np.ndarray:
    """An object squeezed between the two sensors (arm1 on its −y side at yaw 0): centre between them,
    long axis along the line through them."""
    d = tcp[1, :2] - tcp[0, :2]
    return np.array([[*(tcp[:, :3].mean(0)), np.arctan2(d[1], d[0]) - np.pi / 2]])


@functools.lru_cache(maxsize=None)
def _goal_obs(env):
    return jax.jit(env.goal_obs)  # eagerly bi_push's takes ~5 ms of the 100 ms step (its path and frame)


_path_distance = jax.jit(bi_push.distance_to_path, static_argnums=(3, 4))
START_YAW_TOLERANCE = np.deg2rad(10.0)  # bi_reorient's object at the start, against the env's 0°


def _finite(name, value) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value}")
    return value


class GoalTracker:
    """A task's goal state; `info` holds the keys the env's goal_obs reads."""

    # Whether a success read from the TCPs' estimate ends a run: not where the TCPs alone would make it
    # (bi_lift's rise at a constant speed) or cannot see it (bi_gather's cubes), see the subclasses.
    estimate_ends_run = True

    def __init__(self, env, info: dict):
        self.env, self.config, self.info = env, env.config, dict(info)
        self.steps, self.success, self.failed = 0, False, False
        self.metrics: dict[str, float] = {}  # the env's eval metrics (its keys) on the poses given, after each step

    def observation(self, target_world) -> np.ndarray:
        info = {k: jnp.asarray(v) for k, v in self.info.items()}
        return np.asarray(_goal_obs(self.env)(dict(info, target=jnp.asarray(target_world, jnp.float32))), np.float32)

    def estimate(self, tcp_task) -> np.ndarray:
        """The object poses (n_obj, 4) the measured TCPs imply."""
        return _held_object(np.asarray(tcp_task, np.float64))

    def update(self, tcp_task, objects) -> None:
        """One control step done: the measured TCPs and the object poses (true, estimated or tracked)."""
        self.steps += 1
        self._advance(np.asarray(tcp_task, np.float64), np.asarray(objects, np.float64))

    def _advance(self, tcp, objects):
        raise NotImplementedError


class ReorientTracker(GoalTracker):
    def __init__(self, env, info, start_xy):
        super().__init__(env, info)
        self.start_xy = np.asarray(start_xy, np.float64)  # the env's p_obj0: drift is measured from here

    def _advance(self, tcp, objects):
        c, info = self.config, self.info
        subgoal, hold, success = bi_reorient.subgoal_step(info["subgoal"], info["hold"], objects[0, 3],
                                                          info["goal_angle"], c)
        info["subgoal"], info["hold"], self.success = int(subgoal), int(hold), bool(success)
        drift = np.linalg.norm(objects[0, :2] - self.start_xy)
        self.failed = bool(bi_reorient.episode_failed(objects[0, :3], self.start_xy, c)) and not self.success
        self.metrics = dict(translation_error_mm=1e3 * drift, success=float(self.success),
                            orientation_error_deg=float(np.rad2deg(abs(_wrap(objects[0, 3] - info["goal_angle"])))))


class PushTracker(GoalTracker):
    def __init__(self, env, info):
        super().__init__(env, info)
        goals, _ = env.goals({k: jnp.asarray(v) for k, v in info.items()})
        self.goal_points = np.asarray(goals)  # fixed for the episode
        self.errors: list[float] = []  # the paper's trajectory error is their mean

    def estimate(self, tcp_task):
        tcp = np.asarray(tcp_task, np.float64)
        yaw = _mean_angle(tcp[:, 3])  # both sensors push along the bar's normal, from behind its back face
        xy = tcp[:, :2].mean(0) + (self.config.bar_size_m[0] / 2 + 0.002) * _unit(yaw)
        return np.array([[*xy, tcp[:, 2].mean(), yaw]])

    def _advance(self, tcp, objects):
        c, info = self.config, self.info
        i = min(info["goal_index"], c.n_goals - 1)
        goal_index, _, success = bi_push.goal_step(info["goal_index"], self.goal_points[i], objects[0, :2], c)
        info["goal_index"], self.success = int(goal_index), bool(success)
        error = float(_path_distance(jnp.asarray(objects[0, :2], jnp.float32), info["path_kind"], info["path_param"],
                                     c.sine_period_m, (c.path_x_m[0], c.path_x_m[1] + 0.05)))
        self.failed = bool(bi_push.off_path(error, c)) and not self.success
        self.errors.append(error)
        self.metrics = dict(trajectory_error_mm=1e3 * float(np.mean(self.errors)), success=float(self.success),
                            goals_reached=float(info["goal_index"]), sinusoidal_path=float(info["path_kind"]))


class LiftTracker(GoalTracker):
    # The TCPs rise at lift_speed_mps whatever the policy does, so an estimated height is a clock: the
    # estimate reached the top goal at step 343 with no object held at all.
    estimate_ends_run = False
    z_offset = 0.0  # z0 minus a tracker's first reading: its heights count from the start (deploy.aruco's
    # absolute height is 5–10 mm low, its rise good to 4 mm, where a goal's tolerance is 9 mm)

    def _advance(self, tcp, objects):
        objects = objects.copy()
        objects[:, 2] += self.z_offset
        c, info = self.config, self.info
        goal_index, _, success = bi_lift.goal_step(info["goal_index"], objects[0, 2], info["z0"], c)
        info["goal_index"], self.success = int(goal_index), bool(success)
        self.failed = bool(bi_lift.was_dropped(objects[0, :3], tcp[:, 2], c)) and not self.success
        self.metrics = dict(goal_reached=float(self.success), goals_reached=float(info["goal_index"]),
                            height_mm=1e3 * (objects[0, 2] - info["z0"]))


class GatherTracker(GoalTracker):
    # The TCPs do not show how far along its face a cube has slid: against the simulator's truth the
    # estimate was 8–45 mm off at the end of three runs of the shipped policy, where ε is 90 mm. So an
    # estimated gather does not end the run; the paper's robot judged success with ArUco markers.
    estimate_ends_run = False

    def estimate(self, tcp_task):
        """Each cube just ahead of its sensor, the face it pushes 3 mm past the TCP (the start gap)."""
        tcp = np.asarray(tcp_task, np.float64)
        reach = self.config.cube_size_m[0] / 2 + 0.003
        xy = tcp[:, :2] + reach * _unit(tcp[:, 3])
        return np.concatenate([xy, tcp[:, 2:3], tcp[:, 3:4]], -1)

    def line(self, a, b) -> np.ndarray:
        return np.asarray(bi_gather.gum_points(jnp.asarray(a), jnp.asarray(b), self.config.gum_points))

    def _advance(self, tcp, objects):
        c, info = self.config, self.info
        ends = objects[:, :2] if c.gum_line == "objects" else tcp[:, :2]
        # The env's t counts control steps from 1, as self.steps.
        info["gum"] = np.asarray(bi_gather.gum_update(jnp.asarray(info["gum"]), self.steps, jnp.asarray(ends),
                                                      c.gum_interval, c.gum_points))
        distance = np.linalg.norm(objects[0, :2] - objects[1, :2])
        self.success = bool(bi_gather.gathered(distance, c))
        self.failed = bool(bi_gather.fell_off(objects[:, 2])) and not self.success
        self.metrics = dict(success=float(self.success), distance_mm=1e3 * distance,
                            steps_to_success=float(self.steps if self.success else 0),
                            start_distance_mm=1e3 * self.start_distance)


def start(env, tcp_task, objects=None, *, goal_angle: float | None = None, path: tuple[str, float] | None = None,
          z0: float | None = None) -> GoalTracker:
    """A task's tracker at the start of an episode, from the measured TCPs (task frame); ValueError for a
    goal the policy was not trained on.

    bi_reorient: goal_angle (rad, signed: + counter-clockwise), required. bi_push: path = ("linear", slope k)
    or ("sinusoidal", amplitude a in m), required; goals start at the path's first. bi_lift: z0, the
    object's start centre height (m, task frame), default the TCPs' mean height (they squeeze it there);
    measured `objects` then count their heights from their first reading, taken as z0.
    bi_gather: nothing; the first target line runs through the cubes (`objects`, default the estimate)
    or, with gum_line=tcps, through the TCPs, as reset_task draws it. `objects` also gives bi_reorient
    the start position its drift is measured from.
    """
    tcp = np.asarray(tcp_task, np.float64)
    c = env.config
    if env.task == "bi_reorient":
        if goal_angle is None:
            raise ValueError("bi_reorient needs a goal angle")
        goal_angle = _finite("the goal angle", goal_angle)
        lo, hi = np.deg2rad(c.goal_angle_deg)
        if not lo - 1e-6 <= abs(goal_angle) <= hi + 1e-6:
            raise ValueError(f"goal angle {np.rad2deg(goal_angle):.1f}° is outside the trained "
                             f"±[{c.goal_angle_deg[0]:g}, {c.goal_angle_deg[1]:g}]°")
        sign = {"ccw": 1.0, "cw": -1.0}.get(c.goal_direction)
        if sign is not None and np.sign(goal_angle) != sign:
            raise ValueError(f"the policy was trained on {c.goal_direction} goals only; "
                             f"{np.rad2deg(goal_angle):.1f}° is the other way")
        start = _held_object(tcp) if objects is None else np.asarray(objects, np.float64)
        if abs(_wrap(start[0, 3])) > START_YAW_TOLERANCE:  # the goal is an angle from the env's start at 0
            source = "the line through the TCPs" if objects is None else "the object poses given"
            raise ValueError(f"the object reads {np.rad2deg(start[0, 3]):.1f}° at the start ({source}), where the env's "
                             "episodes start at 0°: align the arms' start, or a tracker marker's yaw_offset_deg")
        return ReorientTracker(env, dict(goal_angle=goal_angle, subgoal=1, hold=0), start[0, :2])
    if env.task == "bi_push":
        if path is None:
            raise ValueError("bi_push needs a path: linear with a slope, or sinusoidal with an amplitude (m)")
        kind, param = path
        if kind not in bi_push.PATH_KINDS:
            raise ValueError(f"path must be one of {tuple(bi_push.PATH_KINDS)}, got {kind!r}")
        param = _finite("the path parameter", param)
        lo, hi = c.linear_slope if kind == "linear" else c.sine_amplitude_m
        if not lo - 1e-9 <= param <= hi + 1e-9:
            raise ValueError(f"the {kind} path's parameter {param:g} is outside the trained [{lo:g}, {hi:g}]")
        return PushTracker(env, dict(path_kind=bi_push.PATH_KINDS[kind], path_param=param, goal_index=0))
    if env.task == "bi_lift":
        tracker = LiftTracker(env, dict(goal_index=0, z0=_finite("z0", tcp[:, 2].mean() if z0 is None else z0)))
        if objects is not None:  # measured at the start, where the object's centre is z0
            tracker.z_offset = tracker.info["z0"] - float(np.asarray(objects)[0, 2])
        return tracker
    if env.task == "bi_gather":
        tracker = GatherTracker(env, {})
        objects = tracker.estimate(tcp) if objects is None else np.asarray(objects, np.float64)
        tracker.start_distance = float(np.linalg.norm(objects[0, :2] - objects[1, :2]))
        tracker.info["gum"] = tracker.line(*(objects[:, :2] if c.gum_line == "objects" else tcp[:, :2]))
        return tracker
    raise ValueError(f"no goal tracker for task {env.task!r}")


def from_episode(env, info: dict, tcp_task, objects=None) -> GoalTracker:
    """The tracker of a simulated episode's own goal (its reset info), for runs against the simulator."""
    if env.task == "bi_reorient":
        tracker = start(env, tcp_task, objects, goal_angle=float(info["goal_angle"]))
        tracker.start_xy = np.asarray(info["p_obj0"], np.float64)
        return tracker
    if env.task == "bi_push":
        kind = {v: k for k, v in bi_push.PATH_KINDS.items()}[int(info["path_kind"])]
        tracker = start(env, tcp_task, path=(kind, float(info["path_param"])))
        tracker.info["goal_index"] = int(info["goal_index"])  # a training reset may start past the first goal
        return tracker
    if env.task == "bi_lift":
        return start(env, tcp_task, z0=float(info["z0"]))
    tracker = start(env, tcp_task, objects)
    tracker.info["gum"] = np.asarray(info["gum"])  # reset_task's line: through the start targets
    return tracker
