"""Training wrappers for brax's PPO. brax's AutoResetWrapper restores each env's first reset for every later
episode (and leaves `info` alone), so every episode of an env would replay one object, goal and start;
`ResamplingAutoResetWrapper` starts a finished env on a freshly sampled episode instead."""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers import training as brax_training
from mujoco import mjx


class FinalMetricsEpisodeWrapper(brax_training.EpisodeWrapper):
    """brax's EpisodeWrapper, except that the metrics in `final_metrics` keep their last value of the
    episode (what the task tables report) instead of being summed over the episode's steps."""

    def __init__(self, env, episode_length: int, action_repeat: int, final_metrics: tuple[str, ...]):
        super().__init__(env, episode_length, action_repeat)
        self.final_metrics = tuple(final_metrics)

    def step(self, state: State, action: jax.Array) -> State:
        nstate = super().step(state, action)
        for name in self.final_metrics:
            if name in nstate.metrics:
                nstate.info["episode_metrics"][name] = nstate.metrics[name]
        return nstate


def merge_worlds(done: jax.Array, new, old):
    """Batched mjx.Data: world i from `new` where done[i], else from `old`, with mjx's own Data.where
    vmapped over the worlds. For the JAX impl this is a leaf-wise jnp.where. Warp's Data registers with
    vmap so that its buffers shared by all worlds (contacts, nacon: no world axis) pass through unbatched,
    and Data.where keeps them from `old` (a leaf-wise tree_map would broadcast them to a world axis, which
    MuJoCo Warp refuses); they are rebuilt by the next step's collision pass. Any other pytree (an env
    without mjx Data): leaf-wise."""
    def merge(d, n, o):
        if isinstance(o, mjx.Data):
            return o.where(d, n)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(d, a, b), n, o)

    return jax.vmap(merge)(done, new, old)


class ResamplingAutoResetWrapper(Wrapper):
    """Starts a finished env on a freshly sampled episode (brax's AutoResetWrapper replays the env's first
    reset forever, so every episode of an env would have the same object, goal and start).

    Wraps the batched env; `base_reset` is the batched reset of the unwrapped env. The reset is computed
    only on steps where some env is done (lax.cond on the batch), so fixed-length episodes pay for one
    reset per episode, not per step. Each env's reset key lives in info['reset_key'], and the number of
    episodes it has finished in info['episodes_done'] (what a per-env curriculum reads).
    """

    _KEEP = ("steps", "truncation", "episode_done", "episode_metrics", "reset_key", "episodes_done")

    def __init__(self, env, base_reset: Callable[[jax.Array], State], stagger_length: int = 0):
        super().__init__(env)
        self._base_reset = base_reset
        self._stagger_length = int(stagger_length)

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info["reset_key"] = jax.vmap(lambda k: jax.random.fold_in(k, 0x5EED))(rng)
        state.info["episodes_done"] = jnp.zeros(rng.shape[:1], jnp.int32)
        if self._stagger_length > 0:
            # Each env's first episode is cut (truncated) to a random 1..L steps. Otherwise all envs reset on
            # the same step for the whole run, and an update of 8,192 envs x 10 steps sees one 10-step phase
            # of the episode at a time.
            offset = jax.vmap(lambda k: jax.random.randint(jax.random.fold_in(k, 0x57A6), (), 0,
                                                           self._stagger_length))(rng)
            state.info["steps"] = offset.astype(state.info["steps"].dtype)
        return state

    def step(self, state: State, action: jax.Array) -> State:
        if "steps" in state.info:
            state.info["steps"] = jnp.where(state.done, jnp.zeros_like(state.info["steps"]), state.info["steps"])
        state = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)
        keys = jax.vmap(jax.random.split)(state.info["reset_key"])  # (n, 2, key)
        next_keys, reset_keys = keys[:, 0], keys[:, 1]
        done = state.done > 0

        def where_done(new, old):
            d = done.reshape(done.shape + (1,) * (old.ndim - done.ndim))
            return jnp.where(d, new, old)

        def with_fresh(state):
            fresh = self._base_reset(reset_keys)
            info = dict(state.info)
            for k, v in fresh.info.items():
                if k not in self._KEEP and k in info:
                    info[k] = jax.tree_util.tree_map(where_done, v, info[k])
            return state.replace(pipeline_state=merge_worlds(done, fresh.pipeline_state, state.pipeline_state),
                                 obs=jax.tree_util.tree_map(where_done, fresh.obs, state.obs), info=info)

        state = jax.lax.cond(jnp.any(done), with_fresh, lambda s: s, state)
        state.info["reset_key"] = next_keys
        state.info["episodes_done"] = state.info["episodes_done"] + done.astype(jnp.int32)
        return state


def wrap_for_training(env: Env, episode_length: int, action_repeat: int = 1, randomization_fn=None,
                      final_metrics: tuple = (), stagger_episodes: bool = False) -> Env:
    """Drop-in for brax.envs.wrappers.training.wrap: vmap, episode bookkeeping, resampling auto-reset;
    with `stagger_episodes` each env's first episode ends after a random 1..episode_length steps."""
    if randomization_fn is not None:
        raise ValueError("randomization_fn is not supported: the envs randomise per episode in reset()")
    wrapped = FinalMetricsEpisodeWrapper(brax_training.VmapWrapper(env), episode_length, action_repeat,
                                         tuple(final_metrics))
    return ResamplingAutoResetWrapper(wrapped, jax.vmap(env.reset),
                                      stagger_length=episode_length if stagger_episodes else 0)
