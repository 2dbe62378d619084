"""Physics matmul precision (a benchmark, not a test): for each task, zero-action rollouts under JAX's
default precision (TF32 on H100) and under "highest" (float32). Prints per precision: env steps/s, the
share of worlds whose object rose more than 20 mm within the first 10 steps (the sensors rise 5 mm then;
only bi_lift lifts at all), and the unstable worlds reset.
    python benchmarks/physics_precision.py --tasks bi_lift,bi_reorient --num-envs 2048 --steps 40
"""
import argparse
import json
import time

import jax
import jax.numpy as jnp

from bitouch_mjx import envs
from bitouch_mjx.models import sim
from bitouch_mjx.envs.wrappers import wrap_for_training


def run(task, precision, num_envs, steps, image_size):
    sim.PRECISION = precision  # read when the step is traced
    env = envs.make(task, image_size=image_size)
    wrapped = wrap_for_training(env, episode_length=env.config.episode_length)
    reset, step = jax.jit(wrapped.reset), jax.jit(wrapped.step)
    zero = jnp.zeros((num_envs, env.action_size))

    def rollout(state):
        def body(s, _):
            s = step(s, zero)
            z = jax.vmap(env.object_poses)(s.pipeline_state)[:, 0, 2]
            return s, (z, s.metrics["unstable"])
        return jax.lax.scan(body, state, None, length=steps)

    rollout = jax.jit(rollout)
    state = reset(jax.random.split(jax.random.PRNGKey(0), num_envs))
    z0 = jax.vmap(env.object_poses)(state.pipeline_state)[:, 0, 2]
    jax.block_until_ready(rollout(state))  # compile
    t = time.perf_counter()
    _, (z, unstable) = jax.block_until_ready(rollout(state))
    wall = time.perf_counter() - t
    rise = z[:10] - z0
    return dict(task=task, precision=precision, num_envs=num_envs, steps=steps,
                env_steps_per_s=round(num_envs * steps / wall), launched=float(jnp.mean(jnp.max(rise, 0) > 0.02)),
                max_rise_mm=float(jnp.max(rise) * 1000), unstable=float(jnp.sum(unstable)))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--tasks", default="bi_lift,bi_reorient")
    p.add_argument("--num-envs", type=int, default=2048)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--precisions", default="default,highest")
    a = p.parse_args()
    print("device:", jax.devices()[0].device_kind, flush=True)
    for task in a.tasks.split(","):
        for precision in a.precisions.split(","):
            print(json.dumps(run(task, precision, a.num_envs, a.steps, a.image_size)), flush=True)


if __name__ == "__main__":
    main()
