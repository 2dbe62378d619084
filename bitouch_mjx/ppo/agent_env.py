"""What brax's PPO is given around a task env in training: the per-episode bookkeeping of brax's wrappers,
and the eval env brax is given but never steps. The env itself names its observations for brax's
normaliser and keeps them finite (bitouch_mjx/observation.py, envs.base.zero_nonfinite)."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

from bitouch_mjx.envs.wrappers import wrap_for_training


class UnusedEvalEnv(Env):
    """What brax's PPO gets as its eval_env. It builds its Evaluator, and so compiles and runs a reset of
    num_eval_envs worlds, even with run_evals=False; evaluation here is our own EpisodeRunner. This env's
    reset costs nothing, where the task's reset of 128 worlds compiled for 8-27 s on the 2-core CPU per
    training run and was never stepped."""

    def reset(self, rng: jax.Array) -> State:
        zero = jnp.zeros(())
        return State(pipeline_state=None, obs={}, reward=zero, done=zero, metrics={})

    def step(self, state: State, action: jax.Array) -> State:
        return state

    @property
    def observation_size(self):
        return {}

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "none"


def make_wrap_env_fn(final_metrics: tuple[str, ...], stagger_episodes: bool = False):
    """A brax `wrap_env_fn`: the envs' training wrappers (vmap, episode bookkeeping with final metrics,
    auto-reset onto a freshly sampled episode, optionally staggered episode starts)."""
    return functools.partial(wrap_for_training, final_metrics=tuple(final_metrics), stagger_episodes=stagger_episodes)
