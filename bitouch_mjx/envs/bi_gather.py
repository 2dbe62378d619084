"""Bi-gather: each arm pushes one cube toward the other until they are closer than ε (paper Sec. III-C-3,
Eqs. 3-4), with the goal-update mechanism (GUM) and random perturbation forces."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections

from bitouch_mjx.envs.base import BiTouchEnv, common_config
from bitouch_mjx.envs.geometry import cosine_distance, nearest_face_angle, wrap_angle
from bitouch_mjx.models.scene import ObjectSpec


def default_config() -> ml_collections.ConfigDict:
    c = common_config("bi_gather")
    # The paper's action (Sec. III-C): each arm's sideways (TCP-frame y) speed and turn, with the original's
    # automatic forward speed of auto_forward_fraction x max_speed_mps (0.8 x 5 = 4 mm/s, docs/reference.md §4).
    # "forward": each arm's forward speed and turn instead, no automatic speed (not in the paper).
    c.action = "lateral"
    c.auto_forward_fraction = 0.8  # original
    c.cube_size_m = (0.06, 0.06, 0.10)  # original
    c.cube_mass_kg = 0.4  # original
    c.x_range_m = (0.05, 0.20)  # paper: x_i ∈ (-1)^i [50, 200] mm
    c.y_range_m = (0.0, 0.10)  # paper: y_i ∈ (-1)^i [0, 100] mm
    c.success_distance_m = 0.09  # paper: ε = 90 mm
    c.use_gum = True
    c.gum_points = 10  # paper: n = 10 (tried 5, 10, 20)
    c.gum_interval = 75  # paper: h = 75 steps (tried 25, 50, 75, 100)
    c.gum_line = "objects"  # objects | tcps: the paper's curriculum trains on objects, then tcps
    # The curriculum in one training run (one compilation, not two): with gum_line=tcps, each training env
    # rebuilds its line through the objects for its first N episodes (wrappers' info['episodes_done']).
    # Counted from the start of each run (a resumed run counts again); evaluation has no counter, uses gum_line.
    c.gum_objects_episodes = 0
    c.perturbation_count = (0, 6)  # per training episode, drawn uniformly (inclusive)
    # Evaluation follows the paper's Table III: each count of this range in turn (episode i gets
    # lo + i mod (hi - lo + 1)), eval_tests_per_count episodes each (the paper ran 5 per count, 1 to 6).
    c.eval_perturbation_count = (1, 6)
    c.eval_tests_per_count = 5
    c.perturbation_force_n = (1.0, 5.0)  # paper: U(1, 5) N on an object's centre
    c.perturbation_duration_s = c.sim_dt_s  # one physics step, as PyBullet applies an external force
    c.reward_config = ml_collections.ConfigDict(dict(scales=dict(
        gather=1.0,  # w1: distance between the two cubes, per m
        tip_alignment=1.0,  # w2: each sensor normal to its cube's face, Σ S(θei, θoi)
        contact_point=1.0,  # w3: each TCP at its cube's desired contact point, per m
        subgoal=1.0,  # w4 (GUM): each cube to its subgoal on the target line, per m
        line_alignment=1.0,  # w5 (GUM): each cube's face along the target line, Σ S(θoi, θc)
        success=0.0,  # not in the paper: bonus on success
        # Not in the paper: per m the cubes come closer in a step, a training aid that leaves the task (its
        # ends and metrics) as it is; on by default, 0 in the 'paper' preset. The distance terms alone
        # move a step's reward by ~0.001 per mm gained, lost in the noise of the others (no learning in
        # 0.16 M CPU steps with the forward-speed action), and the GUM subgoal term jumps back by a point
        # spacing each time a cube passes a point. At 20 per m (0.02 a step at full speed) 0.45 M CPU steps
        # learned nothing (0/20); at 100, as bi_push, 4/20.
        progress=100.0,
    )))
    return c


def bi_gather_reward(p_o, th_o, p_e, th_e, p_ctrl, scales):
    """Eq. (3): R = -w1‖p_o1 - p_o2‖ - w2 Σ S(θei, θoi) - w3 Σ ‖p_ctrl_oi - p_ei‖.
    p_o, p_e, p_ctrl: (2, 2); th_o (face angles), th_e: (2,). Returns (reward, terms before scaling)."""
    terms = dict(
        gather=-jnp.linalg.norm(p_o[0] - p_o[1]),
        tip_alignment=-jnp.sum(cosine_distance(th_e, th_o)),
        contact_point=-jnp.sum(jnp.linalg.norm(p_ctrl - p_e, axis=-1)),
    )
    return sum(scales[k] * v for k, v in terms.items()), terms


def bi_gather_gum_reward(p_o, th_o, p_g, th_line, scales):
    """Eq. (4)'s extra GUM terms: - w4 Σ ‖p_gi - p_oi‖ - w5 Σ S(θoi, θ_line_i), θ_line_i the target line's
    direction as seen by cube i (cube 2 moves the opposite way). Returns (reward, terms before scaling)."""
    terms = dict(
        subgoal=-jnp.sum(jnp.linalg.norm(p_g - p_o, axis=-1)),
        line_alignment=-jnp.sum(cosine_distance(th_o, th_line)),
    )
    return sum(scales[k] * v for k, v in terms.items()), terms


def gum_points(a, b, n: int):
    """n points at equal spacing on the target line from a to b, endpoints excluded: a + k/(n+1)(b - a)."""
    t = jnp.arange(1, n + 1) / (n + 1)
    return a + t[:, None] * (b - a)


def gum_update(points, t, line, interval: int, n: int):
    """The goal-update mechanism (paper Sec. III-C-3): every `interval` steps (t counts control steps from 1)
    the target line's n points are rebuilt on `line` (2, 2), its two end points; in between they stay."""
    return jnp.where((t % interval) == 0, gum_points(line[0], line[1], n), points)


def gathered(distance, config):
    """The task's success: the cube centres closer than ε (success_distance_m)."""
    return distance < config.success_distance_m


def fell_off(z_objs):
    """The episode's failure: a cube below the table top (task frame z = 0) by more than 50 mm."""
    return jnp.any(z_objs < -0.05)


def gum_subgoals(points, p_o):
    """Each cube's subgoal: the line point nearest to it among those still ahead of it (toward the other
    cube); the last point ahead is kept once a cube has passed them all."""
    a, b = points[0], points[-1]
    d = (b - a) / jnp.maximum(jnp.linalg.norm(b - a), 1e-9)
    s_pts = (points - a) @ d  # arc position of each point along the line
    s_o = (p_o - a) @ d  # and of each cube
    dist = jnp.linalg.norm(points[None] - p_o[:, None], axis=-1)  # (2, n)
    ahead = jnp.stack([s_pts > s_o[0], s_pts < s_o[1]])
    fallback = jnp.stack([jnp.full_like(dist[0], jnp.inf).at[-1].set(0.0),
                          jnp.full_like(dist[1], jnp.inf).at[0].set(0.0)])
    score = jnp.where(ahead, dist, jnp.where(jnp.any(ahead, axis=1, keepdims=True), jnp.inf, fallback))
    return points[jnp.argmin(score, axis=1)]


def objects_episodes_left(first: int, env_steps: int, num_envs: int, episode_length: int) -> int:
    """gum_objects_episodes for a run resumed after `env_steps` steps of its own: the resumed envs count their
    episodes from 0 again, so the rounds of episodes already trained (num_envs x episode_length steps each)
    come off; rounded down, so no env gets fewer object-line episodes than asked."""
    return max(0, first - max(env_steps, 0) // (num_envs * episode_length))


ACTIONS = ("lateral", "forward")  # config `action`: the paper's, and forward speed with turn

# The defaults these keys had before they became the paper's: a saved run's config that lacks a key was
# trained with this value (ppo/checkpoint.run_env_overrides keeps a run's own values of these keys).
FORMER_DEFAULTS = {"action": "forward"}


class BiGather(BiTouchEnv):
    task = "bi_gather"
    # start_distance_mm: with the paper's action both sensors advance at 4 mm/s and close the gap by 0.8 mm a
    # step, so a 300-step episode cannot gather cubes that start much more than 240 + 90 = 330 mm apart
    # (1 mm a step and 390 mm with the forward-speed action at its 5 mm/s); a table row is read against it.
    eval_metrics = ("success", "steps_to_success", "perturbations", "scheduled_perturbations",
                    "start_distance_mm")
    eval_groups = ("scheduled_perturbations", "success")  # Table III: success by perturbation count
    eval_replaces = {"perturbation_count": "eval_perturbation_count"}  # eval_reset sets the count

    def __init__(self, config: ml_collections.ConfigDict):
        if config.gum_line not in ("objects", "tcps"):
            raise ValueError(f"gum_line must be objects or tcps, got {config.gum_line!r}")
        if config.gum_objects_episodes < 0:
            raise ValueError(f"gum_objects_episodes must not be negative, got {config.gum_objects_episodes}")
        for key in ("perturbation_count", "eval_perturbation_count"):
            if len(config[key]) != 2:
                raise ValueError(f"{key} must be two counts low,high, got {config[key]!r}")
            lo, hi = config[key]
            if not 0 <= lo <= hi:
                raise ValueError(f"{key} must be two counts 0 <= low <= high, got {tuple(config[key])}")
        if config.eval_tests_per_count < 1:
            raise ValueError(f"eval_tests_per_count must be positive, got {config.eval_tests_per_count}")
        if config.action not in ACTIONS:
            raise ValueError(f"action must be one of {', '.join(ACTIONS)}, got {config.action!r}")
        if not 0.0 <= config.auto_forward_fraction <= 1.0:
            raise ValueError(f"auto_forward_fraction must be in [0, 1], got {config.auto_forward_fraction}")
        super().__init__(config)

    def control_options(self):
        if self.config.action == "forward":
            return dict(action_axes=("x", "rz"), x_offset=0.0)
        return dict(action_axes=("y", "rz"), x_offset=float(self.config.auto_forward_fraction))

    @property
    def _max_perturbations(self) -> int:
        return max(self.config.perturbation_count[1], self.config.eval_perturbation_count[1], 1)

    @property
    def eval_episodes(self) -> int:
        lo, hi = self.config.eval_perturbation_count
        return (hi - lo + 1) * self.config.eval_tests_per_count

    def eval_reset(self, rng, episode_index):
        """reset(rng) with the episode's perturbation count set by the paper's protocol instead of drawn."""
        lo, hi = self.config.eval_perturbation_count
        state = self.reset(rng)
        count = jnp.asarray(lo + episode_index % (hi - lo + 1), jnp.int32)
        return state.replace(info=dict(state.info, perturb_count=count))

    def scene_objects(self):
        c = self.config
        half = tuple(s / 2 for s in c.cube_size_m)
        z = c.table_height_m + half[2]
        return [ObjectSpec("cube1", "box", half, (-0.1, -0.05, z), c.cube_mass_kg, (0.9, 0.3, 0.3, 1.0)),
                ObjectSpec("cube2", "box", half, (0.1, 0.05, z), c.cube_mass_kg, (0.3, 0.8, 0.3, 1.0))]

    def reset_task(self, rng, obj):
        c = self.config
        k_xy, k_n, k_t, k_f, k_dir, k_obj = jax.random.split(rng, 6)
        u = jax.random.uniform(k_xy, (2, 2))
        x = c.x_range_m[0] + u[:, 0] * (c.x_range_m[1] - c.x_range_m[0])
        y = c.y_range_m[0] + u[:, 1] * (c.y_range_m[1] - c.y_range_m[0])
        sign = jnp.array([-1.0, 1.0])  # (-1)^i for i = 1, 2
        p_o = jnp.stack([sign * x, sign * y], -1)
        half = obj.size[:, 2]
        pose = jnp.concatenate([p_o, half[:, None], jnp.tile(jnp.array([1.0, 0, 0, 0]), (2, 1))], -1)
        rest = jnp.asarray(self.rest_tcp_task)
        # Each sensor starts just behind its cube's outer face, pointing at the other cube along x.
        tcp_x = p_o[:, 0] + sign * (obj.size[:, 0] + 0.003)
        target = rest.at[:, 0].set(tcp_x).at[:, 1].set(p_o[:, 1])
        n = self._max_perturbations
        # Slots beyond perturb_count stay unused (perturb); eval_reset sets the count, not the draws.
        count = jax.random.randint(k_n, (), c.perturbation_count[0], c.perturbation_count[1] + 1)
        steps = jax.random.randint(k_t, (n,), 1, c.episode_length)
        force = jax.random.uniform(k_f, (n,), minval=c.perturbation_force_n[0], maxval=c.perturbation_force_n[1])
        direction = jax.random.uniform(k_dir, (n,), minval=-jnp.pi, maxval=jnp.pi)
        which = jax.random.randint(k_obj, (n,), 0, 2)
        line = self._line(p_o, rest[:, :2].at[:, 0].set(tcp_x).at[:, 1].set(p_o[:, 1]))
        gap = jnp.linalg.norm(p_o[0] - p_o[1])
        info = dict(t=jnp.zeros((), jnp.int32), gum=gum_points(line[0], line[1], c.gum_points),
                    perturb_step=steps, perturb_count=count, perturb_force=force, perturb_dir=direction,
                    perturb_obj=which,
                    perturbations=jnp.zeros(()), success_step=jnp.full((), -1.0, jnp.float32),
                    gap_prev=gap, gap_start=gap)
        return pose, target, info

    def _line(self, p_o, p_tcp, info=None):
        """The GUM target line's end points: through the cube centres or through the TCPs."""
        c = self.config
        if c.gum_line == "objects":
            return p_o
        if c.gum_objects_episodes and info is not None and "episodes_done" in info:
            return jnp.where(info["episodes_done"] < c.gum_objects_episodes, p_o, p_tcp)
        return p_tcp

    def goal_obs(self, info):
        # The policy sees the target line as the real robot can: its two end points are TCP-observable
        # under the tcps line source; with the objects source they are the training-time privilege.
        return jnp.concatenate([info["gum"][0], info["gum"][-1]])

    # A force acts on one cube for perturbation_duration_s at each sampled step. Slots that fall on the same
    # step each push their own cube (their forces add), and each counts as a perturbation.
    def perturb(self, data, info):
        slots = jnp.arange(info["perturb_step"].shape[0])
        active = (info["perturb_step"] == info["t"]) & (slots < info["perturb_count"])
        ang = info["perturb_dir"]
        f = jnp.stack([jnp.cos(ang), jnp.sin(ang), jnp.zeros_like(ang)], -1) * jnp.where(
            active, info["perturb_force"], 0.0)[:, None]
        body = jnp.asarray(self._obj_bodies)[info["perturb_obj"]]
        xfrc = jnp.zeros_like(data.xfrc_applied).at[body, :3].add(f)
        info = dict(info, perturbations=info["perturbations"] + jnp.sum(active))
        return data.replace(xfrc_applied=xfrc), info

    @property
    def perturb_substeps(self) -> int:
        return max(1, int(round(self.config.perturbation_duration_s / self.config.sim_dt_s)))

    def task_step(self, data, info, tcp):
        c = self.config
        objs = self.object_poses(data)
        p_o = objs[:, :2]
        push_dir = jnp.asarray(self.rest_tcp_task)[:, 3]
        th_o = nearest_face_angle(objs[:, 3], push_dir)  # cube faces facing each sensor
        towards = p_o[::-1] - p_o
        towards = towards / jnp.maximum(jnp.linalg.norm(towards, axis=-1, keepdims=True), 1e-9)
        p_ctrl = p_o - (info["object"].size[:, 0])[:, None] * towards  # back face centre, on the line
        _, terms = bi_gather_reward(p_o, th_o, tcp[:, :2], tcp[:, 3], p_ctrl, c.reward_config.scales)
        t = info["t"] + 1
        gum = gum_update(info["gum"], t, self._line(p_o, tcp[:, :2], info), c.gum_interval, c.gum_points)
        th_c = jnp.arctan2(gum[-1, 1] - gum[0, 1], gum[-1, 0] - gum[0, 0])
        th_line = jnp.stack([th_c, th_c + jnp.pi])
        _, gum_terms = bi_gather_gum_reward(p_o, nearest_face_angle(objs[:, 3], th_line), gum_subgoals(gum, p_o),
                                            th_line, c.reward_config.scales)
        distance = jnp.linalg.norm(p_o[0] - p_o[1])
        success = gathered(distance, c)
        # Eq. (4) with GUM, Eq. (3) without: the GUM terms are then logged, not paid.
        terms.update(gum_terms if c.use_gum else {}, success=success.astype(jnp.float32),
                     progress=info["gap_prev"] - distance)
        done = success | fell_off(objs[:, 2])
        success_step = jnp.where((info["success_step"] < 0) & success, t.astype(jnp.float32), info["success_step"])
        info = dict(info, t=t, gum=gum, success_step=success_step, gap_prev=distance)
        metrics = dict(gum_terms, success=success.astype(jnp.float32), distance_mm=distance * 1000.0,
                       steps_to_success=jnp.where(success, t, 0).astype(jnp.float32),
                       perturbations=info["perturbations"],
                       scheduled_perturbations=info["perturb_count"].astype(jnp.float32),
                       line_angle_deg=jnp.rad2deg(wrap_angle(th_c)),
                       start_distance_mm=info["gap_start"] * 1000.0)
        return terms, done, metrics, info
