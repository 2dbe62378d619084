"""What a task scores without a trained policy (a benchmark, not a test): the evaluation protocol of
`python -m bitouch_mjx.evaluate` run with the zero action (hold still), uniform random actions, or one
constant action (a scripted push). A trained policy's row means something only where it beats these.

    python benchmarks/baseline_policy.py --task bi_lift --episodes 20 --policy zero random
    python benchmarks/baseline_policy.py --task bi_gather --policy constant --action 1,0,1,0
"""
from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

from bitouch_mjx import envs
from bitouch_mjx.ppo import cli, evaluation, resolve


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="bi_lift", choices=envs.TASKS)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=1000, help="as evaluate's default")
    p.add_argument("--policy", nargs="+", default=["zero", "random"], choices=["zero", "random", "constant"])
    p.add_argument("--action", type=lambda v: [float(x) for x in v.split(",")], default=None,
                   help="the constant policy's action, comma-separated (e.g. 1,0,1,0)")
    p.add_argument("--image-size", type=int, default=32, help="the images do not reach these policies")
    p.add_argument("--set", dest="settings", action="append", type=cli.key_value, default=[], metavar="KEY=VALUE",
                   help="env config key, as evaluate's --set; repeatable")
    args = p.parse_args()
    try:  # typed and resolved as evaluate's --set (dotted keys such as reward_config.scales.progress too)
        overrides = resolve.resolve(args.task, settings=args.settings, env_only=True).env_overrides
    except (cli.UsageError, resolve.ConfigError) as e:
        p.error(str(e))
    env = envs.make(args.task, worlds=args.episodes, image_size=args.image_size, **overrides)
    runner = evaluation.EpisodeRunner(env, args.episodes, env.config.episode_length)

    shape = (args.episodes, env.action_size)  # the rollout calls the policy on the whole batch

    def zero(obs, key):
        return jnp.zeros(shape), {}

    def random(obs, key):
        return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0), {}

    if "constant" in args.policy and (args.action is None or len(args.action) != env.action_size):
        p.error(f"--policy constant needs --action with {env.action_size} comma-separated values")

    def constant(obs, key):
        return jnp.broadcast_to(jnp.asarray(args.action), shape), {}

    policies = dict(zero=zero, random=random, constant=constant)
    for name in args.policy:
        print(f"policy: {name}")
        print(evaluation.markdown_table(args.task, runner.run(policies[name], seed=args.seed), env.eval_metrics))


if __name__ == "__main__":
    main()
