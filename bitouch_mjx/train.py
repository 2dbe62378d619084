"""Train a Bi-Touch task with PPO.

    python -m bitouch_mjx.train                                  # bi_reorient, 'cpu' preset: < 10 min on 2 cores
    python -m bitouch_mjx.train --task bi_push --preset full     # the GPU recipe
    python -m bitouch_mjx.train --task bi_lift --num-envs 64 --image-size 64 --set learning_rate=1e-3
    python -m bitouch_mjx.train --logdir runs/x --resume          # continue runs/x from its latest checkpoint
    python -m bitouch_mjx.train --resume policies/bi_lift         # fine-tune a shipped policy in a new run dir
    srun python -m bitouch_mjx.train --distributed --preset full  # one process per GPU (docs/distributed.md)

The run's config.json, tensorboard events and checkpoints go to --logdir (default runs/TASK-DATE-TIME).
Any PPO config key (see bitouch_mjx/ppo/config.py; nested ones dotted, e.g. network.tactile_feature_size)
or env config key can be set with --set KEY=VALUE; prefix 'ppo.' or 'env.' where a name is in both.
Bad input prints one line on stderr and exits with code 2.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from bitouch_mjx.ppo import cli, distributed

PROG = "python -m bitouch_mjx.train"
DEFAULT_TASK = "bi_reorient"
# The trained policies shipped with the repository (not package data), one directory per task with its
# eval.json: in the working directory (a clone's root, where `make train` runs) or beside an editable install.
SHIPPED_POLICIES = (Path("policies"), Path(__file__).resolve().parent.parent / "policies")


def build_parser() -> cli.OneLineParser:
    p = cli.OneLineParser(prog=PROG, description="Train a Bi-Touch task with brax PPO.")
    p.add_argument("--task", help=f"task name (default {DEFAULT_TASK}, or the --resume checkpoint's)")
    p.add_argument("--preset", choices=("cpu", "full", "paper"), default=None,
                   help="PPO preset: cpu (default; small, < 10 min on 2 cores), full (the GPU recipe) or paper "
                        "(the GPU recipe with the paper's setup: 128² images, a critic that sees what the policy sees)")
    p.add_argument("--num-envs", type=cli.positive_int, help="parallel envs (a multiple of the device count)")
    p.add_argument("--num-timesteps", type=cli.positive_int, help="env steps to train for")
    p.add_argument("--seed", type=cli.non_negative_int)
    p.add_argument("--max-minutes", type=cli.positive_float,
                   help="wall-clock budget: stop at the end of the last epoch that fits it, judged by the last epoch's length (its checkpoint is kept)")
    p.add_argument("--logdir", type=Path, help="run directory (default runs/TASK-DATE-TIME)")
    p.add_argument("--image-mode", help="env image_mode (e.g. depth, indentation)")
    p.add_argument("--image-size", type=cli.positive_int, help="tactile image side in pixels")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="DIR",
                   help="train --num-timesteps more from DIR (a checkpoint or run dir; without DIR, --logdir's "
                        "latest); a run dir's checkpoints continue in it, a lone checkpoint's in a new --logdir")
    p.add_argument("--set", dest="settings", action="append", type=cli.key_value, default=[], metavar="KEY=VALUE",
                   help="any PPO or env config key; repeatable")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    distributed.add_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        distributed.initialize(args)  # before anything touches a device
    except cli.UsageError as e:
        return cli.fail(PROG, str(e))
    with cli.quiet_stdout():
        from bitouch_mjx.ppo import checkpoint, driver, resolve
    cli.use_compilation_cache()

    try:
        # Resume: where from, and the run dir that new checkpoints go to.
        restore_from = None
        if args.resume is not None:
            if args.resume is True and args.logdir is None:
                raise cli.UsageError("--resume without DIR needs --logdir (the run to continue)")
            restore_from = args.logdir if args.resume is True else Path(args.resume)
        # The preset (or the resumed run's config), then the flags, then --set: all resolved here, once.
        flags = [(key, getattr(args, key)) for key in ("num_envs", "num_timesteps", "seed", "max_minutes",
                                                       "image_mode", "image_size") if getattr(args, key) is not None]
        run = resolve.resolve(args.task or (None if restore_from else DEFAULT_TASK), args.preset,
                              [*flags, *args.settings], checkpoint=restore_from, resume=restore_from is not None)
        ppo_cfg = run.ppo
        if run.checkpoint is not None and args.logdir is None and run.checkpoint.parent.name == checkpoint.CHECKPOINTS_DIR:
            args.logdir = run.checkpoint.parent.parent  # the run it belongs to; a lone checkpoint starts a new run
        logdir = args.logdir or Path("runs") / f"{run.task}-{time.strftime('%Y%m%d-%H%M%S')}"
    except cli.SettingsHelp as e:
        print(str(e))
        return 0
    except (cli.UsageError, resolve.ConfigError) as e:
        return cli.fail(PROG, str(e))

    steps = f"{ppo_cfg.num_timesteps:,} steps"
    planned = resolve.planned_env_steps(ppo_cfg)
    if planned != ppo_cfg.num_timesteps:  # a resumed run keeps its num_evals, so this can be far off
        steps += f" (brax runs {planned:,}: whole training steps in each epoch; --set num_evals sets the epochs)"
    if distributed.is_primary():
        print(f"training {run.task}: {ppo_cfg.num_envs} envs, {steps}, {resolve.devices_to_use(ppo_cfg)} "
              f"device(s){distributed.in_each_process()} ({_backend()}), logdir {logdir}", flush=True)
    try:
        result = driver.train(run, logdir=logdir, show_progress=not args.no_progress)
    except resolve.ConfigError as e:
        return cli.fail(PROG, str(e))
    except Exception as e:  # XLA's out-of-memory error has no class of its own to catch
        if "RESOURCE_EXHAUSTED" not in str(e):
            raise
        size = run.env.get("image_size")
        return cli.fail(PROG, f"out of device memory with {ppo_cfg.num_envs} envs and {size}² tactile images "
                              f"(an H100 trains 8192 envs at 64², not at 128²); lower --num-envs or --image-size")
    if not distributed.is_primary():
        return 0  # process 0 reports the run
    steady = (f", {result.env_steps_per_s_after_first_epoch:,.0f} after the first epoch"
              if result.env_steps_per_s_after_first_epoch else "")
    if result.stopped_by_time_limit:
        print(f"stopped by --max-minutes {ppo_cfg.max_minutes:g} before {ppo_cfg.num_timesteps:,} steps")
    print(f"done: {result.env_steps:,} env steps in {result.wall_clock_s:.1f} s "
          f"({result.env_steps_per_s:,.0f} env steps/s overall{steady})")
    for line in achievement_lines(run.task, result.metrics, result.total_env_steps):
        print(line)
    if result.checkpoint is not None:
        print(f"checkpoint: {result.checkpoint}")
        print(f"evaluate:   python -m bitouch_mjx.evaluate --checkpoint {logdir}")
    return 0


def _shipped_eval(task: str) -> dict | None:
    for root in SHIPPED_POLICIES:
        try:
            data = json.loads((root / task / "eval.json").read_text())
        except (OSError, ValueError):
            continue
        if isinstance(data, dict) and isinstance(data.get("metrics"), dict):
            return data
    return None


def _fmt(value: float) -> str:
    return f"{value:.2f}" if abs(value) < 100 else f"{value:,.0f}"


def achievement_lines(task: str, metrics: dict, total_env_steps: int) -> list[str]:
    """What the run reached, beside what the shipped policy of the task scores: the run's last checkpoint
    evaluation (eval/*) where it ran one, else its last training episodes (episode/*, with the policy's
    exploration noise), for the metrics of the shipped policy's table row. Empty when the task ships no
    policy and logged none of its metrics."""
    shipped = _shipped_eval(task)
    names = [k for k in (shipped or {}).get("metrics", {}) if k != "unstable"]
    if not names:
        names = sorted({k.split("/", 1)[1] for k in metrics if k.startswith("eval/")})
    for prefix, what in (("eval/", "its last evaluation"), ("episode/", "its last training episodes")):
        ours = {n: float(metrics[prefix + n]) for n in names if prefix + n in metrics}
        if ours:
            break
    else:
        return []
    lines = [f"reached: {', '.join(f'{n} {_fmt(v)}' for n, v in ours.items())} ({what}, "
             f"{total_env_steps:,} env steps)"]
    if shipped is not None:
        theirs = {n: float(shipped["metrics"][n]["mean"]) for n in ours if "mean" in shipped["metrics"].get(n, {})}
        lines.append(f"compare: policies/{task} ({int(shipped.get('step', 0)):,} env steps) scores "
                     f"{', '.join(f'{n} {_fmt(v)}' for n, v in theirs.items())} over {shipped.get('episodes', '?')} "
                     f"evaluation episodes (docs/results.md, with the settings in its config.json, which may not be this "
                     f"run's)")
    return lines


def _backend() -> str:
    import jax

    return jax.default_backend()


if __name__ == "__main__":
    sys.exit(main())
