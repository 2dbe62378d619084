"""Evaluate a trained policy: deterministic episodes, the task's table row as markdown and JSON.

    python -m bitouch_mjx.evaluate --checkpoint runs/bi_push-...            # a run's latest checkpoint
    python -m bitouch_mjx.evaluate --checkpoint runs/x/checkpoints/000000409600 --episodes 20 \
        --json out.json --video out.mp4                                     # or .gif
    python -m bitouch_mjx.evaluate --checkpoint policies/bi_lift --nominal  # without its randomisation

The environment is rebuilt from the checkpoint's config (its env overrides, less its domain randomisation
with --nominal; --set KEY=VALUE changes env keys for the evaluation, --set help lists them). Episodes default
to the env's `eval_episodes` (the paper's protocol) or 10. The table goes to stdout, and the results as JSON
(every episode's values) to --json's file, or to stdout without --json.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: the video's offscreen renderer

from bitouch_mjx.ppo import cli  # noqa: E402

PROG = "python -m bitouch_mjx.evaluate"
DEFAULT_EPISODES = 10


def build_parser() -> cli.OneLineParser:
    p = cli.OneLineParser(prog=PROG, description="Evaluate a PPO checkpoint on its task.")
    p.add_argument("--checkpoint", required=True, type=Path, help="a run's logdir (latest checkpoint) or one checkpoint")
    p.add_argument("--episodes", type=cli.positive_int, help="episodes (default: the task's protocol, else 10)")
    p.add_argument("--seed", type=cli.non_negative_int, default=1000, help="seed of the first episode's reset")
    p.add_argument("--video", type=Path, help="write episode 0 as a video: both arms and the two tactile images (.mp4 or .gif)")
    p.add_argument("--json", dest="json_path", type=Path, help="also write the results as JSON here")
    p.add_argument("--nominal", action="store_true",
                   help="without the training run's randomisation (dynamics and images); --set still applies")
    p.add_argument("--set", dest="settings", action="append", type=cli.key_value, default=[], metavar="KEY=VALUE",
                   help="env config key for the evaluation; repeatable")
    return p


def replaced_key_notes(env, set_keys) -> list[str]:
    """Say which --set keys this evaluation does not read (the env's eval protocol sets them instead)."""
    return [f"{key} is training's; evaluation uses {eval_key}={env.config[eval_key]} (--set {eval_key}=...)"
            for key, eval_key in env.eval_replaces.items()
            if key in set_keys and eval_key not in set_keys]


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    with cli.quiet_stdout():
        import numpy as np

        from bitouch_mjx.ppo import evaluation, resolve
    cli.use_compilation_cache()

    try:
        # Output paths first: a path that cannot be written should not cost the whole evaluation.
        if args.video is not None:
            cli.check_output_path(args.video, "--video", cli.VIDEO_SUFFIXES, create_parents=True)
        if args.json_path is not None:
            cli.check_output_path(args.json_path, "--json", create_parents=True)
        # The training run's env (less its randomisation with --nominal), then --set: resolved once.
        run = resolve.resolve(checkpoint=args.checkpoint, settings=args.settings, nominal=args.nominal, env_only=True)
        ckpt = run.load_checkpoint()
        env = run.make_env()
    except cli.SettingsHelp as e:
        print(str(e))
        return 0
    except (cli.UsageError, resolve.ConfigError) as e:
        return cli.fail(PROG, str(e))

    episodes = args.episodes or int(env.eval_episodes or DEFAULT_EPISODES)
    set_keys = {k.removeprefix("env.") for k, _ in args.settings}
    for line in replaced_key_notes(env, set_keys):
        print(f"{PROG}: note: {line}", file=sys.stderr)
    if run.env.get("impl") == "warp" and ("warp_naconmax" not in set_keys or not run.env.warp_naconmax):
        # The training run's contacts per world (its worlds per device), for one world per episode here.
        worlds = int(ckpt.config["ppo"]["num_envs"]) // max(int(ckpt.config.get("devices", 1)), 1)
        env = run.make_env(episodes, worlds)
    task, episode_length = run.task, int(env.config.episode_length)
    metric_names = evaluation.eval_metric_names(env)
    from brax.training.agents.ppo import networks as ppo_networks

    runner = evaluation.EpisodeRunner(env, episodes, episode_length, metric_names=metric_names,
                                      make_policy=ppo_networks.make_inference_fn(ckpt.networks),
                                      record=args.video is not None)
    results = runner.run(ckpt.params, seed=args.seed)
    groups = env.eval_groups
    data = evaluation.results_json(task, results, extra=dict(checkpoint=str(ckpt.path), step=ckpt.step,
                                                             seed=args.seed, env_overrides=_overrides(env, run)),
                                   groups=groups)
    finite = all(np.all(np.isfinite(v)) for v in results.metrics.values())
    print(evaluation.markdown_table(task, results, metric_names))
    if groups:
        print()
        print(evaluation.group_table(task, results, *groups))
    if args.json_path is not None:
        print(f"json: {evaluation.save_json(args.json_path, data)}", file=sys.stderr)
    else:
        print()
        print(json.dumps(data, indent=2, sort_keys=True))
    if args.video is not None:
        ctrl_dt = float(env.config.ctrl_dt_s)
        try:
            frames = evaluation.compose_frames(results.trajectory, evaluation.scene_render_fn(env))
        except Exception as e:  # noqa: BLE001 - no GL here, say: the tactile images alone still make a video
            print(f"{PROG}: warning: scene rendering failed ({type(e).__name__}: {e}); tactile images only",
                  file=sys.stderr)
            frames = evaluation.compose_frames(results.trajectory, None)
        try:
            path = evaluation.write_video(args.video, frames, fps=1.0 / ctrl_dt)
        except RuntimeError as e:
            return cli.fail(PROG, str(e))
        print(f"video: {path}", file=sys.stderr)
    unstable = results.unstable_note()
    if unstable:
        print(f"{PROG}: warning: {unstable}", file=sys.stderr)
    if not finite:
        print(f"{PROG}: warning: some metrics are not finite", file=sys.stderr)
    return 0


def _overrides(env, run) -> dict:
    """The env overrides evaluated with, as the json records them: the run's and --set's, and the Warp
    contact buffer it was sized to."""
    if env.config.get("impl") == "warp" and env.config.warp_naconmax != run.env.warp_naconmax:
        return dict(run.env_overrides, warp_naconmax=int(env.config.warp_naconmax))
    return run.env_overrides


if __name__ == "__main__":
    sys.exit(main())
