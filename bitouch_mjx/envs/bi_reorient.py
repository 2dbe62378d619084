"""Bi-reorient: two arms turn an object at the table's centre to a goal angle about z while keeping its
centre in place, the sensors normal to its end faces (paper Sec. III-C-2, Eq. 2)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from bitouch_mjx.envs.base import BiTouchEnv, ObjectParams, common_config
from bitouch_mjx.envs.geometry import contact_points, cosine_distance, tip_targets, wrap_angle
from bitouch_mjx.models.scene import ObjectSpec


def default_config() -> ml_collections.ConfigDict:
    c = common_config("bi_reorient")
    # Longer than the original's 300 steps, which the paper's 200 mm objects need: turning one by 90° swings
    # each TCP along a quarter circle of radius 100 mm, π/2 x 100 = 157 mm, at the 5 mm/s of its sideways
    # (TCP-frame y) axis 314 steps, plus the 10-step hold: 324 (the original's objects, 140 mm at most: 230).
    c.episode_length = 400
    c.object_length_m = (0.05, 0.20)  # paper: U(50, 200) mm, between the two sensors
    c.object_depth_m = 0.05
    c.object_height_m = 0.10  # original
    c.object_mass_kg = 0.05  # original
    c.goal_angle_deg = (30.0, 90.0)  # paper: U(30°, 90°)
    c.goal_direction = "both"  # both | ccw | cw (the paper trained one policy per direction on the robot)
    # Training draws larger goal angles more often (paper): p(angle) ∝ (angle - 30°)^(bias - 1). The
    # paper's tests draw U(30°, 90°): evaluation (eval_reset) draws with eval_large_angle_bias.
    c.large_angle_bias = 2.0
    c.eval_large_angle_bias = 1.0
    c.n_subgoals = 10  # the goal angle split evenly, as a curriculum
    c.subgoal_tolerance_rad = 0.04  # original
    c.hold_steps = 10  # the final pose must hold this long
    c.desired_indentation_m = (0.003, 0.008)  # original: U(3, 8) mm, sets the desired contact points
    c.max_indentation_m = 0.008  # deeper than this counts as over-squeezing
    c.max_drift_m = 0.08  # object centre further than this from its start ends the episode
    c.reward_config = ml_collections.ConfigDict(dict(scales=dict(
        position=2.0,  # w1: object centre stays where it started, per m
        orientation=1.0,  # w2: object angle reaches the current subgoal, S(θ_goal, θ_obj)
        tip_alignment=2.0,  # w3: each sensor normal to the object's end face, Σ S
        contact_point=3.0,  # w4: each TCP at its desired contact point, Σ ‖p_ctrl − p_e‖ per m
        over_squeeze=1.0,  # penalty per mm of skin indentation beyond max_indentation_m
        success=0.0,  # not in the paper: bonus on the step the hold completes
        # Not in the paper: reward per rad turned towards the final goal angle, a training aid that leaves the
        # task (its ends and metrics) as it is; on by default, 0 in the 'paper' preset. The paper's orientation
        # term is 1 - cos of the angle to the current subgoal (<= 9° away), worth at most 0.012 a step and flat
        # near zero, and reaching a subgoal makes it worse (the next one is further). Without this term the
        # CPU run learned to hold the object still and never turned it (docs/tasks.md); 3 trained it.
        progress=3.0,
    )))
    return c


def bi_reorient_reward(p_obj0, p_obj, th_goal, th_obj, th_e, th_e_target, p_ctrl, p_e, indentation,
                       max_indentation, scales):
    """Eq. (2): R = -w1‖p0 - p‖ - w2 S(θg, θo) - w3 Σ S(θei, θei*) - w4 Σ ‖p_ctrl_i - p_ei‖, plus the
    paper's over-squeeze penalty. Returns (reward, {term: value}) with terms before scaling."""
    terms = dict(
        position=-jnp.linalg.norm(p_obj0 - p_obj),
        orientation=-cosine_distance(th_goal, th_obj),
        tip_alignment=-jnp.sum(cosine_distance(th_e, th_e_target)),
        contact_point=-jnp.sum(jnp.linalg.norm(p_ctrl - p_e, axis=-1)),
        over_squeeze=-jnp.sum(jnp.maximum(indentation - max_indentation, 0.0)) * 1000.0,
    )
    return sum(scales[k] * v for k, v in terms.items()), terms


def rotation_progress(th_goal, th_prev, th_now):
    """Radians turned towards th_goal between two steps (negative when turning away)."""
    return jnp.abs(wrap_angle(th_goal - th_prev)) - jnp.abs(wrap_angle(th_goal - th_now))


def subgoal_step(subgoal, hold, th_obj, goal_angle, config):
    """One control step of the paper's subgoal curriculum: (subgoal, hold, success). Subgoal k of n is k/n of
    the goal angle; it advances once the object's angle is within subgoal_tolerance_rad of it, and the last
    must then hold for hold_steps. The env and the robot's goal tracker (deploy/goals.py) both step it."""
    th_goal = goal_angle * subgoal / config.n_subgoals
    at_goal = jnp.abs(wrap_angle(th_obj - th_goal)) < config.subgoal_tolerance_rad
    last = subgoal >= config.n_subgoals
    subgoal = jnp.where(at_goal & ~last, subgoal + 1, subgoal)
    hold = jnp.where(at_goal & last, hold + 1, 0)
    return subgoal, hold, hold >= config.hold_steps


def episode_failed(p_obj, p_obj0, config):
    """The object (x, y, z, task frame) has drifted more than max_drift_m from its start, or fallen off the
    table (below its top, z = 0)."""
    return (jnp.linalg.norm(p_obj[:2] - p_obj0) > config.max_drift_m) | (p_obj[2] < 0.0)


# The defaults these keys had before they became the paper's: a saved run's config that lacks a key was
# trained with this value (ppo/checkpoint.run_env_overrides keeps a run's own values of these keys).
FORMER_DEFAULTS: dict = {}


class BiReorient(BiTouchEnv):
    task = "bi_reorient"
    eval_metrics = ("translation_error_mm", "orientation_error_deg", "success")
    eval_replaces = {"large_angle_bias": "eval_large_angle_bias"}

    def __init__(self, config):
        for key in ("large_angle_bias", "eval_large_angle_bias"):
            if not config[key] > 0:
                raise ValueError(f"{key} must be positive, got {config[key]}")
        super().__init__(config)

    def scene_objects(self):
        c = self.config
        return [ObjectSpec("object", "box", (c.object_depth_m / 2, max(c.object_length_m) / 2, c.object_height_m / 2),
                           (0.0, 0.0, c.table_height_m + c.object_height_m / 2), c.object_mass_kg)]

    def sample_objects(self, rng):
        c = self.config
        length = jax.random.uniform(rng, (), minval=c.object_length_m[0], maxval=c.object_length_m[1])
        size = jnp.array([[c.object_depth_m / 2, length / 2, c.object_height_m / 2]])
        return ObjectParams(size, jnp.array([c.object_mass_kg]))

    def eval_reset(self, rng, episode_index):
        """reset(rng) with the goal angle drawn as the paper's tests draw it."""
        return self.reset(rng, angle_bias=self.config.eval_large_angle_bias)

    def reset_task(self, rng, obj, angle_bias=None):
        c = self.config
        k_ang, k_dir, k_ind = jax.random.split(rng, 3)
        lo, hi = np.deg2rad(c.goal_angle_deg)
        u = jax.random.uniform(k_ang) ** (1.0 / (angle_bias or c.large_angle_bias))
        angle = lo + (hi - lo) * u
        sign = {"ccw": 1.0, "cw": -1.0}.get(c.goal_direction)
        if sign is None:
            sign = jnp.where(jax.random.bernoulli(k_dir), 1.0, -1.0)
        goal = sign * angle
        half_len = obj.size[0, 1]
        pose = jnp.array([[0.0, 0.0, c.object_height_m / 2, 1.0, 0.0, 0.0, 0.0]])
        target = jnp.asarray(self.rest_tcp_task).at[:, 1].set(jnp.array([-half_len, half_len]))
        info = dict(goal_angle=goal, subgoal=jnp.ones((), jnp.int32), hold=jnp.zeros((), jnp.int32),
                    p_obj0=jnp.zeros(2), th_prev=jnp.zeros(()),
                    indentation=jax.random.uniform(k_ind, (), minval=c.desired_indentation_m[0],
                                                   maxval=c.desired_indentation_m[1]))
        return pose, target, info

    def subgoal_angle(self, info):
        return info["goal_angle"] * info["subgoal"] / self.config.n_subgoals

    def goal_obs(self, info):
        th = self.subgoal_angle(info)
        return jnp.array([jnp.cos(th), jnp.sin(th), info["goal_angle"]])

    def task_step(self, data, info, tcp):
        c = self.config
        obj = self.object_poses(data)[0]
        p_obj, th_obj = obj[:2], obj[3]
        th_goal = self.subgoal_angle(info)
        length = info["object"].size[0, 1] * 2
        p_ctrl = contact_points(p_obj, th_obj, length, info["indentation"])
        press = -self.core_deflection(data)[:, 0]
        _, terms = bi_reorient_reward(info["p_obj0"], p_obj, th_goal, th_obj, tcp[:, 3], tip_targets(th_obj),
                                      p_ctrl, tcp[:, :2], press, c.max_indentation_m, c.reward_config.scales)
        subgoal, hold, success = subgoal_step(info["subgoal"], info["hold"], th_obj, info["goal_angle"], c)
        drift = jnp.linalg.norm(p_obj - info["p_obj0"])
        terms["progress"] = rotation_progress(info["goal_angle"], info["th_prev"], th_obj)
        terms["success"] = success.astype(jnp.float32)
        done = success | episode_failed(obj[:3], info["p_obj0"], c)
        info = dict(info, subgoal=subgoal, hold=hold, th_prev=th_obj)
        metrics = dict(
            translation_error_mm=drift * 1000.0,
            orientation_error_deg=jnp.rad2deg(jnp.abs(wrap_angle(th_obj - info["goal_angle"]))),
            subgoal=subgoal.astype(jnp.float32),
            success=success.astype(jnp.float32),
            indentation_mm=jnp.max(press) * 1000.0,
        )
        return terms, done, metrics, info
