"""Resolving a training run's configuration before anything is built: the checks brax would fail on, the env
config from the preset's env section and the overrides, and a resumed checkpoint's agreement with the run.
Every error is a ConfigError with one sentence, which the CLIs print as one line (exit 2)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import jax
import ml_collections

from bitouch_mjx import envs
from bitouch_mjx.ppo import checkpoint, config as ppo_config_lib, networks


class ConfigError(ValueError):
    """Bad user input (sizes, divisibility, unknown task or key): the CLIs print it as one line."""


def check_task(task: str) -> None:
    if task not in envs.task_names():
        raise ConfigError(f"unknown task {task!r}; choose from {', '.join(envs.task_names()) or '(none)'}")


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
    check_task(task)
    env_cfg = ml_collections.ConfigDict(envs.default_config(task).to_dict())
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


def make_env(task: str, overrides: Mapping[str, Any]):
    check_task(task)
    try:
        return envs.make(task, **overrides)
    except (KeyError, ValueError, TypeError) as e:  # e.g. an image_mode the renderer does not know
        raise ConfigError(f"cannot build env {task} with {dict(overrides)}: {e}") from None


def prepare_run(task: str, ppo_cfg: ml_collections.ConfigDict | None = None,
                env_overrides: Mapping[str, Any] | None = None, restore_from: str | Path | None = None,
                env=None):
    """Validate everything that can be checked without building the env; raises ConfigError.

    Returns (ppo config, env overrides for make(), full env config, checkpoint to resume or None).
    With `env` given (already built), env_overrides must be empty and its config is taken as is.
    """
    if env is None:
        check_task(task)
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
