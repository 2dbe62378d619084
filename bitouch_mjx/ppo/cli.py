"""What the command-line tools share: one-line errors with exit code 2, `--set key=value` handling, and a
persistent compilation cache."""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
from pathlib import Path
from typing import Any, Iterable

import ml_collections

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: printed as one line on stderr, exit code 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse, except that an error is one line on stderr (no usage block) and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse's signature
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def use_compilation_cache() -> Path | None:
    """Keep XLA's compiled programs between runs, since MJX compiles for minutes on a CPU. The cache lives in
    $XDG_CACHE_HOME/bitouch_mjx/jax (~/.cache/...) unless JAX_COMPILATION_CACHE_DIR names another place
    (empty: no cache) or this process has set one already. Returns the directory in use."""
    import jax

    if "JAX_COMPILATION_CACHE_DIR" not in os.environ and not jax.config.jax_compilation_cache_dir:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        jax.config.update("jax_compilation_cache_dir", str(base / "bitouch_mjx" / "jax"))
    path = jax.config.jax_compilation_cache_dir
    return Path(path) if path else None


def fail(prog: str, message: str) -> int:
    message = " ".join(str(message).split())  # exactly one line
    print(f"{prog}: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def positive_int(text: str) -> int:
    try:
        value = int(float(text)) if "e" in text.lower() else int(text)
    except (ValueError, OverflowError):  # int(float("1e400")) overflows
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be positive and finite, got {text}")
    return value


def non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must not be negative, got {text}")
    return value


def key_value(text: str) -> tuple[str, str]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key, value


@contextlib.contextmanager
def quiet_stdout():
    """Swallow stdout while importing mujoco.mjx (it prints 'Failed to import warp' without warp)."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def split_settings(settings: Iterable[tuple[str, str]], ppo_cfg: ml_collections.ConfigDict,
                   env_default: ml_collections.ConfigDict) -> dict[str, str]:
    """Apply `--set` pairs: PPO keys (or 'ppo.KEY') in place on ppo_cfg; env keys (or 'env.KEY') are
    returned as {key: raw string} for the env. Raises UsageError for unknown keys and bad values."""
    from bitouch_mjx.ppo import config as ppo_config_lib

    env_settings: dict[str, str] = {}
    for key, raw in settings:
        target = None
        if key.startswith("ppo."):
            key, target = key[4:], "ppo"
        elif key.startswith("env."):
            key, target = key[4:], "env"
        elif ppo_config_lib.has_path(ppo_cfg, key) and key != "env" and not key.startswith("env."):
            target = "ppo"
        elif ppo_config_lib.has_path(env_default, key):
            target = "env"
        if target == "ppo":
            try:
                ppo_config_lib.set_by_path(ppo_cfg, key, raw)
            except KeyError:
                raise UsageError(f"unknown PPO config key {key!r}") from None
            except (ValueError, TypeError) as e:
                raise UsageError(f"bad value for {key}: {e}") from None
        elif target == "env":
            if not ppo_config_lib.has_path(env_default, key):
                raise UsageError(f"unknown env config key {key!r}")
            env_settings[key] = raw
        else:
            raise UsageError(f"unknown config key {key!r} (not a PPO or env config key)")
    return env_settings


def env_overrides(task: str, settings: Iterable[tuple[str, str]], base: dict[str, Any] | None = None) -> dict[str, Any]:
    """`--set` pairs for the env (KEY or env.KEY, dotted for nested sections) on top of `base`, typed by the
    task's defaults and resolved as train resolves them: the overrides to pass to make(). Raises UsageError
    or driver.ConfigError for an unknown key or a bad value."""
    from bitouch_mjx.ppo import config as ppo_config_lib, driver, registry

    env_default = registry.default_config(task)
    overrides = dict(base or {})
    for key, raw in settings:
        key = key[4:] if key.startswith("env.") else key
        if not ppo_config_lib.has_path(env_default, key):
            raise UsageError(f"unknown env config key {key!r}")
        overrides.update(coerce_env_settings({key: raw}, env_default))
    overrides, _ = driver.build_env_config(task, ml_collections.ConfigDict(dict(env={})), overrides)
    return overrides


def coerce_env_settings(env_settings: dict[str, Any], env_default: ml_collections.ConfigDict) -> dict[str, Any]:
    """Raw strings → typed values, by the type of the env default's field."""
    from bitouch_mjx.ppo import config as ppo_config_lib

    out = {}
    for key, raw in env_settings.items():
        current = ppo_config_lib.get_path(env_default, key)
        if not isinstance(raw, str):
            out[key] = raw
            continue
        try:
            out[key] = ppo_config_lib.parse_value(raw, current)
        except ValueError as e:
            raise UsageError(f"bad value for env key {key}: {e}") from None
    return out
