"""Env throughput (a benchmark, not a test): env steps/s of one task's batched MJX env, measured as
num_envs × steps ÷ wall clock after a compiling run. Also splits the step into physics and tactile cost.

    python benchmarks/bench_env.py --task bi_reorient --num-envs 1024 8192 --image-size 128 --out env.json
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from bitouch_mjx import envs


def measure(task, num_envs, steps, tactile, image_size, overrides):
    env = envs.make(task, tactile_enabled=tactile, image_size=image_size, **overrides)
    reset = jax.jit(jax.vmap(env.reset))
    vstep = jax.vmap(env.step)

    @jax.jit
    def run(state, rng):
        def body(carry, k):
            s = vstep(carry, jax.random.uniform(k, (num_envs, env.action_size), minval=-1, maxval=1))
            return s, s.reward.mean()
        return jax.lax.scan(body, state, jax.random.split(rng, steps))

    state = reset(jax.random.split(jax.random.PRNGKey(0), num_envs))
    t0 = time.perf_counter()
    state, r = run(state, jax.random.PRNGKey(1))
    jax.block_until_ready(r)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, r = run(state, jax.random.PRNGKey(2))
    jax.block_until_ready(r)
    wall = time.perf_counter() - t0
    return dict(task=task, num_envs=num_envs, steps=steps, tactile=tactile, image_size=image_size,
                image_mode=env.config.image_mode, substeps=env.n_substeps, first_run_s=round(compile_s, 1),
                wall_s=round(wall, 3), env_steps_per_s=round(num_envs * steps / wall),
                unstable=float(state.metrics["unstable"].sum()))


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--task", default="bi_reorient")
    p.add_argument("--num-envs", type=int, nargs="+", default=[64])
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--tactile", choices=("on", "off", "both"), default="both")
    p.add_argument("--set", nargs="*", default=[], help="env config key=value (python literal)")
    p.add_argument("--out")
    a = p.parse_args()
    import ast

    overrides = {k: ast.literal_eval(v) for k, v in (s.split("=", 1) for s in a.set)}
    modes = {"on": [True], "off": [False], "both": [False, True]}[a.tactile]
    rows = []
    print(f"device: {jax.devices()[0].device_kind}, jax {jax.__version__}")
    for n in a.num_envs:
        for t in modes:
            row = measure(a.task, n, a.steps, t, a.image_size, overrides)
            rows.append(row)
            print(json.dumps(row), flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(dict(device=jax.devices()[0].device_kind, jax=jax.__version__, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
