"""Training wrappers. brax's AutoResetWrapper restores the first reset's state for every later episode
and leaves `info` alone, so every episode of an env would replay one initial condition with stale task
bookkeeping; this one re-samples the episode from the env's own rng and resets the task info too."""
from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper

# Keys the episode wrapper owns; they survive a reset.
_EPISODE_KEYS = ("steps", "truncation", "episode_done", "episode_metrics")


class AutoResetWrapper(Wrapper):
    def __init__(self, env: Env, base_env: Env):
        super().__init__(env)
        self._reset_one = jax.vmap(base_env.reset)

    def step(self, state: State, action: jax.Array) -> State:
        if "steps" in state.info:
            state.info["steps"] = jnp.where(state.done, 0, state.info["steps"])
        state = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)
        fresh = self._reset_one(state.info["rng"])

        def where_done(new, old):
            done = state.done.reshape(state.done.shape + (1,) * (old.ndim - state.done.ndim))
            return jnp.where(done, new, old)

        info = dict(state.info)
        for k, v in fresh.info.items():
            if k not in _EPISODE_KEYS:
                info[k] = jax.tree.map(where_done, v, state.info[k])
        return state.replace(pipeline_state=jax.tree.map(where_done, fresh.pipeline_state, state.pipeline_state),
                             obs=jax.tree.map(where_done, fresh.obs, state.obs), info=info)


def wrap_for_training(env: Env, episode_length: int, action_repeat: int = 1, randomization_fn=None) -> Env:
    """Drop-in for brax.envs.wrappers.training.wrap (pass as ppo.train's wrap_env_fn)."""
    if randomization_fn is not None:
        raise ValueError("bitouch_mjx envs randomise per episode in reset(); randomization_fn is unused")
    wrapped = EpisodeWrapper(VmapWrapper(env), episode_length, action_repeat)
    return AutoResetWrapper(wrapped, env)
