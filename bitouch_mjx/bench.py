"""Throughput benchmark (not a test): env steps/s per task and num_envs, with and without tactile images,
and PPO training steps/s. Prints JSON (and writes it with --json).

    python -m bitouch_mjx.bench                                   # every task; num_envs 64 … 16384 on GPU
    python -m bitouch_mjx.bench --tasks bi_push --num-envs 1024,8192 --image-size 128 --json bench.json
    python -m bitouch_mjx.bench --no-train --images on
    python -m bitouch_mjx.bench --tasks bi_reorient --num-envs 8192,32768 --steps 10 --images on --image-size 128 \
        --no-train --set sim_dt_s=0.0142857                         # any env config key, as train's --set

Env steps/s: a jitted scan of --steps vmapped env steps with uniform random actions, timed after a first
(compiling) run; steps/s = num_envs x steps / wall clock. "images off" sets the env key tactile_enabled to
False (skipped where the task has no such key). Each row also gives the physics substeps per env step and
how many worlds went unstable (non-finite state or |qvel| > max_qvel, reset by the env) and how many had an
object faster than 0.5 m/s (flung by the contact solve: the TCPs move at 5-10 mm/s) during the last timed
run. Training
steps/s: the driver with the chosen preset for --train-timesteps steps, measured as env steps / wall clock
after the first epoch (compilation excluded) and overall; twice per task: on the task ('physics': 'task')
and on a stand-in with the task's observations, actions and metrics but no physics and no images to render
('physics': 'none', the learner alone: the policy on every step, the updates). Env-only, learner-only and
training steps/s side by side show which one bounds training. The first run's time (first_run_s) is a compile
time only with a cold compilation cache (`JAX_COMPILATION_CACHE_DIR=` turns the cache off; README).
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from bitouch_mjx.ppo import cli

PROG = "python -m bitouch_mjx.bench"
GPU_NUM_ENVS = (64, 256, 1024, 4096, 16384)
CPU_NUM_ENVS = (16, 64)


def _int_list(text: str) -> tuple[int, ...]:
    values = tuple(cli.positive_int(t) for t in text.split(",") if t.strip())
    if not values:
        raise ValueError("empty list")
    return values


def build_parser() -> cli.OneLineParser:
    p = cli.OneLineParser(prog=PROG, description="Env and training throughput of the Bi-Touch tasks.")
    p.add_argument("--tasks", help="comma-separated tasks (default: all)")
    p.add_argument("--num-envs", type=_int_list, help="comma-separated (default GPU 64,...,16384; CPU 16,64)")
    p.add_argument("--steps", type=cli.positive_int, default=100, help="env steps per env per timed run")
    p.add_argument("--repeats", type=cli.positive_int, default=2, help="timed runs after the compiling one")
    p.add_argument("--images", choices=("both", "on", "off"), default="both")
    p.add_argument("--image-size", type=cli.positive_int, help="tactile image side (default: the task's)")
    p.add_argument("--no-train", action="store_true", help="skip the training benchmark")
    p.add_argument("--preset", choices=("cpu", "full", "paper"), help="training preset (default: cpu on CPU, else full)")
    p.add_argument("--train-num-envs", type=cli.positive_int, help="num_envs for training (default: the preset's)")
    p.add_argument("--train-timesteps", type=cli.positive_int, help="training env steps (default 3 epochs' worth)")
    p.add_argument("--set", dest="settings", action="append", type=cli.key_value, default=[], metavar="KEY=VALUE",
                   help="env config key for every benchmarked env (e.g. sim_dt_s=0.0142857); repeatable")
    p.add_argument("--json", dest="json_path", type=Path)
    return p


def bench_env(task: str, num_envs: int, steps: int, repeats: int, overrides: dict, env=None,
              extra: Callable[[Any], dict] | None = None) -> dict:
    """One row: `env` (default: made from `overrides`); `extra(final batched state)` adds fields."""
    import jax
    import jax.numpy as jnp

    from bitouch_mjx import envs

    env = env if env is not None else envs.make(task, worlds=num_envs, **overrides)
    reset = jax.jit(jax.vmap(env.reset))
    vstep = jax.vmap(env.step)
    action_size = int(env.action_size)
    obj_dofs = [int(d) for d in getattr(env, "_obj_dof", ())]

    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (num_envs, action_size), minval=-1.0, maxval=1.0)
            s = vstep(s, a)
            speeds = [jnp.linalg.norm(s.pipeline_state.qvel[:, d:d + 3], axis=-1) for d in obj_dofs]
            speed = jnp.max(jnp.stack(speeds), axis=0) if speeds else jnp.zeros(num_envs)
            return s, (s.metrics.get("unstable", jnp.zeros(num_envs)), speed)

        state, (unstable, speed) = jax.lax.scan(body, state, jax.random.split(key, steps))
        # The TCPs move at 5-10 mm/s: an object at 0.5 m/s was flung by the contact solve (docs/results.md).
        return state, (jnp.sum(jnp.any(unstable > 0, axis=0)), jnp.sum(jnp.max(speed, axis=0) > 0.5))

    run = jax.jit(run, donate_argnums=0)
    t0 = time.time()
    state = reset(jax.random.split(jax.random.PRNGKey(0), num_envs))
    state, (unstable, thrown) = run(state, jax.random.PRNGKey(1))
    jax.block_until_ready(state)
    compile_s = time.time() - t0
    times = []
    for i in range(repeats):
        t = time.time()
        state, (unstable, thrown) = run(state, jax.random.PRNGKey(2 + i))
        jax.block_until_ready(state)
        times.append(time.time() - t)
    best = min(times)
    return dict(**(extra(state) if extra is not None else {}),
                task=task, num_envs=num_envs, steps_per_env=steps, overrides=_plain(overrides),
                substeps=getattr(env, "n_substeps", None),
                unstable_worlds=int(unstable), thrown_worlds=int(thrown),
                env_steps_per_s=num_envs * steps / best, env_steps_per_s_mean=num_envs * steps * len(times) / sum(times),
                first_run_s=compile_s, ok=True, finite=bool(jnp.all(jnp.isfinite(state.reward))))


def learner_only_env(env):
    """A stand-in for `env` with its observation shapes, action size, metrics and config, and no physics or
    rendering: its observations are constant except for a trace of the action (so that the policy's forward
    pass on each step is not optimised away), its reward 0, and no episode ends before the time limit."""
    import jax
    import jax.numpy as jnp
    from brax.envs.base import State

    from bitouch_mjx.envs.base import TaskEnv

    shape = jax.eval_shape(env.reset, jax.random.PRNGKey(0))

    class LearnerOnly(TaskEnv):
        config, eval_metrics, headline_metric = env.config, env.eval_metrics, env.headline_metric

        def reset(self, rng):
            obs = {k: jnp.zeros(v.shape, v.dtype) for k, v in shape.obs.items()}
            metrics = {k: jnp.zeros(v.shape, v.dtype) for k, v in shape.metrics.items()}
            return State(pipeline_state=None, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()), metrics=metrics,
                         info={})

        def step(self, state, action):
            obs = dict(state.obs, proprio=state.obs["proprio"] + 1e-6 * jnp.mean(action))
            return state.replace(obs=obs)

        @property
        def observation_size(self):
            return {k: tuple(v.shape) for k, v in shape.obs.items()}

        @property
        def action_size(self):
            return env.action_size

        @property
        def backend(self):
            return "none"

    return LearnerOnly()


def bench_train(run, preset: str, num_envs: int | None, timesteps: int | None, learner_only: bool = False) -> dict:
    """One training row of `run` (a resolve.resolve of the task and preset), resized to `num_envs` and 3 epochs."""
    from bitouch_mjx.ppo import driver, resolve

    cfg = run.ppo.copy_and_resolve_references()
    if num_envs is not None:
        cfg.num_envs = num_envs
        if (cfg.batch_size * cfg.num_minibatches) % num_envs:
            cfg.batch_size = max(num_envs // cfg.num_minibatches, 1)
            if (cfg.batch_size * cfg.num_minibatches) % num_envs:
                cfg.batch_size, cfg.num_minibatches = num_envs, 1
    per_update = cfg.batch_size * cfg.num_minibatches * cfg.unroll_length
    cfg.num_evals = 4  # 3 epochs: the first compiles, the other two are timed
    cfg.num_timesteps = timesteps or 3 * per_update
    cfg.num_eval_episodes = 0
    resolve.check_config(cfg)
    run = dataclasses.replace(run, ppo=cfg)
    # The learner alone: the env the training would build, then its stand-in.
    stand_in = learner_only_env(run.make_env()) if learner_only else None
    result = driver.train(run, logdir=None, show_progress=False, env=stand_in)
    return dict(task=run.task, preset=preset, physics="none" if learner_only else "task", num_envs=int(cfg.num_envs),
                env_steps=result.env_steps,
                wall_clock_s=result.wall_clock_s, env_steps_per_s_overall=result.env_steps_per_s,
                env_steps_per_s_after_first_epoch=result.env_steps_per_s_after_first_epoch,
                overrides=_plain(run.env_overrides), ok=True,
                last_episode_metrics={k: v for k, v in result.metrics.items() if k.startswith("episode/")})


def _plain(d: dict) -> dict:
    return {k: v for k, v in d.items()}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    with cli.quiet_stdout():
        import jax

        from bitouch_mjx import envs
        from bitouch_mjx.ppo import driver, resolve
    cli.use_compilation_cache()

    chosen = tuple(t.strip() for t in args.tasks.split(",")) if args.tasks else envs.task_names()
    on_cpu = jax.default_backend() == "cpu"
    num_envs_list = args.num_envs or (CPU_NUM_ENVS if on_cpu else GPU_NUM_ENVS)
    preset = args.preset or ("cpu" if on_cpu else "full")
    out = dict(
        date=datetime.datetime.now().isoformat(timespec="seconds"),
        backend=jax.default_backend(),
        devices=[str(d) for d in jax.local_devices()],
        device_kind=jax.local_devices()[0].device_kind,
        versions=driver.versions(),
        env=[],
        train=[],
    )
    runs = {}
    for task in chosen:  # every bad --set fails here, before anything runs
        settings = [*([("image_size", args.image_size)] if args.image_size is not None else []), *args.settings]
        try:  # the env rows: the task's env with --set; the training rows: the preset's run with --set
            runs[task] = (resolve.resolve(task, settings=settings, env_only=True), resolve.resolve(task, preset, settings, env_only=True))
        except cli.SettingsHelp as e:
            print(f"{task}: {e}")
            return 0
        except resolve.ConfigError as e:
            return cli.fail(PROG, f"{task}: {e}")
    for task in chosen:
        env_run, train_run = runs[task]
        base, default = env_run.env_overrides, env_run.env
        variants = []
        if args.images in ("both", "on"):
            variants.append(("on", dict(base, tactile_enabled=True) if "tactile_enabled" in default else dict(base)))
        if args.images in ("both", "off"):
            if "tactile_enabled" in default:
                variants.append(("off", dict(base, tactile_enabled=False)))
            else:
                out["env"].append(dict(task=task, images="off", ok=False, error="env has no tactile_enabled key"))
        for n in num_envs_list:
            for images, overrides in variants:
                try:
                    row = bench_env(task, n, args.steps, args.repeats, overrides)
                except Exception as e:  # noqa: BLE001 - e.g. out of memory at large num_envs: record and go on
                    row = dict(task=task, num_envs=n, ok=False, error=f"{type(e).__name__}: {e}".splitlines()[0],
                               traceback=traceback.format_exc(limit=3))
                row["images"] = images
                out["env"].append(row)
                _progress(row)
        for learner_only in (() if args.no_train else (False, True)):
            try:
                row = bench_train(train_run, preset, args.train_num_envs, args.train_timesteps, learner_only)
            except Exception as e:  # noqa: BLE001
                row = dict(task=task, preset=preset, ok=False, error=f"{type(e).__name__}: {e}".splitlines()[0])
            out["train"].append(row)
            _progress(row)
    text = json.dumps(out, indent=2, sort_keys=True)
    print(text)
    if args.json_path is not None:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(text)
    return 0


def _progress(row: dict) -> None:
    if not row.get("ok"):
        print(f"{row.get('task')}: failed: {row.get('error')}", file=sys.stderr, flush=True)
    elif "images" in row:
        print(f"{row['task']} images {row['images']:>3} num_envs {row['num_envs']:>6}: "
              f"{row['env_steps_per_s']:>12,.0f} env steps/s ({row['unstable_worlds']} unstable, "
              f"{row['thrown_worlds']} with an object > 0.5 m/s)", file=sys.stderr, flush=True)
    else:
        what = "training" if row["physics"] == "task" else "learner alone"
        print(f"{row['task']} {what} ({row['preset']}, {row['num_envs']} envs): "
              f"{row['env_steps_per_s_after_first_epoch'] or 0:,.0f} env steps/s after compile, "
              f"{row['env_steps_per_s_overall']:,.0f} overall", file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main())
