"""What the agent sees of a task env in training: its observation renamed for brax's normaliser and made
finite, the per-episode bookkeeping of brax's wrappers, and the eval env brax is given but never steps."""
from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

from bitouch_mjx.envs.wrappers import wrap_for_training
from bitouch_mjx.ppo import networks


NONFINITE_METRIC = "nonfinite_obs"


class AgentObservationWrapper(Wrapper):
    """What the agent sees of one env: obs['tactile'] renamed to networks.TACTILE_OBS_KEY (the env still
    sees its own names), and observations and reward made finite. A NaN or inf that reached the learner
    would turn every parameter into NaN; instead it is zeroed and counted in the metric NONFINITE_METRIC
    (1 on a step where any observation or the reward was not finite), so it shows in the logs."""

    def _sanitise(self, state: State) -> State:
        obs = networks.agent_observation(state.obs)
        leaves = jax.tree_util.tree_leaves(obs) + [state.reward]
        bad = jnp.logical_not(jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])))
        obs = jax.tree_util.tree_map(lambda x: jnp.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0), obs)
        metrics = dict(state.metrics, **{NONFINITE_METRIC: bad.astype(jnp.float32)})
        return state.replace(obs=obs, reward=jnp.nan_to_num(state.reward, nan=0.0, posinf=0.0, neginf=0.0),
                             metrics=metrics)

    def reset(self, rng: jax.Array) -> State:
        return self._sanitise(self.env.reset(rng))

    def step(self, state: State, action: jax.Array) -> State:
        obs = dict(state.obs)
        if networks.TACTILE_OBS_KEY in obs:
            obs[networks.ENV_TACTILE_KEY] = obs.pop(networks.TACTILE_OBS_KEY)
        metrics = {k: v for k, v in state.metrics.items() if k != NONFINITE_METRIC}
        return self._sanitise(self.env.step(state.replace(obs=obs, metrics=metrics), action))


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
    """A brax `wrap_env_fn`: agent obs names, then the envs' training wrappers (vmap, episode bookkeeping
    with final metrics, auto-reset onto a freshly sampled episode, optionally staggered episode starts)."""

    def wrap(env, episode_length: int = 1000, action_repeat: int = 1, randomization_fn=None):
        return wrap_for_training(AgentObservationWrapper(env), episode_length, action_repeat, randomization_fn,
                                 final_metrics, stagger_episodes)

    return wrap
