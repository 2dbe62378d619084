"""`BiTouchVectorEnv`: N envs of a task behind `gymnasium.vector.VectorEnv`, stepped in one jitted call.

The step is the jax env's own, `jax.jit(jax.vmap(env.step))` (gym/core.py); on a step where some episode
ends, a jitted reset of the batch and a jitted merge follow. A finished env starts a fresh episode in the
same step (Gymnasium's `AutoresetMode.SAME_STEP`, the training wrappers' way): the observation returned for
it is its new episode's first, the last one of the episode that ended is in `info["final_obs"]` and that
step's metrics in `info["final_info"]`. `terminated` is the task's end (success, a failure, an unstable
physics step); `truncated` is the episode limit (config `episode_length`), as brax's `truncation` marks
it: an episode whose task ends on its last step is terminated, not truncated. `info["seed"]` is the seed
of each env's episode: the jax env's `reset(jax.random.PRNGKey(seed))` starts the same one.
"""
from __future__ import annotations

import warnings
from typing import Any

import gymnasium
import jax
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from bitouch_mjx.gym import core
from bitouch_mjx.observation import PRIVILEGED_KEY, PROPRIO_KEY, TACTILE_KEY

TACTILE_DTYPES = ("float32", "uint8")
# The image modes whose images lie in [0, 1] (indentation is in mm).
UNIT_IMAGE_MODES = ("depth", "markers")


def observation_space(env, tactile_dtype: str = "float32", privileged: bool = False) -> spaces.Dict:
    """One env's observation space, keyed as the env's observations (bitouch_mjx/observation.py):
    'pixels/tactile' (2, S, S) images as float32 or uint8 (0-255 for [0, 1]), 'proprio' (P,) and, when asked
    for, the critic's 'privileged' (Q,)."""
    if tactile_dtype not in TACTILE_DTYPES:
        raise ValueError(f"tactile_dtype must be one of {', '.join(TACTILE_DTYPES)}, got {tactile_dtype!r}")
    shapes = env.observation_size
    unit = env.config.image_mode in UNIT_IMAGE_MODES
    if tactile_dtype == "uint8":
        if not unit:
            raise ValueError(f"tactile_dtype='uint8' needs images in [0, 1] (image_mode {' or '.join(UNIT_IMAGE_MODES)}); "
                             f"image_mode={env.config.image_mode!r} is in mm")
        tactile = spaces.Box(0, 255, shapes[TACTILE_KEY], np.uint8)
    else:
        tactile = spaces.Box(0.0, 1.0 if unit else np.inf, shapes[TACTILE_KEY], np.float32)
    parts = {TACTILE_KEY: tactile, PROPRIO_KEY: spaces.Box(-np.inf, np.inf, shapes[PROPRIO_KEY], np.float32)}
    if privileged:
        parts[PRIVILEGED_KEY] = spaces.Box(-np.inf, np.inf, shapes[PRIVILEGED_KEY], np.float32)
    return spaces.Dict(parts)


def to_uint8(images: np.ndarray) -> np.ndarray:
    """[0, 1] images to 0-255, rounded."""
    return (np.clip(images, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


class BiTouchVectorEnv(gymnasium.vector.VectorEnv):
    """N envs of one Bi-Touch task (bitouch_mjx.envs) stepped together in one jitted call (see the module).

    task: a name of bitouch_mjx.envs.TASKS; tactile_dtype: "float32" (as the env gives them) or "uint8";
    privileged: also return the critic's `privileged` observation; `config_overrides`: env config keys, as
    `bitouch_mjx.envs.make` takes them (e.g. image_size=64, randomise=dict(tip_friction=(0.8, 1.2))).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, task: str = "bi_reorient", num_envs: int = 1, render_mode: str | None = None,
                 tactile_dtype: str = "float32", privileged: bool = False, **config_overrides):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._batch = core.batch(task, num_envs, config_overrides)
        env = self._batch.env
        self.task = task
        self.num_envs = self._batch.num_envs
        self.render_mode = render_mode
        self.tactile_dtype = tactile_dtype
        self.metadata = dict(self.metadata, render_fps=1.0 / float(env.config.ctrl_dt_s))
        self.single_observation_space = observation_space(env, tactile_dtype, privileged)
        self.single_action_space = spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs_keys = tuple(self.single_observation_space.spaces)
        self._state = None
        self._seeds = self._steps = None
        self.metric_names: tuple[str, ...] = ()  # the task's metrics, in info from the first step on
        self._scene = True  # False once MuJoCo's renderer has failed here (no GL): tactile images only

    @property
    def jax_env(self):
        """The task env underneath (bitouch_mjx.envs), the same object for every Gymnasium env of its config."""
        return self._batch.env

    @property
    def batch(self) -> core.Batch:
        """The jax env's own reset and step, vmapped over the N envs and jitted, that this env runs: the jax
        way with the programs already compiled (`batch.step(state, actions)`)."""
        return self._batch

    @property
    def episode_length(self) -> int:
        return self._batch.episode_length

    # --- Gymnasium API ------------------------------------------------------------------------------
    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        """All N envs start new episodes. seed: env i gets seed + i (a list: one per env); without one, the
        seeds are drawn from `np_random` (itself seeded by the last seed given), as are every later
        episode's (the auto-resets')."""
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        if seed is None:
            seeds = self._draw_seeds()
        elif isinstance(seed, (list, tuple, np.ndarray)):
            if len(seed) != self.num_envs:
                raise ValueError(f"{len(seed)} seeds for {self.num_envs} envs")
            super().reset(seed=int(seed[0]))
            seeds = np.asarray(seed)
        else:
            super().reset(seed=int(seed))
            seeds = int(seed) + np.arange(self.num_envs)
        self._seeds = core.checked_seeds(seeds)
        self._state = self._batch.reset(self._batch.keys(self._seeds.astype(np.uint32)))
        self._steps = np.zeros(self.num_envs, np.int64)
        return self._observation(self._state.obs), {"seed": self._seeds.copy(), "_seed": np.ones(self.num_envs, bool)}

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, np.float32).reshape(self.action_space.shape)
        state = self._batch.step(self._state, actions)
        reward, done, metrics = jax.device_get((state.reward, state.done, state.metrics))
        self._steps += 1
        terminated = np.asarray(done) > 0
        truncated = (self._steps >= self.episode_length) & ~terminated
        ended = terminated | truncated
        metrics = {k: np.array(v) for k, v in metrics.items()}
        self.metric_names = tuple(metrics)
        obs = self._observation(state.obs)
        info: dict[str, Any] = {}
        for name, value in metrics.items():
            info[name], info[f"_{name}"] = value, np.ones(self.num_envs, bool)
        if ended.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                final_obs[i] = {k: v[i].copy() for k, v in obs.items()}
            final_info = {"seed": self._seeds.copy(), "_seed": ended.copy()}
            for name, value in metrics.items():
                final_info[name], final_info[f"_{name}"] = np.where(ended, value, 0).astype(value.dtype), ended.copy()
            info.update(final_obs=final_obs, _final_obs=ended.copy(), final_info=final_info, _final_info=ended.copy())
            # Every env's next episode is drawn (one compiled reset of the whole batch, as the training
            # wrappers' auto-reset does); the finished ones take theirs.
            seeds = self._draw_seeds()
            fresh = self._batch.reset(self._batch.keys(seeds.astype(np.uint32)))
            state = self._batch.merge(ended, fresh, state)
            self._seeds = np.where(ended, seeds, self._seeds)
            self._steps[ended] = 0
            obs = self._observation(state.obs)
        self._state = state
        info.update(seed=self._seeds.copy(), _seed=np.ones(self.num_envs, bool))
        return obs, np.array(reward, np.float32), terminated, truncated, info

    def render(self):
        """One RGB frame per env, as `evaluate --video` draws it: the scene beside the two tactile images."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() without render_mode='rgb_array' returns nothing")
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        return tuple(self._frames(range(self.num_envs)))

    def close_extras(self, **kwargs):
        self._state = None

    # --- helpers ------------------------------------------------------------------------------------
    def _draw_seeds(self) -> np.ndarray:
        return self.np_random.integers(0, 2**31, size=self.num_envs).astype(np.int64)

    def _observation(self, obs) -> dict[str, np.ndarray]:
        """The env's observation dict (on the device) as fresh numpy arrays of the observation space."""
        out = {k: np.array(v) for k, v in jax.device_get({k: obs[k] for k in self._obs_keys}).items()}
        if self.tactile_dtype == "uint8":
            out[TACTILE_KEY] = to_uint8(out[TACTILE_KEY])
        return out

    def _frames(self, worlds) -> list[np.ndarray]:
        # evaluate's own drawing (ppo/evaluation.py), on the unbatched state of each world.
        from bitouch_mjx.ppo import evaluation

        states = [evaluation._world(self._state, i) for i in worlds]
        if self._scene:
            try:
                return evaluation.compose_frames(states, evaluation.scene_render_fn(self.jax_env))
            except Exception as e:  # noqa: BLE001 - no GL here: the tactile images alone, as evaluate falls back
                warnings.warn(f"scene rendering failed ({type(e).__name__}: {e}); rendering the tactile images only",
                              RuntimeWarning, stacklevel=3)
                self._scene = False
        return evaluation.compose_frames(states, None)
