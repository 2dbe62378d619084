"""Bi-lift (the paper's preliminary task): the two sensors squeeze an object from either side while rising
at a constant speed, and must carry it up through a ladder of goals (docs/reference.md §4)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections

from bitouch_mjx.envs.base import BiTouchEnv, ObjectParams, common_config
from bitouch_mjx.envs.geometry import contact_points, cosine_distance, distance_progress, tip_targets
from bitouch_mjx.models.scene import ObjectSpec


def default_config() -> ml_collections.ConfigDict:
    c = common_config("bi_lift")
    # Longer than the original's 300 steps: the top goal is 10 x 18 = 180 mm up, at the constant 5 mm/s
    # 360 steps (300 steps rise 150 mm, short of the top two goals).
    c.episode_length = 400
    c.object_length_m = (0.05, 0.14)  # original, between the two sensors
    c.object_section_m = 0.05  # depth and height
    c.object_mass_kg = 0.05  # original
    c.lift_speed_mps = 0.005  # constant upward TCP speed (original)
    c.n_goals = 11  # original: 11 goals ...
    c.goal_spacing_m = 0.018  # ... 18 mm apart upward, the first at the start height
    c.goal_tolerance_m = 0.009  # half the spacing
    c.desired_indentation_m = 0.004
    # Dropped (the episode ends) once the object's centre is this far below the sensors': past half its
    # 50 mm height the tips are above its top face, and as they only rise, the top goal is out of reach.
    c.drop_lag_m = 0.03
    # How far each sensor starts into the object's end face, drawn per episode from this range (negative: a
    # gap). The original always starts 5 mm in (embed_dist), the default. From there holding still carries
    # the object to the top goal in 19 of 20 episodes: the task needs no policy. From a gap (e.g. -0.005,
    # 0.005, not in the original) the policy must close the grip from what it feels, then hold it.
    c.start_indentation_range_m = (0.005, 0.005)
    c.reward_config = ml_collections.ConfigDict(dict(scales=dict(
        height=1.0,  # object centre to the current goal, per m
        tip_alignment=1.0,  # each sensor normal to the object's end face, Σ S
        contact_point=1.0,  # each TCP at its desired contact point, per m
        goal=0.0,  # not in the original: bonus per goal reached
        # Not in the original: per m the object moves towards the top goal, a training aid that leaves the task
        # (its ends and metrics) as it is; on by default, 0 in the 'paper' preset. The height term measures the
        # distance to the current goal, which moves up 18 mm each time one is reached, so carrying the
        # object scores barely better than leaving it on the table (a CPU run learnt to leave it there).
        # 100 per m makes carrying it at the 5 mm/s of the sensors worth 0.05 a step.
        progress=100.0,
    )))
    return c


def bi_lift_reward(p_goal, p_obj, th_e, th_e_target, p_ctrl, p_e, scales):
    """R = -w1‖p_goal - p_obj‖ - w2 Σ S(θei, θei*) - w3 Σ ‖p_ctrl_i - p_ei‖ (all weights 1 in the original).
    Returns (reward, terms before scaling)."""
    terms = dict(
        height=-jnp.linalg.norm(p_goal - p_obj),
        tip_alignment=-jnp.sum(cosine_distance(th_e, th_e_target)),
        contact_point=-jnp.sum(jnp.linalg.norm(p_ctrl - p_e, axis=-1)),
    )
    return sum(scales[k] * v for k, v in terms.items()), terms


def long_axis_yaw(quat):
    """Yaw of a box from its long (body y) axis projected on the table, from a (w, x, y, z) quaternion.
    The held box can spin about the line through the two contacts (body y; no torsional friction): a
    half-turn leaves it physically as it was but moves its Euler yaw by 180°, which the tip-alignment
    and contact-point terms would punish. The long axis does not move."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.arctan2(1 - 2 * (x * x + z * z), 2 * (x * y - w * z)) - jnp.pi / 2


def goal_height(goal_index, z0, config):
    """The height of goal `goal_index` (the last once all are reached): z0 plus goal_spacing_m per goal."""
    return z0 + config.goal_spacing_m * jnp.minimum(goal_index, config.n_goals - 1)


def goal_step(goal_index, z_obj, z0, config):
    """One control step up the goal heights: (goal_index, reached, success). The object's centre within
    goal_tolerance_m of the current goal's height moves on to the next; past the last (n_goals) it succeeded.
    The env and the robot's goal tracker (deploy/goals.py) both step it."""
    reached = jnp.abs(z_obj - goal_height(goal_index, z0, config)) < config.goal_tolerance_m
    goal_index = goal_index + (reached & (goal_index < config.n_goals)).astype(jnp.int32)
    return goal_index, reached, goal_index >= config.n_goals


def was_dropped(p_obj, tcp_z, config):
    """The episode's failure: the object (x, y, z, task frame) lags drop_lag_m below the TCPs' mean height
    or has left them sideways (0.1 m). Not a height test alone: the table holds a dropped object at its start."""
    return (p_obj[2] < jnp.mean(tcp_z) - config.drop_lag_m) | (jnp.linalg.norm(p_obj[:2]) > 0.1)


# The defaults these keys had before they became the original's: a saved run's config that lacks a key was
# trained with this value (ppo/checkpoint.run_env_overrides keeps a run's own values of these keys).
FORMER_DEFAULTS = {"start_indentation_range_m": (-0.005, 0.005)}


class BiLift(BiTouchEnv):
    task = "bi_lift"
    eval_metrics = ("goal_reached", "goals_reached", "height_mm")

    def __init__(self, config):
        super().__init__(config)
        cfg = self.controller.cfg
        import dataclasses

        self.controller.cfg = dataclasses.replace(cfg, constant_velocity_mps=(0.0, 0.0, config.lift_speed_mps))

    def scene_objects(self):
        c = self.config
        s = c.object_section_m / 2
        return [ObjectSpec("object", "box", (s, max(c.object_length_m) / 2, s), (0.0, 0.0, c.table_height_m + s),
                           c.object_mass_kg, rgba=(0.6, 0.3, 0.8, 1.0))]

    def sample_objects(self, rng):
        c = self.config
        length = jax.random.uniform(rng, (), minval=c.object_length_m[0], maxval=c.object_length_m[1])
        s = c.object_section_m / 2
        return ObjectParams(jnp.array([[s, length / 2, s]]), jnp.array([c.object_mass_kg]))

    def reset_task(self, rng, obj):
        c = self.config
        half = obj.size[0]
        pose = jnp.array([[0.0, 0.0, half[2], 1.0, 0.0, 0.0, 0.0]])
        lo, hi = c.start_indentation_range_m
        y = half[1] - jax.random.uniform(rng, (), minval=lo, maxval=hi)
        target = jnp.asarray(self.rest_tcp_task).at[:, 1].set(jnp.array([-y, y]))
        target = target.at[:, 2].set(half[2])
        return pose, target, dict(goal_index=jnp.zeros((), jnp.int32), z0=half[2], p_prev=pose[0, :3])

    def goal_height(self, info):
        return goal_height(info["goal_index"], info["z0"], self.config)

    def goal_obs(self, info):
        return jnp.array([self.goal_height(info), info["goal_index"] / self.config.n_goals])

    def task_step(self, data, info, tcp):
        c = self.config
        obj = self.object_poses(data)[0]
        p_obj = obj[:3]
        yaw = long_axis_yaw(data.qpos[self._obj_qpos[0] + 3:self._obj_qpos[0] + 7])
        z_goal = self.goal_height(info)
        p_goal = jnp.array([0.0, 0.0, z_goal])
        length = info["object"].size[0, 1] * 2
        p_ctrl = contact_points(obj[:2], yaw, length, c.desired_indentation_m)
        _, terms = bi_lift_reward(p_goal, p_obj, tcp[:, 3], tip_targets(yaw), p_ctrl, tcp[:, :2],
                                  c.reward_config.scales)
        goal_index, reached, success = goal_step(info["goal_index"], p_obj[2], info["z0"], c)
        dropped = was_dropped(p_obj, tcp[:, 2], c)
        # A drop hands back all the progress so far, or throwing the object up and out would pay.
        p_top = jnp.array([0.0, 0.0, info["z0"] + c.goal_spacing_m * (c.n_goals - 1)])
        p_end = jnp.where(dropped, jnp.array([0.0, 0.0, info["z0"]]), p_obj)
        terms["progress"] = distance_progress(p_top, info["p_prev"], p_end)
        terms["goal"] = reached.astype(jnp.float32)
        done = success | dropped
        info = dict(info, goal_index=goal_index, p_prev=p_obj)
        metrics = dict(goal_reached=success.astype(jnp.float32), goals_reached=goal_index.astype(jnp.float32),
                       height_mm=(p_obj[2] - info["z0"]) * 1000.0)
        return terms, done, metrics, info
