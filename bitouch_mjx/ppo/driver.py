"""Training driver: brax's PPO (the whole loop jitted) around a Bi-Touch task, with logging and checkpoints.

    result = train(resolve.resolve("bi_reorient", "cpu", [("seed", 1)]), logdir="runs/x")
    result = train("bi_reorient", ppo_config=config.ppo_config("bi_reorient"), logdir="runs/x")   # the same, resolved here

What it adds to `brax.training.agents.ppo.train`:
- the environment from the registry (`envs.make`) or passed in, and a per-episode metrics wrapper that logs
  the task metrics' final values (e.g. success at the end of the episode) rather than brax's sums, and an
  auto-reset that starts each new episode from a fresh reset (brax's replays the first one);
- every device of every process (brax pmaps over them; distributed.py starts several processes); num_envs
  must divide by their number, and process 0 alone writes the run directory and shows the progress bar;
- a progress bar (ETA, reward, headline metric), tensorboardX scalars (every metric, env steps/s measured
  as steps / wall clock, not brax's training/sps), Orbax checkpoints and the run config as JSON;
- resume from a checkpoint: brax 0.14.2 restores (normalizer, policy, value) params through
  `restore_params`; the optimizer's moments start afresh and the step count continues from the
  checkpoint's.
"""
from __future__ import annotations

import dataclasses
import json
import platform
import time
from pathlib import Path
from typing import Any, Callable, Mapping

from bitouch_mjx.ppo import compat  # noqa: F401  (installs the jax shim before brax's PPO runs)

import jax
import ml_collections
import numpy as np
from brax.training.agents.ppo import train as brax_ppo

from bitouch_mjx.ppo import checkpoint, distributed, evaluation, networks
from bitouch_mjx.ppo.agent_env import UnusedEvalEnv, make_wrap_env_fn
from bitouch_mjx.ppo.progress import ProgressFn, ProgressReporter, TimeLimitReached
from bitouch_mjx.ppo.resolve import ConfigError, Resolved, devices_to_use, planned_env_steps, resolve


@dataclasses.dataclass
class TrainResult:
    logdir: Path | None
    checkpoint: Path | None  # the last checkpoint written
    make_policy: Callable
    params: tuple[Any, Any, Any]
    env_steps: int  # env steps done by this call
    total_env_steps: int  # including those of the checkpoint resumed from
    wall_clock_s: float  # of brax's train call, compilation included
    env_steps_per_s: float  # env_steps / wall_clock_s
    env_steps_per_s_after_first_epoch: float | None  # steady state: excludes compilation
    metrics: dict[str, float]  # the last scalars logged
    stopped_by_time_limit: bool = False  # max_minutes ended the run before num_timesteps


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.generic,)):
        return x.item()
    return x


# --- the driver -------------------------------------------------------------------------------------

def train(run: Resolved | str,
          ppo_config: ml_collections.ConfigDict | None = None,
          env_overrides: Mapping[str, Any] | None = None,
          logdir: str | Path | None = None,
          progress_fn: ProgressFn | None = None,
          *,
          env=None,
          restore_from: str | Path | None = None,
          show_progress: bool = True) -> TrainResult:
    """Train a task with brax PPO.

    run: a resolve.resolve(...) (what the commands pass), or a task name, resolved here with ppo_config (a
    config.ppo_config(...); default: the task's 'cpu' preset), env_overrides (env config keys, dotted for nested
    ones, on top of the preset's `env` section) and restore_from (a checkpoint or run dir to start from: params
    and normalizer; steps continue from it). logdir: where config.json, tensorboard events and checkpoints go
    (None: nothing is written). progress_fn(step, scalars): called with every batch of scalars logged. env: an
    environment object to use instead of the one the config describes.
    """
    if not isinstance(run, Resolved):
        run = resolve(run, ppo=ppo_config, env=env_overrides, checkpoint=restore_from, resume=restore_from is not None)
    task, ppo_cfg = run.task, run.ppo
    if not distributed.is_primary():  # brax logs and calls back on process 0 alone: the others write nothing
        logdir, progress_fn, show_progress = None, None, False
    logdir = Path(logdir) if logdir is not None else None
    if logdir is not None:  # before the env is built: a refused logdir costs nothing
        try:
            checkpoint.check_logdir(logdir, int(run.saved.get("step", 0)) if run.saved is not None else None)
        except checkpoint.CheckpointError as e:
            raise ConfigError(str(e)) from None
    restored = run.load_checkpoint() if run.checkpoint is not None else None
    env_given = env is not None
    ndev = devices_to_use(ppo_cfg)
    worlds = int(ppo_cfg.num_envs) // (ndev * jax.process_count())  # per device
    if not env_given:
        env = run.make_env(worlds)
    final_metrics = evaluation.eval_metric_names(env)
    reset_shape = jax.eval_shape(env.reset, jax.random.PRNGKey(0))  # tracing an MJX reset takes seconds: once
    env_metrics = tuple(reset_shape.metrics.keys())
    headline = evaluation.headline_metric(env)
    episode_length = int(env.config.episode_length)
    if episode_length <= 0:
        raise ConfigError("the env config has no positive episode_length")
    if logdir is not None:
        logdir.mkdir(parents=True, exist_ok=True)


    step_offset = restored.step if restored is not None else 0
    run_config = _jsonable(dict(
        task=task,
        ppo=ppo_cfg.to_dict(),
        network=networks.normalised_network_config(ppo_cfg.network.to_dict()),
        env_overrides={} if env_given else run.env_overrides,
        env_config=env.config.to_dict() if env_given else run.env.to_dict(),
        observation_size={k: list(v.shape) for k, v in reset_shape.obs.items()},
        action_size=int(env.action_size),
        normalize_observations=bool(ppo_cfg.normalize_observations),
        eval_metrics=list(final_metrics),
        headline_metric=headline,
        devices=ndev,
        processes=jax.process_count(),
        backend=jax.default_backend(),
        resumed_from=str(restored.path) if restored is not None else None,
        start_step=step_offset,
        versions=versions(),
    ))
    if logdir is not None:
        # config.json is the run as last started (a curriculum's current stage); an earlier start's config
        # is kept as config.until-STEP.json, STEP being where it handed over.
        top = logdir / checkpoint.CONFIG_NAME
        until = logdir / f"config.until-{step_offset:012d}.json"
        if top.exists() and not until.exists():  # if there is one, it trained to STEP; config.json trained nothing
            top.replace(until)
        top.write_text(json.dumps(run_config, indent=2, sort_keys=True))

    total = planned_env_steps(ppo_cfg)
    reporter = ProgressReporter(total, step_offset, logdir, headline, env_metrics, final_metrics, show_progress,
                                progress_fn, time_limit_s=60.0 * float(ppo_cfg.get("max_minutes", 0.0)))
    last_ckpt: list[Path] = []
    last_params: list[tuple[Callable, Any]] = []  # (make_policy, params) of the last epoch, for a timed stop
    eval_runner: list[evaluation.EpisodeRunner] = []  # built at the first checkpoint: needs make_policy

    def policy_params_fn(current_step: int, make_policy, params) -> None:
        if current_step == 0:
            return
        last_params[:] = [(make_policy, params)]
        if logdir is not None:
            global_step = step_offset + int(current_step)
            ckpt_dir = logdir / checkpoint.CHECKPOINTS_DIR / f"{global_step:012d}"
            if not ckpt_dir.exists():
                last_ckpt.append(checkpoint.save(ckpt_dir, params, dict(run_config, step=global_step)))
        if int(ppo_cfg.num_eval_episodes) > 0:
            if not eval_runner:
                episodes = int(ppo_cfg.num_eval_episodes)
                warp = not env_given and run.env.get("impl") == "warp"
                eval_env = run.make_env(episodes, worlds) if warp and episodes != worlds else env
                eval_runner.append(evaluation.EpisodeRunner(eval_env, episodes, episode_length,
                                                            metric_names=final_metrics, make_policy=make_policy))
            result = eval_runner[0].run(params, seed=int(ppo_cfg.seed) + 1)
            reporter.log_scalars(int(current_step), {f"eval/{k}": v["mean"] for k, v in result.summary().items()})

    restore_params = restored.params if restored is not None else None
    kwargs = dict(
        num_timesteps=int(ppo_cfg.num_timesteps),
        max_devices_per_host=ndev,
        num_envs=int(ppo_cfg.num_envs),
        episode_length=episode_length,
        wrap_env_fn=make_wrap_env_fn(final_metrics, bool(ppo_cfg.get("stagger_episodes", False))),
        learning_rate=float(ppo_cfg.learning_rate),
        entropy_cost=float(ppo_cfg.entropy_cost),
        discounting=float(ppo_cfg.discounting),
        unroll_length=int(ppo_cfg.unroll_length),
        batch_size=int(ppo_cfg.batch_size),
        num_minibatches=int(ppo_cfg.num_minibatches),
        num_updates_per_batch=int(ppo_cfg.num_updates_per_batch),
        num_resets_per_eval=int(ppo_cfg.num_resets_per_eval),
        normalize_observations=bool(ppo_cfg.normalize_observations),
        reward_scaling=float(ppo_cfg.reward_scaling),
        clipping_epsilon=float(ppo_cfg.clipping_epsilon),
        gae_lambda=float(ppo_cfg.gae_lambda),
        max_grad_norm=None if ppo_cfg.max_grad_norm in (None, 0) else float(ppo_cfg.max_grad_norm),
        network_factory=networks.network_factory(**networks.normalised_network_config(ppo_cfg.network.to_dict())),
        seed=int(ppo_cfg.seed),
        num_evals=int(ppo_cfg.num_evals),
        run_evals=False,  # evaluation: our own deterministic episodes (policy_params_fn), final-value metrics
        eval_env=UnusedEvalEnv(),
        num_eval_envs=1,
        log_training_metrics=bool(ppo_cfg.log_training_metrics),
        progress_fn=reporter,
        policy_params_fn=policy_params_fn,
        restore_params=restore_params,
    )
    if float(ppo_cfg.get("desired_kl", 0.0)) > 0:
        kwargs.update(learning_rate_schedule="ADAPTIVE_KL", desired_kl=float(ppo_cfg.desired_kl))
    start = time.time()
    stopped = False
    try:
        make_policy, params, _ = brax_ppo.train(env, **kwargs)
    except TimeLimitReached:
        stopped = True
        make_policy, params = last_params[-1]
    finally:
        reporter.close()
    wall = time.time() - start
    # The others ran the same epochs, which brax reports to process 0 alone (and max_minutes is refused there).
    steps = reporter.last_epoch_step if distributed.is_primary() else planned_env_steps(ppo_cfg)
    steady = None
    if reporter.first_epoch_end is not None and steps > reporter.first_epoch_end[1]:
        t1, s1 = reporter.first_epoch_end
        steady = (steps - s1) / max(reporter.last_epoch_time - t1, 1e-9)
    summary = dict(reporter.last_scalars)
    if logdir is not None:
        (logdir / "train_summary.json").write_text(json.dumps(_jsonable(dict(
            env_steps=steps, total_env_steps=step_offset + steps, wall_clock_s=wall,
            env_steps_per_s=steps / wall if wall > 0 else None,
            env_steps_per_s_after_first_epoch=steady, devices=ndev, processes=jax.process_count(),
            backend=jax.default_backend(),
            warp_naconmax=_warp_buffer(env),  # config.json keeps 0 (sized per batch); this is what ran
            stopped_by_time_limit=stopped, checkpoint=str(last_ckpt[-1]) if last_ckpt else None, last_scalars=summary)), indent=2, sort_keys=True))
    return TrainResult(logdir=logdir, checkpoint=last_ckpt[-1] if last_ckpt else None, make_policy=make_policy,
                       params=params, env_steps=steps, total_env_steps=step_offset + steps, wall_clock_s=wall,
                       env_steps_per_s=steps / wall if wall > 0 else 0.0,
                       env_steps_per_s_after_first_epoch=steady, metrics=summary, stopped_by_time_limit=stopped)


def _warp_buffer(env) -> int | None:
    """MuJoCo Warp's contact buffer (all worlds of one device) the env was built with; None off Warp."""
    if env.config.get("impl") != "warp":
        return None
    return int(env.config.warp_naconmax)


def versions() -> dict[str, str]:
    """The stack a run or benchmark ran on; read from the installed distributions, since mujoco-mjx and
    brax carry no usable __version__."""
    from importlib import metadata

    out = dict(python=platform.python_version())
    for dist in ("jax", "jaxlib", "flax", "optax", "brax", "mujoco", "mujoco-mjx", "warp-lang"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass  # optional (warp-lang): left out
    return out
