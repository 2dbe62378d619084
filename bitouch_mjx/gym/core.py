"""The compiled batch behind both Gymnasium classes: the task env from the project's registry and its own
functions, batched and jitted as the jax way runs it: `jax.jit(jax.vmap(env.reset))` and
`jax.jit(jax.vmap(env.step))`, plus one jitted merge that starts finished envs on fresh episodes (as the
training wrappers' auto-reset merges them, envs/wrappers.py). One Batch serves every Gymnasium env of the
same task, config and N, so that a second `gymnasium.make` (check_env makes several) compiles nothing."""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from bitouch_mjx import envs
from bitouch_mjx.envs import wrappers



@dataclasses.dataclass(frozen=True)
class Batch:
    """N envs of one task. reset(keys) and step(state, actions) are the env's own, vmapped and jitted;
    merge(done, fresh, state) takes env i from `fresh` where done[i]; keys(seeds) gives PRNGKey(seed) each."""

    task: str
    num_envs: int
    env: Any  # the task env (bitouch_mjx.envs), unbatched
    reset: Callable[[jax.Array], State]
    step: Callable[[State, jax.Array], State]
    merge: Callable[[jax.Array, State, State], State]
    keys: Callable[[np.ndarray], jax.Array]

    @property
    def episode_length(self) -> int:
        return int(self.env.config.episode_length)


def merge_states(done: jax.Array, fresh: State, state: State) -> State:
    """Batched States: env i from `fresh` where done[i], else from `state`; the physics through
    wrappers.merge_worlds (which keeps MuJoCo Warp's shared buffers whole), the rest leaf by leaf."""
    def where(new, old):
        return jnp.where(done.reshape(done.shape + (1,) * (old.ndim - done.ndim)), new, old)

    rest = jax.tree_util.tree_map(where, fresh.replace(pipeline_state=None), state.replace(pipeline_state=None))
    return rest.replace(pipeline_state=wrappers.merge_worlds(done, fresh.pipeline_state, state.pipeline_state))


def _canonical(value):
    """A hashable, order-independent form of config overrides (dicts for config sections included)."""
    if isinstance(value, dict):
        return tuple(sorted((k, _canonical(v)) for k, v in value.items()))
    if isinstance(value, (list, tuple)):
        return (type(value).__name__, tuple(_canonical(v) for v in value))
    return value


_BATCHES: dict[tuple, Batch] = {}


def batch(task: str, num_envs: int, overrides: dict) -> Batch:
    """The Batch of `task` with these env config overrides for `num_envs` envs, built once per process."""
    if int(num_envs) < 1:
        raise ValueError(f"num_envs must be positive, got {num_envs}")
    key = (task, int(num_envs), _canonical(overrides))
    if key not in _BATCHES:
        _BATCHES[key] = _build(task, int(num_envs), overrides)
    return _BATCHES[key]


def _build(task: str, num_envs: int, overrides: dict) -> Batch:
    # worlds: the batch sizes MuJoCo Warp's contact buffer under impl=warp, as train and evaluate do.
    env = envs.make(task, worlds=num_envs, **overrides)
    return Batch(task, num_envs, env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step)),
                 jax.jit(merge_states), jax.jit(jax.vmap(jax.random.PRNGKey)))


def checked_seeds(seeds) -> np.ndarray:
    """Seeds as int64, each in [0, 2**32): as uint32 they give PRNGKey the key a Python int seed gives it."""
    seeds = np.asarray(seeds, dtype=np.int64)
    if np.any(seeds < 0) or np.any(seeds >= 2**32):
        raise ValueError(f"seeds must lie in [0, 2**32), got {seeds.tolist()}")
    return seeds
