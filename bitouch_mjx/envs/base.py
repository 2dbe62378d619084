"""A small MJX base env shared by the four Bi-Touch tasks, compatible with brax's training wrappers.

`reset(rng) -> State` and `step(state, action) -> State` are pure functions of JAX arrays. The task's
own bookkeeping (TCP targets, goals, counters, its rng) lives in `state.info`, so that `step` is pure and
a full reset (see `wrappers.ResamplingAutoResetWrapper`) re-samples everything.

Object shapes and masses that a task randomises per episode are kept in `state.info["object"]`, and the
domain-randomisation scales (config `randomise`) in `state.info["dynamics"]`; both are put into the model at
each step (`model.replace(...)`), so one compiled env covers every object size and every sampled dynamics.
"""
from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp
import ml_collections
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from bitouch_mjx.models import layouts, scene
from bitouch_mjx.models.controller import TcpController
from bitouch_mjx.models.sim import physics_steps
from bitouch_mjx.observation import PRIVILEGED_KEY, PROPRIO_KEY, TACTILE_KEY


# Twice bi_gather's mean under random commands (8 per world on 8,192 envs): an overflow drops contacts.
WARP_CONTACTS_PER_WORLD = 16


# Scene and control settings a task's config carries under their models/ names and units (each one's meaning
# and default: models/scene.py SceneConfig, models/controller.py ControlConfig, the task's layout's values).
SCENE_KEYS = ("base_spacing_m", "table_height_m", "skin_stiffness_npm", "skin_damping_nspm", "arm_armature_kgm2",
              "arm_drive", "table_contact", "object_contact_steps", "tip_friction", "table_friction", "sim_dt_s",
              "solver_iterations", "solver_ls_iterations", "impratio")
CONTROL_KEYS = ("ctrl_dt_s", "max_speed_mps", "max_yaw_rate_radps")  # action 1 = these speeds


def common_config(task: str) -> ml_collections.ConfigDict:
    """Keys every task has; the task's default_config() adds its own and its reward scales."""
    lay = layouts.LAYOUTS[task]()
    return ml_collections.ConfigDict(dict(
        task=task,
        episode_length=300,  # control steps
        # Tactile images: mode depth | markers | indentation, square size in pixels (paper: 128²).
        tactile_enabled=True,
        image_mode="depth",
        image_size=128,
        tactip="mini_right_angle",  # the sensor's geometry: a key of tactile.config.SENSORS
        # Not in the paper: the critic also sees a privileged vector (object poses, skin forces, the task's
        # goal, object sizes, randomised scales). Off: the observation has no 'privileged' key, and the critic
        # sees what the policy sees, as the paper's (Stable-Baselines3) PPO.
        privileged_critic=True,
        **{key: getattr(lay.scene, key) for key in SCENE_KEYS},
        **{key: getattr(lay.control, key) for key in CONTROL_KEYS},
        # A world whose speeds exceed this (m/s or rad/s) or turn non-finite is reset and counted.
        max_qvel=50.0,
        # Physics implementation: "jax" (MJX) or "warp" (MuJoCo Warp through MJX; needs warp-lang). Warp
        # keeps one contact buffer for all worlds of a batch: warp_naconmax, its size, is set by train,
        # evaluate and bench to warp_contacts_per_world x the batch's worlds when left 0 (random commands
        # use 5 per world in bi_reorient, 8 in bi_gather on 8,192 envs); warp_njmax is constraint rows per world.
        impl="jax",
        warp_contacts_per_world=WARP_CONTACTS_PER_WORLD,
        warp_naconmax=0,
        warp_njmax=64,
        # Randomisation for sim-to-real, all off by default. Dynamics: each episode scales these by a factor
        # drawn from U(low, high), e.g. --set randomise.tip_friction=0.8,1.2; (1, 1) leaves a quantity as built
        # and out of the compiled step. Friction: the pairs' sliding coefficients (tip-object and tip-tip;
        # object-table); skin_stiffness: the TacTip cores' springs; object_mass: on top of the task's own mass
        # sampling. Images (every image, every step; tactile/randomise.py): shift up to ±image_shift_px, blur σ
        # up to image_blur_px, gain 1 ± image_gain, additive noise of σ image_noise.
        randomise=ml_collections.ConfigDict(dict(
            tip_friction=(1.0, 1.0), table_friction=(1.0, 1.0), skin_stiffness=(1.0, 1.0), object_mass=(1.0, 1.0),
            image_shift_px=0.0, image_blur_px=0.0, image_gain=0.0, image_noise=0.0)),
    ))


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class ObjectParams:
    """Per-episode shape and mass of the task's objects, one row per object."""

    size: jax.Array  # (n_obj, 3) geom half-sizes, m
    mass: jax.Array  # (n_obj,) kg


def pose_features(poses) -> jnp.ndarray:
    """(n, 4+) x, y, z, yaw rows → (n, 5) x, y, z, cos yaw, sin yaw: how TCPs and objects enter observations
    (and the deploy loop's `proprio`), continuous across the yaw wrap."""
    yaw = poses[:, 3]
    return jnp.concatenate([poses[:, :3], jnp.cos(yaw)[:, None], jnp.sin(yaw)[:, None]], -1)


def box_inertia(size, mass):
    """(n_obj, 3) principal inertia (kg m²) of solid boxes from half-sizes (n_obj, 3) and masses (n_obj,): every
    task's objects are boxes (a sphere's or capsule's half-sizes would give a wrong, singular inertia)."""
    sx, sy, sz = size[:, 0], size[:, 1], size[:, 2]
    return mass[:, None] / 3.0 * jnp.stack([sy**2 + sz**2, sx**2 + sz**2, sx**2 + sy**2], -1)


DYNAMICS_RANDOMISED = ("tip_friction", "table_friction", "skin_stiffness", "object_mass")


def randomised_scales(config: ml_collections.ConfigDict) -> dict[str, tuple[float, float]]:
    """The config's dynamics randomisation ranges that are not (1, 1); ValueError for a bad range or a
    negative image amplitude."""
    for name, value in config.randomise.items():
        if name.startswith("image_") and not value >= 0.0:
            raise ValueError(f"randomise.{name} must not be negative, got {value}")
    out = {}
    for name in DYNAMICS_RANDOMISED:
        rng = config.randomise[name]
        if len(rng) != 2 or not 0.0 < rng[0] <= rng[1]:
            raise ValueError(f"randomise.{name} must be (low, high) with 0 < low <= high, got {tuple(rng)}")
        if tuple(rng) != (1.0, 1.0):
            out[name] = (float(rng[0]), float(rng[1]))
    return out


# 1 on a step where an observation or the reward was not finite (and was zeroed); it shows in the training logs.
NONFINITE_METRIC = "nonfinite_obs"


def zero_nonfinite(obs: dict, reward: jax.Array, unstable) -> tuple[dict, jax.Array, jax.Array]:
    """The one NaN guard between the physics and the learner, whose parameters a single NaN would all turn
    into NaN: on an unstable step the observations and the reward are 0 (the state was sanitised, nothing was
    measured); on any step a non-finite entry is 0. Returns (obs, reward, 1.0 if any entry was not finite)."""
    nonfinite = ~jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves((obs, reward))]))

    def clean(x):
        return jnp.where(unstable, 0.0, jnp.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0))

    return jax.tree.map(clean, obs), clean(reward), nonfinite.astype(jnp.float32)


class TaskEnv(Env):
    """The contract of every task env (the four tasks and any registered one): brax's Env API (reset, step,
    observation_size, action_size) and what train, evaluate and the robot loop read of a task; defaults here.

    obs: TACTILE_KEY ('pixels/tactile', (2, H, W) images), 'proprio' (P,), and 'privileged' (Q,) when the
    critic has more (bitouch_mjx/observation.py). Observations and reward must be finite: nothing between
    the env and the learner checks them again (BiTouchEnv's step ends in `zero_nonfinite`).
    """

    config: ml_collections.ConfigDict  # the resolved task config: episode_length, ctrl_dt_s, reward_config, ...
    eval_metrics: tuple[str, ...] = ()  # the task's paper table row; () = every metric the env logs
    headline_metric: str = ""  # the progress bar's metric; "" = the first of the table row
    eval_episodes: int = 0  # the paper's number of tests; 0 = evaluate's default
    eval_groups: tuple[str, str] | None = None  # (by, metric): a table of `metric` for each value of `by`
    eval_replaces: dict[str, str] = {}  # {training key: the key evaluation draws with instead}

    def eval_reset(self, rng: jax.Array, episode_index) -> State:
        """Episode `episode_index` of the task's evaluation protocol; default: a training reset."""
        return self.reset(rng)


class BiTouchEnv(TaskEnv):
    """Base env: the scene, the TCP controller, the tactile images and the instability guard."""

    task: str = ""

    def __init__(self, config: ml_collections.ConfigDict):
        self.config = config
        lay = layouts.LAYOUTS[self.task]()
        dz = config.table_height_m - lay.scene.table_height_m
        self._origin = np.array([*lay.task_origin, config.table_height_m])
        scene_cfg = dataclasses.replace(lay.scene, **{k: config[k] for k in SCENE_KEYS},
                                        objects=tuple(self.scene_objects()))
        shift = np.array([0.0, 0.0, dz, 0.0])
        control_cfg = dataclasses.replace(
            lay.control, **{k: config[k] for k in CONTROL_KEYS}, **self.control_options(),
            workspace_low=tuple(map(tuple, np.asarray(lay.control.workspace_low) + shift)),
            workspace_high=tuple(map(tuple, np.asarray(lay.control.workspace_high) + shift)))
        self.scene_config = scene_cfg
        self.mj_model = scene.build_model(scene_cfg)
        if config.impl not in ("jax", "warp"):
            raise ValueError(f"unknown impl {config.impl!r}; choose from jax, warp")
        if config.warp_naconmax < 0 or config.warp_contacts_per_world <= 0:
            raise ValueError("warp_naconmax must be >= 0 and warp_contacts_per_world positive")
        self._warp = config.impl == "warp"
        if self._warp:
            try:
                import warp  # noqa: F401  (MJX's own check raises a RuntimeError deep in put_model)
            except ImportError:
                raise ValueError("impl=warp needs warp-lang: pip install -e '.[warp]' (or --set impl=jax)") from None
        self.mjx_model = mjx.put_model(self.mj_model, impl=config.impl)
        if self._warp:
            self.mjx_model = _quiet_iteration_caps(self.mjx_model)
        self.controller = TcpController(self.mj_model, config.base_spacing_m, control_cfg, config.arm_drive)
        self.rest_tcp = np.asarray(lay.rest_tcp, np.float32) + shift.astype(np.float32)
        self.rest_tcp_task = self.rest_tcp - np.array([*self._origin, 0.0], np.float32)
        self.n_substeps = int(round(config.ctrl_dt_s / config.sim_dt_s))
        m = self.mj_model
        self._obj_geoms = np.array([m.geom(f"{o.name}_geom").id for o in scene_cfg.objects], int)
        self._obj_bodies = np.array([m.body(o.name).id for o in scene_cfg.objects], int)
        self._obj_qpos = np.array([m.jnt_qposadr[m.joint(f"{o.name}_free").id] for o in scene_cfg.objects], int)
        self._obj_dof = np.array([m.jnt_dofadr[m.joint(f"{o.name}_free").id] for o in scene_cfg.objects], int)
        self._core_joints = np.array([m.joint(f"{a}/core_{ax}").id for a in scene.ARMS for ax in "xyz"], int)
        self._core_qpos = m.jnt_qposadr[self._core_joints].reshape(len(scene.ARMS), 3)
        cores = {m.geom(f"{a}/core_geom").id for a in scene.ARMS}
        table = m.geom(scene.TABLE_GEOMS[config.table_contact]).id
        pairs = list(zip(m.pair_geom1, m.pair_geom2))
        self._tip_pairs = np.array([i for i, p in enumerate(pairs) if cores & set(p)], int)
        self._table_pairs = np.array([i for i, p in enumerate(pairs) if table in p], int)
        self._randomised = randomised_scales(config)
        self._renderer = self._make_renderer() if config.tactile_enabled else None

    # --- task hooks -------------------------------------------------------------------------------
    def scene_objects(self) -> list:
        raise NotImplementedError

    def control_options(self) -> dict:
        """ControlConfig fields the task's config sets on top of its layout's (e.g. bi_gather's action)."""
        return {}

    def sample_objects(self, rng) -> ObjectParams:
        """Per-episode object shapes and masses; default: as built."""
        return ObjectParams(jnp.asarray(self.mj_model.geom_size[self._obj_geoms]),
                            jnp.asarray(self.mj_model.body_mass[self._obj_bodies]))

    def reset_task(self, rng, obj: ObjectParams):
        """(object poses (n_obj, 7): position and quaternion, TCP targets (2, 4), task info), all in the
        task frame (origin on the table surface at the task origin)."""
        raise NotImplementedError

    def task_step(self, data: mjx.Data, info: dict, tcp) -> tuple:
        """(terms, done, metrics, info) after a physics step; `tcp` = measured TCP poses, task frame. `terms`:
        the reward's raw terms, one per key of reward_config.scales that the step pays (see `reward`)."""
        raise NotImplementedError

    def goal_obs(self, info: dict) -> jax.Array:
        """The goal information the policy sees (as in the paper)."""
        raise NotImplementedError

    def perturb(self, data: mjx.Data, info: dict) -> tuple:
        """External forces (data.xfrc_applied) for the first `perturb_substeps` substeps; default none."""
        return data, info

    perturb_substeps = 0

    def reward(self, terms: dict) -> jax.Array:
        """The step's reward: each raw term times its reward_config.scales weight, summed. Every task's
        reward goes through here; the terms are also logged as metrics, unscaled."""
        scales = self.config.reward_config.scales
        return sum(scales[k] * v for k, v in terms.items())

    def sample_dynamics(self, rng) -> dict[str, jax.Array]:
        """Per-episode domain-randomisation scales, one scalar per randomised quantity (none by default)."""
        if not self._randomised:
            return {}
        keys = jax.random.split(rng, len(self._randomised))
        return {name: jax.random.uniform(k, (), minval=lo, maxval=hi)
                for k, (name, (lo, hi)) in zip(keys, self._randomised.items())}

    # --- brax Env API -----------------------------------------------------------------------------
    def reset(self, rng: jax.Array, **task_kwargs) -> State:
        """A new episode; `task_kwargs` go to reset_task (an evaluation protocol's draws, e.g. eval_reset's)."""
        # Its own key (folded in, not split off) keeps every other draw of an episode as it is without it.
        dyn = self.sample_dynamics(jax.random.fold_in(rng, 0xD1))
        rng, k_obj, k_task = jax.random.split(rng, 3)
        obj = self.sample_objects(k_obj)
        if "object_mass" in dyn:
            obj = dataclasses.replace(obj, mass=obj.mass * dyn["object_mass"])  # kept in dyn for the critic
        poses, target, task_info = self.reset_task(k_task, obj, **task_kwargs)
        model = self._model(dict(object=obj, dynamics=dyn))
        if self._warp and self.config.warp_naconmax <= 0:
            raise ValueError("impl=warp needs warp_naconmax > 0, the contact buffer of all worlds of a batch: "
                             "warp_contacts_per_world x its worlds (train, evaluate and bench set it)")
        data = (mjx.make_data(self.mj_model, impl="warp", naconmax=self.config.warp_naconmax,
                              njmax=self.config.warp_njmax) if self._warp else mjx.make_data(self.mj_model))
        # A task's start pose must lie in the workspace box (every point of which the tests check is
        # reachable); clipping here keeps a sampled start from ever asking IK for an unreachable pose.
        target = jnp.clip(self.world_frame(target), self.controller.low, self.controller.high)
        rest = jnp.asarray(self.rest_tcp)
        target = jnp.where(self.controller.reachable(target)[:, None], target, rest)
        qpos = self.controller.qpos_for(data.qpos, target)
        poses = poses.at[:, :3].add(jnp.asarray(self._origin))
        qpos = qpos.at[self._obj_qpos[:, None] + jnp.arange(7)].set(poses)
        data = data.replace(qpos=qpos, ctrl=self.controller.servo_targets(target))
        # Kinematics is all the reset observation needs (poses of sites, bodies, geoms); the first
        # mjx.step runs the full forward pass. A full mjx.forward here costs a substep and its compile.
        data = mjx.kinematics(model, data)
        info = dict(rng=rng, target=target, object=obj, dynamics=dyn, unstable=jnp.zeros(()), **task_info)
        tcp = self.measured_tcp(data)
        # task_step gives the metrics' structure; its info is a step taken, which the episode has not
        # (it advanced bi_gather's step counter and put the start pose in bi_push's trajectory error).
        terms, _, metrics, stepped = self.task_step(data, info, tcp)
        if jax.tree.structure(stepped) != jax.tree.structure(info):
            raise TypeError(f"{self.task}: task_step must keep reset_task's info keys: "
                            f"{sorted(info)} became {sorted(stepped)}")
        metrics = jax.tree.map(jnp.zeros_like, {**terms, **metrics})
        metrics["unstable"] = jnp.zeros(())
        obs, _, metrics[NONFINITE_METRIC] = zero_nonfinite(self._obs(data, info, tcp), jnp.zeros(()), False)
        return State(data, obs, jnp.zeros(()), jnp.zeros(()), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        info = dict(state.info)
        info["rng"], _ = jax.random.split(info["rng"])
        model = self._model(info)
        target = self.controller.integrate(info["target"], action)
        ctrl = self.controller.servo_targets(target)
        data, info = self.perturb(state.pipeline_state, info)
        # A perturbation force acts for the first perturb_substeps substeps only.
        data = physics_steps(model, data, ctrl, self.n_substeps, self.perturb_substeps or None)
        info["target"] = target
        unstable = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
                     & (jnp.max(jnp.abs(data.qvel)) < self.config.max_qvel))
        # An unstable world never reaches the learner as NaN: sanitise, end the episode and count it; the
        # auto-reset wrapper then starts a fresh episode from the (finite) reset state.
        clean = jax.tree.map(lambda x: jnp.where(unstable, jnp.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0), x)
                             if jnp.issubdtype(x.dtype, jnp.floating) else x, data)
        # Warp's contact buffer is shared by all worlds (not vmapped): Data.where leaves it as it is.
        data = data.where(unstable, clean) if self._warp else clean
        tcp = self.measured_tcp(data)
        terms, done, metrics, info = self.task_step(data, info, tcp)
        reward, metrics = self.reward(terms), {**terms, **metrics}
        # The sanitised state is no measurement: an unstable step's task metrics stay at the last step's.
        metrics = {k: jnp.where(unstable, state.metrics[k], v) if k in state.metrics else v for k, v in metrics.items()}
        metrics["unstable"] = unstable.astype(jnp.float32)
        obs, reward, metrics[NONFINITE_METRIC] = zero_nonfinite(self._obs(data, info, tcp), reward, unstable)
        done = jnp.maximum(done.astype(jnp.float32), unstable.astype(jnp.float32))
        return state.replace(pipeline_state=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info)

    @property
    def observation_size(self):
        if not hasattr(self, "_obs_shapes"):
            obs = jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs
            self._obs_shapes = {k: tuple(v.shape) for k, v in obs.items()}
        return self._obs_shapes

    @property
    def action_size(self) -> int:
        return self.controller.cfg.action_size

    @property
    def backend(self) -> str:
        return "mjx"

    # --- helpers ----------------------------------------------------------------------------------
    def measured_tcp(self, data: mjx.Data) -> jax.Array:
        """(2, 4) TCP poses (x, y, z, yaw) measured at the sensor sites, task frame."""
        return self.task_frame(self.controller.measured_tcp(data.site_xpos, data.site_xmat))

    def task_frame(self, pose_world):
        """World poses (..., 4) to the task frame (shifted to the task origin on the table)."""
        return pose_world - jnp.array([*self._origin, 0.0])

    def world_frame(self, pose_task):
        return pose_task + jnp.array([*self._origin, 0.0])

    def _model(self, info: dict) -> mjx.Model:
        """The model of an episode: its object shapes and masses (info['object']) and its randomised
        dynamics (info['dynamics'])."""
        m = self.mjx_model
        obj, dyn = info["object"], info.get("dynamics", {})
        if dyn:
            friction, stiffness = self._randomised_fields(dyn, m.pair_friction, m.jnt_stiffness)
            m = m.replace(pair_friction=friction, jnt_stiffness=stiffness)
        g, b = self._obj_geoms, self._obj_bodies
        inertia = box_inertia(obj.size, obj.mass)
        return m.replace(
            geom_size=m.geom_size.at[g].set(obj.size),
            geom_rbound=m.geom_rbound.at[g].set(jnp.linalg.norm(obj.size, axis=-1)),
            # (ngeom, 6) centre and half-sizes under jax, (ngeom, 2, 3) under warp.
            geom_aabb=m.geom_aabb.at[g, 1].set(obj.size) if self._warp else m.geom_aabb.at[g, 3:].set(obj.size),
            body_mass=m.body_mass.at[b].set(obj.mass),
            body_inertia=m.body_inertia.at[b].set(inertia))

    def _randomised_fields(self, dyn: dict, pair_friction, jnt_stiffness):
        """(pair_friction, jnt_stiffness) as jax arrays with an episode's randomised scales applied."""
        friction, stiffness = jnp.asarray(pair_friction), jnp.asarray(jnt_stiffness)
        if "tip_friction" in dyn:
            friction = friction.at[self._tip_pairs, :2].multiply(dyn["tip_friction"])
        if "table_friction" in dyn:
            friction = friction.at[self._table_pairs, :2].multiply(dyn["table_friction"])
        if "skin_stiffness" in dyn:
            stiffness = stiffness.at[self._core_joints].multiply(dyn["skin_stiffness"])
        return friction, stiffness

    def object_poses(self, data: mjx.Data):
        """(n_obj, 4) object (x, y, z, yaw) in the task frame."""
        q = data.qpos[self._obj_qpos[:, None] + jnp.arange(7)]
        w, x, y, z = q[:, 3], q[:, 4], q[:, 5], q[:, 6]
        yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y**2 + z**2))
        return self.task_frame(jnp.concatenate([q[:, :3], yaw[:, None]], -1))

    def core_deflection(self, data: mjx.Data):
        """(2, 3) skin core displacement (normal, shear y, shear z) in m; normal < 0 when pressed."""
        return data.qpos[self._core_qpos]

    def _make_renderer(self):
        from bitouch_mjx.tactile import TactileConfig, TactileRenderer

        r = self.config.randomise
        cfg = TactileConfig(image_size=self.config.image_size, image_mode=self.config.image_mode, sensor=self.config.tactip,
                            shift_px=r.image_shift_px, blur_px=r.image_blur_px, gain=r.image_gain, noise=r.image_noise)
        names = [f"{o.name}_geom" for o in self.scene_config.objects]
        return TactileRenderer(self.mj_model, object_geoms=names, config=cfg)

    def tactile(self, data: mjx.Data, info: dict):
        s = self.config.image_size
        if self._renderer is None:
            return jnp.zeros((2, s, s), jnp.float32)
        # Derived, not info["rng"] itself: the next step splits that key, and a key should be split or used.
        rng = jax.random.fold_in(info["rng"], 0x1A) if self._renderer.config.randomised else None
        return self._renderer(data, rng=rng, geom_size=info["object"].size)

    def _obs(self, data, info, tcp):
        proprio = jnp.concatenate([pose_features(tcp).reshape(-1), self.goal_obs(info)]).astype(jnp.float32)
        obj_feats = pose_features(self.object_poses(data))
        stiffness = self.config.skin_stiffness_npm * info["dynamics"].get("skin_stiffness", 1.0)  # the episode's
        force = self.core_deflection(data) * stiffness  # N, spring force per axis
        # The critic also sees the episode's randomised scales (asymmetric actor-critic for domain
        # randomisation); none are appended when nothing is randomised, so such runs keep their sizes.
        scales = [info["dynamics"][name][None] for name in self._randomised]
        privileged = jnp.concatenate([obj_feats.reshape(-1), force.reshape(-1), self.privileged_goal(info),
                                      info["object"].size.reshape(-1), *scales]).astype(jnp.float32)
        obs = {TACTILE_KEY: self.tactile(data, info), PROPRIO_KEY: proprio}
        if self.config.privileged_critic:
            obs[PRIVILEGED_KEY] = privileged
        return obs

    def privileged_goal(self, info):
        return self.goal_obs(info)

    # --- CPU-side conveniences (rendering, notebooks) ----------------------------------------------
    def reset_mj_data(self, seed: int = 0):
        """(MjModel, MjData) on the CPU of a reset episode, for rendering and inspection."""
        return self.to_mujoco(jax.jit(self.reset)(jax.random.PRNGKey(seed)))

    def to_mujoco(self, state: State):
        """(MjModel, MjData) on the CPU for one (unbatched) state, with that episode's object shapes."""
        model = copy.copy(self.mj_model)
        obj = state.info["object"]
        model.geom_size[self._obj_geoms] = np.asarray(obj.size)
        model.body_mass[self._obj_bodies] = np.asarray(obj.mass)
        model.body_inertia[self._obj_bodies] = np.asarray(box_inertia(obj.size, obj.mass))  # as _model does
        if state.info.get("dynamics"):  # as _model does
            friction, stiffness = self._randomised_fields(state.info["dynamics"], model.pair_friction,
                                                          model.jnt_stiffness)
            model.pair_friction[:], model.jnt_stiffness[:] = np.asarray(friction), np.asarray(stiffness)
        d = mujoco.MjData(model)
        # The state alone, and mj_forward derives the rest: a reset state's mass matrix is still zero (reset
        # runs kinematics only), and copying it whole (mjx.get_data_into) makes MuJoCo warn that it is singular.
        src = state.pipeline_state
        d.time = float(src.time)
        d.qpos[:], d.qvel[:], d.ctrl[:] = np.asarray(src.qpos), np.asarray(src.qvel), np.asarray(src.ctrl)
        mujoco.mj_forward(model, d)
        return model, d


def _quiet_iteration_caps(m):
    """MuJoCo Warp prints a line from every world that reaches a solver iteration cap (bi_lift's grip and the
    line search do, routinely): thousands of lines in a training log. Those two warnings go; the buffer
    overflows (contacts, constraint rows) still print."""
    from mujoco.mjx.third_party.mujoco_warp import OverflowType as O

    mask = int(m.opt._impl.warn_overflow) & ~int(O.ITERATIONS | O.LS_ITERATIONS)
    return m.replace(opt=m.opt.replace(_impl=m.opt._impl.replace(warn_overflow=mask)))
