"""One resolution of a command's configuration, before anything is built or written:
(task, preset, flags and --set, checkpoint) -> the PPO config and the env's whole config, both locked.

    run = resolve("bi_push", "cpu", [("learning_rate", "1e-3"), ("tip_friction", 0.7)])
    env = run.make_env(worlds=32)     # envs.make(run.task, run.env, ...)

Besides: the checks brax would fail on, and a resumed checkpoint's agreement with the run. Every error is a
ConfigError with one sentence, which the CLIs print as one line (exit 2).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Iterable, Mapping

import jax
import ml_collections
from ml_collections.config_flags import config_path

from bitouch_mjx import envs
from bitouch_mjx.ppo import checkpoint as ckpt_lib, config as ppo_config_lib, networks
from bitouch_mjx.ppo.cli import HELP_KEY, SettingsHelp, nearest_keys, settings_help


class ConfigError(ValueError):
    """Bad user input (sizes, divisibility, unknown task or key): the CLIs print it as one line."""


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


@dataclasses.dataclass
class Resolved:
    """A command's configuration, resolved once."""

    task: str
    ppo: ml_collections.ConfigDict  # locked
    env: ml_collections.ConfigDict  # the env's whole config, locked
    env_overrides: dict[str, Any]  # the top-level env keys set by the preset, a checkpoint or the settings
    checkpoint: Path | None = None  # the checkpoint resumed or evaluated
    saved: dict[str, Any] | None = None  # its config.json

    def load_checkpoint(self) -> ckpt_lib.Checkpoint:
        """The checkpoint's parameters and networks (its config as read here)."""
        try:
            return ckpt_lib.load(self.checkpoint, config=self.saved)
        except ckpt_lib.CheckpointError as e:
            raise ConfigError(str(e)) from None

    def make_env(self, worlds: int | None = None, trained_worlds: int | None = None):
        """The env for a batch of `worlds` (sizes MuJoCo Warp's contact buffer, see warp_contacts_for)."""
        sized = {}
        if worlds is not None and self.env.get("impl") == "warp":
            sized = dict(warp_naconmax=warp_contacts_for(self.env, trained_worlds or worlds, worlds)["warp_naconmax"])
        try:
            return envs.make(self.task, self.env, **sized)
        except (KeyError, ValueError, TypeError) as e:  # e.g. an image_mode the renderer does not know
            raise ConfigError(f"cannot build env {self.task} with {self.env_overrides}: {e}") from None


def resolve(task: str | None = None, preset: str | None = None, settings: Iterable[tuple[str, Any]] = (), *,
            ppo: ml_collections.ConfigDict | None = None, env: Mapping[str, Any] | None = None,
            checkpoint: str | Path | None = None, resume: bool = False,
            nominal: bool = False, env_only: bool = False) -> Resolved:
    """The run's PPO and env configs. Raises ConfigError, or cli.SettingsHelp for the key `help`.

    task: a registered task (default: the checkpoint's). preset: a PPO preset (default 'cpu'; a resumed run
    keeps its own PPO config unless one is named); ppo: a PPO config to start from instead. The env starts
    from the task's defaults, then the preset's env section (or a checkpoint's env overrides, less its
    randomisation if `nominal`), then `env`, then `settings`: (KEY, value) pairs for PPO or env keys (dotted
    into sections; 'ppo.KEY' or 'env.KEY' where a name is both), a string
    parsed as its field's type; `env_only` (evaluate, bench, scripts): env keys alone, and no preset's env
    section unless `preset` names one. `resume`: continue the checkpoint's training (its network must match, and
    bi_gather's curriculum goes on where it stopped).
    """
    restored, saved = _read(checkpoint) if checkpoint is not None else (None, None)
    task = task or (saved["task"] if saved else None)
    if saved is not None and saved["task"] != task:
        raise ConfigError(f"checkpoint {restored} is for task {saved['task']!r}, not {task!r}")
    try:
        env_cfg = envs.default_config(task)
    except KeyError:
        raise ConfigError(f"unknown task {task!r}; choose from {', '.join(envs.task_names()) or '(none)'}") from None
    if ppo is not None:
        ppo = ppo.copy_and_resolve_references()
    elif resume and preset is None:  # keys added since the checkpoint was written take their defaults
        ppo = ml_collections.ConfigDict({**ppo_config_lib.ppo_config(task).to_dict(), **saved["ppo"]})
    else:
        ppo = ppo_config_lib.ppo_config(task, preset or "cpu")
    base = {} if env_only and preset is None else ppo.env.to_dict()
    if saved is not None:  # the run's env (its overrides include its preset's env section)
        base = ckpt_lib.run_env_overrides(saved, env_cfg)
        if nominal:
            base.pop("randomise", None)
        if resume:
            base = _continue_curriculum(base, saved)
        with ppo.unlocked():
            ppo.env = {}
    ppo.lock()
    env_cfg.lock()
    touched = []
    env_items = [(f"env.{k}", v) for k, v in envs.flatten({**base, **dict(env or {})}, env_cfg).items()]
    for key, value in [*env_items, *settings]:
        if key == HELP_KEY:
            raise SettingsHelp(settings_help(None if env_only else ppo, env_cfg))
        cfg, key = _target(key, ppo, env_cfg, env_only)
        _assign(cfg, key, value, "env" if cfg is env_cfg else "PPO")
        if cfg is env_cfg:
            touched.append(key.split(".")[0])
    if not env_only:
        check_config(ppo)
    for key in ("image_size", "episode_length"):
        if isinstance(env_cfg.get(key), int) and env_cfg[key] <= 0:
            raise ConfigError(f"{key.replace('_', '-')} must be positive, got {env_cfg[key]}")
    if resume:
        _check_resumable(restored, saved, ppo)
    overrides = {k: env_cfg[k].to_dict() if isinstance(env_cfg[k], ml_collections.ConfigDict) else env_cfg[k]
                 for k in dict.fromkeys(touched)}
    return Resolved(task, ppo, env_cfg, overrides, restored, saved)


def _target(key: str, ppo: ml_collections.ConfigDict, env_cfg: ml_collections.ConfigDict, env_only: bool):
    """(the config a settings key belongs to, the key without its 'ppo.' or 'env.' prefix)."""
    if key.startswith("env."):
        return env_cfg, key[4:]
    if key.startswith("ppo.") and not env_only:
        return ppo, key[4:]
    if not env_only and envs.has_key(ppo, key) and key.split(".")[0] != "env":
        return ppo, key
    if envs.has_key(env_cfg, key):
        return env_cfg, key
    old = envs.RENAMED_KEYS.get(key)
    if old is not None:
        raise ConfigError(f"env config key {key!r} is now {old[0]!r}; --set {old[0]}=...")
    what, near = ("env config key", nearest_keys(key, env_cfg)) if env_only else (
        "config key", nearest_keys(key, ppo, env_cfg))
    raise ConfigError(f"unknown {what} {key!r}{near}; --set help lists them")


def _assign(cfg: ml_collections.ConfigDict, key: str, value: Any, what: str) -> None:
    """cfg[key] = value through ml_collections (its type checks), a string parsed as the field's type."""
    try:
        current = config_path.get_value(key, cfg)
    except (KeyError, AttributeError):
        raise ConfigError(f"unknown {what} config key {key!r}{nearest_keys(key, cfg)}") from None
    given = value
    try:
        if isinstance(value, str) and not isinstance(current, str):
            value = ppo_config_lib.parse_value(value, current)
        cfg.update_from_flattened_dict({key: value})
    except (TypeError, ValueError) as e:
        why = str(e) if isinstance(e, ValueError) else f"expected {type(current).__name__}, got {given!r}"
        raise ConfigError(f"bad value for {key}: {why}") from None


def _read(path) -> tuple[Path, dict]:
    """(a checkpoint's dir, its config): the checkpoint itself or a run dir's latest."""
    try:
        ckpt_dir = ckpt_lib.resolve(path)
        return ckpt_dir, ckpt_lib.read_config(ckpt_dir, ckpt_lib.RUN_KEYS)
    except ckpt_lib.CheckpointError as e:
        raise ConfigError(str(e)) from None


def _check_resumable(restored: Path, saved: dict, ppo: ml_collections.ConfigDict) -> None:
    if networks.normalised_network_config(saved["network"]) != networks.normalised_network_config(
            ppo.network.to_dict()):
        raise ConfigError(f"the network config differs from that of checkpoint {restored}; "
                          "resume with the checkpoint's network settings")
    if bool(saved["normalize_observations"]) != bool(ppo.normalize_observations):
        raise ConfigError("normalize_observations differs from the checkpoint's")


def _continue_curriculum(env_overrides: dict, saved: dict) -> dict:
    """A resumed run's env overrides, with bi_gather's one-run curriculum taken on from where it stopped."""
    first = int(env_overrides.get("gum_objects_episodes", 0))
    if first <= 0:
        return env_overrides
    from bitouch_mjx.envs import bi_gather

    trained = int(saved.get("step", 0)) - ckpt_lib.start_step(saved)
    left = bi_gather.objects_episodes_left(first, trained, int(saved["ppo"]["num_envs"]),
                                           int(saved["env_config"]["episode_length"]))
    return {**env_overrides, "gum_objects_episodes": left}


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
