"""A cheap pure-JAX stand-in for the Bi-Touch environments, obeying exactly their contract.

Two point masses (one per "sensor") move in the unit square; each action pair is a velocity in [-1, 1]
scaled by `speed_per_step`. Each tactile image is a Gaussian blob drawn at its point's position, so the
images carry the same information as the positions. The reward is minus the distance of the points'
midpoint from a goal; `success` latches once the midpoint has come within `success_radius`.

    obs['pixels/tactile'] (2, H, W) float32 in [0, 1]
    obs['proprio']        (6,)  both positions and the goal
    obs['privileged']     (3,)  midpoint and its distance to the goal

`register()` adds it to the task registry (bitouch_mjx.envs) under the name FAKE_TASK, so the driver and the
CLIs find it with `make()` like a real task.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from brax.envs.base import State

from bitouch_mjx.envs.base import TaskEnv
from bitouch_mjx.observation import PRIVILEGED_KEY, PROPRIO_KEY, TACTILE_KEY

FAKE_TASK = "fake_touch"


def default_config() -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(
        dict(
            episode_length=20,  # env steps per episode
            ctrl_dt_s=0.1,  # s per env step
            image_mode="depth",
            image_size=16,  # pixels per image side
            tactile_enabled=True,  # False: tactile images are all zero (no rendering cost)
            speed_per_step=0.1,  # unit-square lengths moved per step at |action| = 1
            blob_sigma=0.15,  # blob radius in unit-square lengths
            success_radius=0.1,  # midpoint-to-goal distance counted as success
            reward_config=dict(scales=dict(distance=1.0)),  # weight of the distance penalty
        )
    )


class FakeTouchEnv(TaskEnv):
    """Point-mass env with tactile blobs; duck-compatible with the real Bi-Touch envs."""

    eval_metrics = ("final_error_mm", "success")
    headline_metric = "final_error_mm"
    eval_episodes = 4

    def __init__(self, config: ml_collections.ConfigDict | None = None, **overrides):
        config = default_config() if config is None else config
        config = ml_collections.ConfigDict(config.to_dict())
        config.update(overrides)
        self.config = config
        self._size = int(config.image_size)

    # --- contract -------------------------------------------------------------------------------
    @property
    def observation_size(self):
        return {TACTILE_KEY: (2, self._size, self._size), PROPRIO_KEY: (6,), PRIVILEGED_KEY: (3,)}

    @property
    def action_size(self) -> int:
        return 4

    @property
    def backend(self) -> str:
        return "jax"

    def reset(self, rng: jax.Array) -> State:
        k_pos, k_goal = jax.random.split(rng)
        pos = jax.random.uniform(k_pos, (2, 2), minval=0.1, maxval=0.9)
        goal = jax.random.uniform(k_goal, (2,), minval=0.3, maxval=0.7)
        metrics = {
            "reward_distance": jnp.zeros(()),
            "final_error_mm": jnp.zeros(()),
            "success": jnp.zeros(()),
        }
        info = {"goal": goal, "pos": pos, "success": jnp.zeros(())}
        obs = self._obs(pos, goal)
        metrics["final_error_mm"] = 1000.0 * self._distance(pos, goal)
        return State(pipeline_state=None, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics=metrics, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        action = jnp.clip(action, -1.0, 1.0).reshape(2, 2)
        pos = jnp.clip(state.info["pos"] + self.config.speed_per_step * action, 0.0, 1.0)
        goal = state.info["goal"]
        distance = self._distance(pos, goal)
        reward_distance = -self.config.reward_config.scales.distance * distance
        success = jnp.maximum(state.info["success"], (distance < self.config.success_radius).astype(jnp.float32))
        metrics = {
            "reward_distance": reward_distance,
            "final_error_mm": 1000.0 * distance,
            "success": success,
        }
        info = {**state.info, "pos": pos, "success": success}
        return state.replace(obs=self._obs(pos, goal), reward=reward_distance, metrics=metrics, info=info)

    def render(self, states, height: int = 48, width: int = 48):
        """RGB frames (T, height, width, 3) uint8 of both points (red, blue) and the goal (green)."""
        pos = np.stack([np.asarray(s.info["pos"]) for s in states])  # (T, 2, 2)
        goal = np.stack([np.asarray(s.info["goal"]) for s in states])  # (T, 2)
        frames = np.full((pos.shape[0], height, width, 3), 255, np.uint8)
        for t in range(pos.shape[0]):
            for colour, p in (((255, 0, 0), pos[t, 0]), ((0, 0, 255), pos[t, 1]), ((0, 160, 0), goal[t])):
                r, c = int(p[1] * (height - 1)), int(p[0] * (width - 1))
                frames[t, max(r - 1, 0):r + 2, max(c - 1, 0):c + 2] = colour
        return frames

    # --- helpers --------------------------------------------------------------------------------
    @staticmethod
    def _distance(pos, goal):
        return jnp.linalg.norm(pos.mean(axis=0) - goal)

    def _obs(self, pos, goal):
        grid = (jnp.arange(self._size, dtype=jnp.float32) + 0.5) / self._size
        yy, xx = jnp.meshgrid(grid, grid, indexing="ij")
        d2 = (xx[None] - pos[:, 0, None, None]) ** 2 + (yy[None] - pos[:, 1, None, None]) ** 2
        tactile = jnp.exp(-d2 / (2.0 * self.config.blob_sigma ** 2))
        if not self.config.tactile_enabled:
            tactile = jnp.zeros_like(tactile)
        mid = pos.mean(axis=0)
        return {
            TACTILE_KEY: tactile.astype(jnp.float32),
            PROPRIO_KEY: jnp.concatenate([pos.reshape(-1), goal]).astype(jnp.float32),
            PRIVILEGED_KEY: jnp.concatenate([mid, self._distance(pos, goal)[None]]).astype(jnp.float32),
        }


def register() -> None:
    """Make FAKE_TASK known to the task registry, bitouch_mjx.envs (idempotent)."""
    from bitouch_mjx import envs

    envs.register(FAKE_TASK, FakeTouchEnv, default_config)
