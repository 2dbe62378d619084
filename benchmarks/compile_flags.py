"""Compile time against run time of one task's wrapped env (the tests' shape: 4 worlds, 32² images) under
JAX's compiler-effort settings, each in a fresh process with no persistent cache (a benchmark, not a test).
    python benchmarks/compile_flags.py [--task bi_push] [--steps 25] [--only default,backend_opt_level=1]
Prints, per setting: seconds to compile reset and step, and seconds for the steps after that."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

SETTINGS = {
    "default": {},
    "disable_most_optimizations": {"JAX_DISABLE_MOST_OPTIMIZATIONS": "1"},
    "exec_time_effort=-1": {"JAX_EXEC_TIME_OPTIMIZATION_EFFORT": "-1"},
    "llvm_no_expensive_passes": {"XLA_FLAGS": "--xla_llvm_disable_expensive_passes=true"},
    "backend_opt_level=1": {"XLA_FLAGS": "--xla_backend_optimization_level=1"},
    "backend_opt_level=0": {"XLA_FLAGS": "--xla_backend_optimization_level=0"},
    # what the test suite compiles with (tests/tiny.py)
    "tests": {"XLA_FLAGS": "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"},
}


def child(task: str, steps: int) -> dict:
    import jax
    import jax.numpy as jnp

    from bitouch_mjx import envs
    from bitouch_mjx.envs.wrappers import wrap_for_training

    env = wrap_for_training(envs.make(task, image_size=32), episode_length=25)
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    t0 = time.perf_counter()
    reset = jax.jit(env.reset).lower(keys).compile()
    state = reset(keys)
    action = jnp.zeros((4, env.action_size))
    step = jax.jit(env.step).lower(state, action).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(step(state, action))
    t0 = time.perf_counter()
    for _ in range(steps):
        state = step(state, action)
    jax.block_until_ready(state)
    run_s = time.perf_counter() - t0
    # Against the default's, this sum shows whether a setting changed the numbers (level 0 does, in the 7th digit).
    return dict(compile_s=round(compile_s, 1), run_s=round(run_s, 2), proprio_sum=float(jnp.sum(state.obs["proprio"])))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="bi_push")
    p.add_argument("--steps", type=int, default=25)
    p.add_argument("--only", default="", help="comma-separated setting names (default: all)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(args.task, args.steps)))
        return
    for name, extra in SETTINGS.items():
        if args.only and name not in args.only.split(","):
            continue
        env = dict(os.environ, JAX_ENABLE_COMPILATION_CACHE="false", **extra)
        out = subprocess.run([sys.executable, __file__, "--child", "--task", args.task, "--steps", str(args.steps)],
                             env=env, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
        print(name, out, flush=True)


if __name__ == "__main__":
    main()
