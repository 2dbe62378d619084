"""Training driver: brax's PPO (the whole loop jitted) around a Bi-Touch task, with logging and checkpoints.

    result = train("bi_reorient", ppo_config=config.ppo_config("bi_reorient"), logdir="runs/x")

What it adds to `brax.training.agents.ppo.train`:
- the environment from the registry (`envs.make`) or passed in, with its tactile key renamed so that brax
  never normalises the images (networks.agent_observation), and a per-episode metrics wrapper that logs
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
import math
import platform
import time
from pathlib import Path
from typing import Any, Callable, Mapping

from bitouch_mjx.ppo import compat  # noqa: F401  (installs the jax shim before brax's PPO runs)

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from brax.envs.base import Env, State, Wrapper
from brax.training.agents.ppo import train as brax_ppo

from bitouch_mjx import envs
from bitouch_mjx.envs.wrappers import wrap_for_training
from bitouch_mjx.ppo import checkpoint, config as ppo_config_lib, distributed, evaluation, networks
from bitouch_mjx.ppo.progress import ProgressFn, ProgressReporter, TimeLimitReached


class ConfigError(ValueError):
    """Bad user input (sizes, divisibility, unknown task or key): the CLIs print it as one line."""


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


# --- environment wrappers ---------------------------------------------------------------------------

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


def eval_metric_names(env) -> tuple[str, ...]:
    """The metrics of the task's paper table row: env.eval_metrics, else every metric of the env."""
    names = env.eval_metrics
    if names:
        return tuple(names)
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    return tuple(state.metrics.keys())


def headline_metric(env) -> str | None:
    name = env.headline_metric
    if name:
        return name
    names = eval_metric_names(env)
    return names[0] if names else None


def make_wrap_env_fn(final_metrics: tuple[str, ...], stagger_episodes: bool = False):
    """A brax `wrap_env_fn`: agent obs names, then the envs' training wrappers (vmap, episode bookkeeping
    with final metrics, auto-reset onto a freshly sampled episode, optionally staggered episode starts)."""

    def wrap(env, episode_length: int = 1000, action_repeat: int = 1, randomization_fn=None):
        return wrap_for_training(AgentObservationWrapper(env), episode_length, action_repeat, randomization_fn,
                                 final_metrics, stagger_episodes)

    return wrap


# --- configuration checks ---------------------------------------------------------------------------

def devices_to_use(cfg: ml_collections.ConfigDict) -> int:
    n = jax.local_device_count()
    if int(cfg.max_devices) > 0:
        n = min(n, int(cfg.max_devices))
    return n


def check_config(cfg: ml_collections.ConfigDict) -> None:
    """Raise ConfigError, with one clear sentence, for settings brax would reject or crash on."""
    for key in ("num_envs", "num_timesteps", "unroll_length", "batch_size", "num_minibatches",
                "num_updates_per_batch", "num_evals"):
        if int(cfg[key]) <= 0:
            raise ConfigError(f"{key.replace('_', '-')} must be positive, got {cfg[key]}")
    if (int(cfg.num_eval_episodes) < 0 or int(cfg.max_devices) < 0 or int(cfg.num_resets_per_eval) < 0
            or float(cfg.get("max_minutes", 0.0)) < 0):
        raise ConfigError("num-eval-episodes, max-devices, num-resets-per-eval and max-minutes must not be negative")
    ndev = devices_to_use(cfg) * jax.process_count()  # brax splits envs and batches over every process's devices
    devices = (f"{ndev} local devices" if jax.process_count() == 1
               else f"{ndev} devices of {jax.process_count()} processes")
    if cfg.num_envs % ndev:
        raise ConfigError(f"num-envs {cfg.num_envs} is not divisible by the {devices} "
                          f"({jax.default_backend()}); use a multiple of {ndev}")
    if (cfg.batch_size * cfg.num_minibatches) % cfg.num_envs:
        hint = (f" (e.g. --set num_minibatches={cfg.num_envs // cfg.batch_size})"
                if cfg.num_envs % cfg.batch_size == 0 else "")
        raise ConfigError(f"batch_size x num_minibatches = {cfg.batch_size * cfg.num_minibatches} must be a "
                          f"multiple of num-envs {cfg.num_envs}{hint}")
    if cfg.batch_size % ndev:
        raise ConfigError(f"batch_size {cfg.batch_size} is not divisible by the {devices}")
    if jax.process_count() > 1 and float(cfg.get("max_minutes", 0.0)) > 0:
        # brax reports progress to process 0 alone: the others would wait for it in the next epoch forever.
        raise ConfigError("max-minutes would stop process 0 alone; it cannot be used with several processes")
    for key in ("learning_rate", "discounting", "gae_lambda", "clipping_epsilon"):
        if not float(cfg[key]) > 0:
            raise ConfigError(f"{key} must be positive, got {cfg[key]}")
    if not float(cfg.get("desired_kl", 0.0)) >= 0:
        raise ConfigError(f"desired_kl must not be negative (0: a fixed learning rate), got {cfg.desired_kl}")


def planned_env_steps(cfg: ml_collections.ConfigDict) -> int:
    """The env steps brax will actually run (it rounds num_timesteps up to whole training steps)."""
    per_training_step = cfg.batch_size * cfg.unroll_length * cfg.num_minibatches
    epochs = max(cfg.num_evals - 1, 1)
    resets = max(cfg.num_resets_per_eval, 1)
    per_epoch = math.ceil(cfg.num_timesteps / (epochs * per_training_step * resets))
    return per_epoch * per_training_step * resets * epochs


def build_env_config(task: str, ppo_cfg: ml_collections.ConfigDict,
                     env_overrides: Mapping[str, Any] | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(overrides to pass to make(), full env config) from the preset's env section plus `env_overrides`.

    Unknown keys raise ConfigError. Dotted keys (reward_config.scales.x) are applied to the default config
    and passed to make() as their top-level section.
    """
    try:
        env_cfg = envs.default_config(task)
    except KeyError:
        raise ConfigError(f"unknown task {task!r}; choose from {', '.join(envs.task_names()) or '(none)'}")
    env_cfg = ml_collections.ConfigDict(env_cfg.to_dict())
    merged = {**ppo_cfg.env.to_dict(), **dict(env_overrides or {})}
    touched: list[str] = []
    for key, value in merged.items():
        if not ppo_config_lib.has_path(env_cfg, key):
            raise ConfigError(f"unknown env config key {key!r} for task {task}")
        if isinstance(value, str) and not isinstance(ppo_config_lib.get_path(env_cfg, key), str):
            try:
                ppo_config_lib.set_by_path(env_cfg, key, value)
            except ValueError as e:
                raise ConfigError(f"bad value for env key {key}: {e}") from None
        else:
            *parents, leaf = key.split(".")
            node = ppo_config_lib.get_path(env_cfg, ".".join(parents)) if parents else env_cfg
            try:  # a section's mapping sets the keys it names: an old run's reward_config keeps newer scales
                envs.update_config(node, {leaf: value}, ".".join([task, *parents]))
            except KeyError as e:
                raise ConfigError(f"unknown env config key: {e.args[0]}") from None
            except TypeError as e:
                raise ConfigError(f"bad value for env key {key}: {e}") from None
        touched.append(key.split(".")[0])
    overrides = {}
    for top in dict.fromkeys(touched):
        value = env_cfg[top]
        overrides[top] = value.to_dict() if isinstance(value, ml_collections.ConfigDict) else value
    for key in ("image_size", "episode_length"):
        if key in env_cfg and isinstance(env_cfg[key], int) and env_cfg[key] <= 0:
            raise ConfigError(f"{key.replace('_', '-')} must be positive, got {env_cfg[key]}")
    return overrides, env_cfg.to_dict()


def warp_contacts_for(overrides: Mapping[str, Any], from_worlds: int, to_worlds: int) -> dict[str, Any]:
    """The overrides with warp_naconmax sized for a batch of `to_worlds` worlds (unchanged unless
    impl=warp): MuJoCo Warp keeps one contact buffer for all worlds of a batch. A warp_naconmax given for
    `from_worlds` worlds keeps its contacts per world (an evaluation over more episodes than the training
    batch had worlds would otherwise drop contacts); 0 means warp_contacts_per_world per world."""
    out = dict(overrides)
    if out.get("impl") != "warp":
        return out
    if int(out.get("warp_naconmax", 0)) > 0:
        per_world = -(-int(out["warp_naconmax"]) // max(int(from_worlds), 1))
        return dict(out, warp_naconmax=per_world * max(int(to_worlds), 1))
    return envs.warp_sized(out, to_worlds)


def _make_env(task: str, overrides: Mapping[str, Any]):
    if task not in envs.task_names():
        raise ConfigError(f"unknown task {task!r}; choose from {', '.join(envs.task_names()) or '(none)'}")
    try:
        return envs.make(task, **overrides)
    except (KeyError, ValueError, TypeError) as e:  # e.g. an image_mode the renderer does not know
        raise ConfigError(f"cannot build env {task} with {dict(overrides)}: {e}") from None


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.generic,)):
        return x.item()
    return x


# --- the driver -------------------------------------------------------------------------------------

def prepare_run(task: str, ppo_cfg: ml_collections.ConfigDict | None = None,
                env_overrides: Mapping[str, Any] | None = None, restore_from: str | Path | None = None,
                env=None):
    """Validate everything that can be checked without building the env; raises ConfigError.

    Returns (ppo config, env overrides for make(), full env config, checkpoint to resume or None).
    With `env` given (already built), env_overrides must be empty and its config is taken as is.
    """
    if env is None and task not in envs.task_names():
        raise ConfigError(f"unknown task {task!r}; choose from {', '.join(envs.task_names()) or '(none)'}")
    ppo_cfg = ppo_cfg if ppo_cfg is not None else ppo_config_lib.ppo_config(task)
    check_config(ppo_cfg)
    restored = None
    if restore_from is not None:
        try:
            restored = checkpoint.load(restore_from)
        except checkpoint.CheckpointError as e:
            raise ConfigError(str(e)) from None
        if restored.config.get("task") != task:
            raise ConfigError(f"checkpoint {restored.path} is for task {restored.config.get('task')!r}, not {task!r}")
        if networks.normalised_network_config(restored.config["network"]) != networks.normalised_network_config(
                ppo_cfg.network.to_dict()):
            raise ConfigError(f"the network config differs from that of checkpoint {restored.path}; "
                              "resume with the checkpoint's network settings")
        if bool(restored.config["normalize_observations"]) != bool(ppo_cfg.normalize_observations):
            raise ConfigError("normalize_observations differs from the checkpoint's")
    if env is not None:
        if env_overrides:
            raise ConfigError("env_overrides cannot be applied to an env object that is passed in")
        return ppo_cfg, {}, env.config.to_dict(), restored
    overrides, env_config = build_env_config(task, ppo_cfg, env_overrides)
    return ppo_cfg, overrides, env_config, restored


def train(task: str,
          ppo_config: ml_collections.ConfigDict | None = None,
          env_overrides: Mapping[str, Any] | None = None,
          logdir: str | Path | None = None,
          progress_fn: ProgressFn | None = None,
          *,
          env=None,
          restore_from: str | Path | None = None,
          show_progress: bool = True) -> TrainResult:
    """Train `task` with brax PPO.

    ppo_config: a config.ppo_config(...) (default: the task's 'cpu' preset). env_overrides: env config keys
    (dotted for nested ones) on top of the preset's `env` section. logdir: where config.json, tensorboard
    events and checkpoints go (None: nothing is written). progress_fn(step, scalars): called with every
    batch of scalars logged. env: an environment object to use instead of envs.make(task, ...).
    restore_from: a checkpoint or run dir to start from (params and normalizer; steps continue from it).
    """
    ppo_cfg, overrides, env_config, restored = prepare_run(task, ppo_config, env_overrides, restore_from, env)
    if not distributed.is_primary():  # brax logs and calls back on process 0 alone: the others write nothing
        logdir, progress_fn, show_progress = None, None, False
    env_given = env is not None
    ndev = devices_to_use(ppo_cfg)
    worlds = int(ppo_cfg.num_envs) // (ndev * jax.process_count())  # per device
    if not env_given:
        env = _make_env(task, warp_contacts_for(overrides, worlds, worlds))
    final_metrics = eval_metric_names(env)
    reset_shape = jax.eval_shape(env.reset, jax.random.PRNGKey(0))  # tracing an MJX reset takes seconds: once
    env_metrics = tuple(reset_shape.metrics.keys()) + (NONFINITE_METRIC,)
    headline = headline_metric(env)
    episode_length = int(env.config.episode_length)
    if episode_length <= 0:
        raise ConfigError("the env config has no positive episode_length")

    logdir = Path(logdir) if logdir is not None else None
    if logdir is not None:
        try:
            checkpoint.check_logdir(logdir, restored.step if restored is not None else None)
        except checkpoint.CheckpointError as e:
            raise ConfigError(str(e)) from None
        logdir.mkdir(parents=True, exist_ok=True)

    step_offset = restored.step if restored is not None else 0
    obs_shapes = reset_shape.obs
    observation_size = networks.agent_observation_size({k: v.shape for k, v in obs_shapes.items()})
    run_config = _jsonable(dict(
        task=task,
        ppo=ppo_cfg.to_dict(),
        network=networks.normalised_network_config(ppo_cfg.network.to_dict()),
        env_overrides=overrides,
        env_config=env_config,
        observation_size={k: list(v) for k, v in observation_size.items()},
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
                eval_overrides = warp_contacts_for(overrides, worlds, episodes)
                eval_env = env if env_given or eval_overrides == overrides else _make_env(task, eval_overrides)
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
