"""Bi-push: two arms push a long bar together along a goal path (paper Sec. III-C-1, Eq. 1).

The path is y = k x (linear) or y = a sin(x / 50 mm) (sinusoidal) in the task frame; the bar starts on
the path at its first x, at yaw 0 as in the original, and is pushed along +x through a sequence of goals on
the path."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from bitouch_mjx.envs.base import BiTouchEnv, ObjectParams, common_config
from bitouch_mjx.envs.geometry import (cosine_distance, distance_progress, mean_angle, nearest_face_angle, rotate2d,
                                       unit)
from bitouch_mjx.models.scene import ObjectSpec


def default_config() -> ml_collections.ConfigDict:
    c = common_config("bi_push")
    c.episode_length = 300  # original (the paper is silent): 300 mm of path at 10 mm/s takes 300 steps
    c.bar_size_m = (0.06, 0.40, 0.06)  # original: depth (along the push), length, height
    c.bar_mass_kg = (0.4, 0.8)  # original: U(0.4, 0.8)
    c.path_types = ("linear", "sinusoidal")  # each training episode draws one
    c.eval_tests_per_path = 10  # paper: 20 tests, 10 for each type of path (evaluation takes them in turn)
    c.linear_slope = (-0.28, 0.28)  # paper: y = k x, k in this range
    c.sine_amplitude_m = (-0.020, 0.020)  # paper: y = a sin(x / 50 mm)
    c.sine_period_m = 0.050  # the paper's 50 mm (x / 50 in mm)
    c.path_x_m = (-0.28, 0.05)  # paper: x ∈ [-280, 50] mm; the bar starts at the first x
    c.n_goals = 12  # original: 12 goals ...
    c.goal_spacing_m = 0.025  # ... 25 mm apart along x
    c.goal_tolerance_m = 0.025  # a goal counts as reached within this distance
    c.max_path_error_m = 0.10  # not in the paper: further from the path than this ends the episode
    # The bar's start yaw: "zero" (original: yaw 0, across the arms' line) or "path" (not in the paper: along
    # the path's tangent at its first x, up to 16° for k = 0.28 and 22° for a = 20 mm).
    c.start_yaw = "zero"
    # The TCPs start this far either side of the bar's centre. Original: 0.14 m, with its paths starting at
    # the bar; the paper's path y = k x starts up to 78 mm to the side (k = 0.28 at x = -280 mm), where
    # 0.14 m puts a TCP 0.218 m off the centre line, out of the arm's reach box (0.20 m; models/layouts.py).
    c.start_tcp_offset_m = 0.12
    # Not in the paper, off by default: a training episode starts at a goal index drawn from 0 to this (the
    # bar on the path there), so that the path's far half is trained on from the first updates; evaluation
    # starts at goal 0. With 6, two CPU seeds pushed 17 of the 20 tests' whole paths where one of two
    # without stopped after 6-7 of 12 goals (CPU, 32 envs, 614 k steps, path_approach 300; docs/results.md).
    c.start_goal_max = 0
    # The forward (TCP-frame x) speed: clip(action + forward_offset, *forward_range) x max_speed_mps. The
    # paper's action is the x speed itself (offset 0, range -1..1); the original never stops or reverses,
    # clip(0.3 + action) of the maximum, 2-10 mm/s (forward_offset=0.3, forward_range=0.2,1.0;
    # docs/reference.md §4).
    c.forward_offset = 0.0
    c.forward_range = (-1.0, 1.0)
    # Not in the paper: the goal also in the frame of the commanded TCP pair (ahead, to the side, the
    # tangent against the pair's heading), which a robot knows as well as the goal itself.
    c.goal_in_tcp_frame = True
    c.reward_config = ml_collections.ConfigDict(dict(scales=dict(
        position=2.0,  # w1: bar centre to the current goal, per m
        orientation=1.0,  # w2: bar yaw to the goal's path tangent, S(θg, θo)
        tip_alignment=1.0,  # w3: each sensor normal to the bar's back face, Σ S(θei, θo)
        goal=0.0,  # not in the paper: bonus per goal reached
        # The terms below are not in the paper. progress is a training aid that leaves the task (its ends and
        # metrics) as it is: on by default, 0 in the 'paper' preset; the others are off (named options).
        # Reward per m the bar moves towards the last goal. The paper's position term measures the distance
        # to the current goal, which jumps by 25 mm (0.05 a step) each time a goal is reached, so with gamma
        # 0.95 reaching one looks like a loss; the original hid this by always driving the sensors forward
        # (forward_offset above). 100 per m makes pushing at the 10 mm/s maximum worth 0.1 a step. At 10 per
        # m (0.01 a step) CPU runs stalled at 2-5 of 12 goals over 2.4 M steps; at 100 the training episodes
        # reached 9.2 goals and 54 % success after 0.2 M (CPU, 32 envs).
        progress=100.0,
        # Per m of the bar centre's distance from the path: the evaluated error itself.
        path_error=0.0,
        # Per m the bar's distance from the path shrinks in a step: a training term on the evaluated error.
        # It pays for steering at once, where path_error pays tens of steps later; discounted by gamma it
        # also charges (1 - gamma) x this per m off the path each step. At 300 a CPU run (32 envs, 614 k
        # steps) read 9.6 mm on the 20 tests; at 1000 the policy stopped pushing halfway (docs/results.md).
        path_approach=0.0,
    )))
    return c


def bi_push_reward(p_goal, p_obj, th_goal, th_obj, th_e, scales):
    """Eq. (1): R = -w1‖p_goal - p_obj‖ - w2 S(θ_goal, θ_obj) - w3 Σ_i S(θ_ei, θ_obj).
    Returns (reward, {term: value}) with terms before scaling."""
    terms = dict(
        position=-jnp.linalg.norm(p_goal - p_obj),
        orientation=-cosine_distance(th_goal, th_obj),
        tip_alignment=-jnp.sum(cosine_distance(th_e, th_obj)),
    )
    return sum(scales[k] * v for k, v in terms.items()), terms


PATH_KINDS = {"linear": 0, "sinusoidal": 1}  # path_kind in an episode's info


def path_y(x, kind, param, period):
    """The goal path y(x): kind 0 linear (param = slope k), 1 sinusoidal (param = amplitude a)."""
    return jnp.where(kind == 0, param * x, param * jnp.sin(x / period))


def path_angle(x, kind, param, period):
    """Direction of the path's tangent at x, an angle (atan2 of the tangent, not the slope itself)."""
    dydx = jnp.where(kind == 0, param, param / period * jnp.cos(x / period))
    return jnp.arctan2(dydx, 1.0)


def distance_to_path(p, kind, param, period, x_range, n: int = 256):
    """Distance (m) from point p (2,) to the path over x_range, as the path's n-point polyline. Segments,
    not points: the nearest of 256 points is up to 0.75 mm too far at the path (1.5 mm apart); the
    polyline's chords lie within 0.002 mm of the sine (curvature ≤ a / period² = 8 /m)."""
    xs = jnp.linspace(x_range[0], x_range[1], n)
    pts = jnp.stack([xs, path_y(xs, kind, param, period)], -1)
    a, ab = pts[:-1], pts[1:] - pts[:-1]
    t = jnp.clip(jnp.sum((p - a) * ab, -1) / jnp.sum(ab * ab, -1), 0.0, 1.0)
    return jnp.min(jnp.linalg.norm(a + t[:, None] * ab - p, axis=-1))


START_YAWS = ("zero", "path")


def goal_step(goal_index, p_goal, p_obj, config):
    """One control step along the path's goals: (goal_index, reached, success). The bar's centre within
    goal_tolerance_m of the current goal `p_goal` moves on to the next; past the last (n_goals) it succeeded.
    The env and the robot's goal tracker (deploy/goals.py) both step it."""
    reached = jnp.linalg.norm(p_goal - p_obj) < config.goal_tolerance_m
    goal_index = goal_index + (reached & (goal_index < config.n_goals)).astype(jnp.int32)
    return goal_index, reached, goal_index >= config.n_goals


def off_path(error, config):
    """The episode's failure: the bar further than max_path_error_m from its path."""
    return error > config.max_path_error_m


# The defaults these keys had before they became the paper's (or the original's): a saved run's config that
# lacks a key was trained with this value (ppo/checkpoint.run_env_overrides keeps a run's own values).
FORMER_DEFAULTS = {"episode_length": 400, "start_yaw": "path", "start_goal_max": 6,
                   "reward_config.scales.path_approach": 300.0}


class BiPush(BiTouchEnv):
    task = "bi_push"
    eval_metrics = ("trajectory_error_mm", "goals_reached", "success", "sinusoidal_path")
    eval_groups = ("sinusoidal_path", "trajectory_error_mm")  # the error for each type of path (0: linear)

    def __init__(self, config: ml_collections.ConfigDict):
        unknown = set(config.path_types) - set(PATH_KINDS)
        if not config.path_types or unknown:
            raise ValueError(f"path_types must be some of {tuple(PATH_KINDS)}, got {tuple(config.path_types)}")
        if config.eval_tests_per_path < 1:
            raise ValueError(f"eval_tests_per_path must be positive, got {config.eval_tests_per_path}")
        if not 0 <= config.start_goal_max < config.n_goals:
            raise ValueError(f"start_goal_max must be in [0, {config.n_goals - 1}], got {config.start_goal_max}")
        if config.start_yaw not in START_YAWS:
            raise ValueError(f"start_yaw must be one of {', '.join(START_YAWS)}, got {config.start_yaw!r}")
        lo, hi = config.forward_range
        if not -1.0 <= lo <= hi <= 1.0:
            raise ValueError(f"forward_range must be low,high with -1 <= low <= high <= 1, got {tuple(config.forward_range)}")
        super().__init__(config)

    def control_options(self):
        return dict(x_offset=float(self.config.forward_offset), x_range=tuple(map(float, self.config.forward_range)))

    @property
    def eval_episodes(self) -> int:
        return len(self.config.path_types) * self.config.eval_tests_per_path

    def eval_reset(self, rng, episode_index):
        """reset(rng) with the path type taken in turn (the paper's 10 tests of each) instead of drawn."""
        return self.reset(rng, path_index=episode_index % len(self.config.path_types), start_goal=0)

    def scene_objects(self):
        c = self.config
        sx, sy, sz = c.bar_size_m
        return [ObjectSpec("bar", "box", (sx / 2, sy / 2, sz / 2), (0.0, 0.0, c.table_height_m + sz / 2),
                           float(np.mean(c.bar_mass_kg)), rgba=(0.9, 0.6, 0.2, 1.0))]

    def sample_objects(self, rng):
        c = self.config
        size = jnp.asarray(c.bar_size_m)[None] / 2
        return ObjectParams(size, jax.random.uniform(rng, (1,), minval=c.bar_mass_kg[0], maxval=c.bar_mass_kg[1]))

    def goals(self, info):
        """(n_goals, 2) goal positions on the path and (n_goals,) tangent angles."""
        c = self.config
        xs = c.path_x_m[0] + c.goal_spacing_m * jnp.arange(1, c.n_goals + 1)
        ys = path_y(xs, info["path_kind"], info["path_param"], c.sine_period_m)
        return jnp.stack([xs, ys], -1), path_angle(xs, info["path_kind"], info["path_param"], c.sine_period_m)

    def reset_task(self, rng, obj, path_index=None, start_goal=None):
        c = self.config
        if start_goal is None:  # its own key (folded in) keeps the path draws as they are without it
            start_goal = jax.random.randint(jax.random.fold_in(rng, 0x5A), (), 0, c.start_goal_max + 1)
        k_kind, k_param = jax.random.split(rng)
        kinds = jnp.array([PATH_KINDS[t] for t in c.path_types])
        if path_index is None:
            path_index = jax.random.randint(k_kind, (), 0, len(kinds))
        kind = kinds[path_index]
        slope = jax.random.uniform(k_param, (), minval=c.linear_slope[0], maxval=c.linear_slope[1])
        amp = jax.random.uniform(k_param, (), minval=c.sine_amplitude_m[0], maxval=c.sine_amplitude_m[1])
        param = jnp.where(kind == 0, slope, amp)
        x0 = c.path_x_m[0] + c.goal_spacing_m * start_goal
        y0 = path_y(x0, kind, param, c.sine_period_m)
        yaw0 = path_angle(x0, kind, param, c.sine_period_m) if c.start_yaw == "path" else jnp.zeros(())
        half = obj.size[0]
        pose = jnp.array([x0, y0, half[2], jnp.cos(yaw0 / 2), 0.0, 0.0, jnp.sin(yaw0 / 2)])[None]
        # Sensors start just behind the bar's back face, normal to it, start_tcp_offset_m either side of its centre.
        rest = jnp.asarray(self.rest_tcp_task)
        back = jnp.array([jnp.cos(yaw0), jnp.sin(yaw0)])
        side = jnp.array([-jnp.sin(yaw0), jnp.cos(yaw0)])
        offs = jnp.array([-1.0, 1.0]) * c.start_tcp_offset_m  # arm1 on the -y side
        tcp_xy = jnp.array([x0, y0]) - (half[0] + 0.002) * back + offs[:, None] * side
        target = rest.at[:, :2].set(tcp_xy).at[:, 3].set(yaw0)
        info = dict(path_kind=kind, path_param=param, goal_index=jnp.asarray(start_goal, jnp.int32),
                    p_prev=jnp.array([x0, y0]), error_prev=jnp.zeros(()), error_sum=jnp.zeros(()),
                    error_steps=jnp.zeros(()))
        return pose, target, info

    def goal_obs(self, info):
        p, th = self.goals(info)
        i = jnp.minimum(info["goal_index"], self.config.n_goals - 1)
        absolute = jnp.array([p[i, 0], p[i, 1], jnp.cos(th[i]), jnp.sin(th[i])])
        if not self.config.goal_in_tcp_frame:
            return absolute
        tcp = self.task_frame(info["target"])
        yaw = mean_angle(tcp[:, 3])
        ahead_side = rotate2d(p[i] - tcp[:, :2].mean(0), -yaw)
        return jnp.concatenate([absolute, ahead_side, unit(th[i] - yaw)])

    def task_step(self, data, info, tcp):
        c = self.config
        obj = self.object_poses(data)[0]
        p_obj = obj[:2]
        goals_p, goals_th = self.goals(info)
        i = jnp.minimum(info["goal_index"], c.n_goals - 1)
        # The bar is symmetric under half turns: measure its yaw as the face normal nearest the push.
        th_obj = nearest_face_angle(obj[3], goals_th[i], faces=2)
        _, terms = bi_push_reward(goals_p[i], p_obj, goals_th[i], th_obj, tcp[:, 3], c.reward_config.scales)
        goal_index, reached, success = goal_step(info["goal_index"], goals_p[i], p_obj, c)
        error = distance_to_path(p_obj, info["path_kind"], info["path_param"], c.sine_period_m,
                                 (c.path_x_m[0], c.path_x_m[1] + 0.05))
        terms["progress"] = distance_progress(goals_p[-1], info["p_prev"], p_obj)
        terms["path_error"] = -error
        terms["path_approach"] = info["error_prev"] - error
        terms["goal"] = reached.astype(jnp.float32)
        done = success | off_path(error, c)
        # The paper's trajectory error: the bar's mean distance from the path over the episode so far.
        error_sum, n = info["error_sum"] + error, info["error_steps"] + 1.0
        info = dict(info, goal_index=goal_index, p_prev=p_obj, error_prev=error, error_sum=error_sum,
                    error_steps=n)
        metrics = dict(trajectory_error_mm=error_sum / n * 1000.0, path_error_mm=error * 1000.0,
                       goals_reached=goal_index.astype(jnp.float32),
                       success=success.astype(jnp.float32), sinusoidal_path=info["path_kind"].astype(jnp.float32))
        return terms, done, metrics, info
