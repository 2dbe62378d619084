"""PPO learns: a short training through the driver, on the cheap fake env, leaves a checkpoint whose policy
does better than the untrained one by far more than the evaluation's sampling error could give."""
from __future__ import annotations

import jax
import numpy as np
from brax.training.agents.ppo import networks as ppo_networks

import fake_env
from tiny import TINY_NET
from bitouch_mjx.ppo import checkpoint, config, driver, evaluation

fake_env.register()

SEED = 0
EPISODES = 256  # evaluation episodes per policy, from the same start states for both
# Standard errors the gain must exceed: were training useless, a gain this large would come by chance
# with a probability under 1e-6 (a normal tail), so a pass means the policy learned.
MIN_Z = 5.0


def _paired_gain(after: np.ndarray, before: np.ndarray) -> tuple[float, float]:
    """Mean per-episode gain and its standard error, from the spread of the gains themselves: both
    policies ran from the same start states, so the start's own difficulty cancels."""
    gain = np.asarray(after, np.float64) - np.asarray(before, np.float64)
    return float(gain.mean()), float(gain.std(ddof=1) / np.sqrt(gain.size))


def test_a_short_ppo_training_beats_the_untrained_policy_by_more_than_chance_allows(tmp_path):
    cfg = config.ppo_config(fake_env.FAKE_TASK)
    # 16 envs x 8 steps x 4 minibatches = 512 env steps per update, 64 updates in one epoch. The compile
    # costs the same whatever the step count, and this many updates learn with a wide margin over MIN_Z.
    cfg.update(num_envs=16, num_timesteps=32_768, unroll_length=8, batch_size=16, num_minibatches=4,
               num_updates_per_batch=2, num_evals=2, seed=SEED,
               log_training_metrics=False)  # no host callback: the training step stays in the compile cache
    cfg.network.update(TINY_NET)
    result = driver.train(fake_env.FAKE_TASK, cfg, env_overrides={"image_size": 8}, logdir=tmp_path,
                          show_progress=False)
    assert result.env_steps == 32_768

    # The checkpoint as evaluate reads it, and an agent of the same networks as brax initialises it.
    ckpt = checkpoint.load(tmp_path)
    untrained = checkpoint.initial_params(ckpt.config, jax.random.PRNGKey(SEED), ckpt.networks)
    env = fake_env.FakeTouchEnv(image_size=8)
    runner = evaluation.EpisodeRunner(env, EPISODES, env.config.episode_length,
                                      make_policy=ppo_networks.make_inference_fn(ckpt.networks))
    before = runner.run(untrained, seed=SEED + 1)
    after = runner.run(ckpt.params, seed=SEED + 1)

    # The return (minus the summed distance to the goal) and the success rate both rise.
    for name, a, b in (("episode_reward", after.episode_reward, before.episode_reward),
                       ("success", after.metrics["success"], before.metrics["success"])):
        gain, se = _paired_gain(a, b)
        assert se > 0, name  # the episodes differ, so the margin is measured, not zero
        assert gain > MIN_Z * se, (name, gain, se, float(np.mean(b)), float(np.mean(a)))
