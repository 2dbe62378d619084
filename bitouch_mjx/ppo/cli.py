"""What the command-line tools share: one-line errors with exit code 2, `--set key=value` handling (`--set help`
lists the keys; a misspelt key gets the nearest ones), output paths checked before any work, and a persistent
compilation cache."""
from __future__ import annotations

import argparse
import contextlib
import difflib
import io
import os
import sys
from pathlib import Path
from typing import Any, Iterable

import ml_collections

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: printed as one line on stderr, exit code 2."""


class SettingsHelp(UsageError):
    """`--set help`: the message lists the settable keys. A CLI prints it to stdout and exits 0; one that does
    not catch it still ends with one line and exit 2, as for any UsageError."""


HELP_KEY = "help"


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
    if text.strip() == HELP_KEY:
        return HELP_KEY, ""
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
        if key == HELP_KEY:
            raise SettingsHelp(settings_help(ppo_cfg, env_default))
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
                raise UsageError(f"unknown PPO config key {key!r}{nearest_keys(key, ppo_cfg)}") from None
            except (ValueError, TypeError) as e:
                raise UsageError(f"bad value for {key}: {e}") from None
        elif target == "env":
            if not ppo_config_lib.has_path(env_default, key):
                raise UsageError(f"unknown env config key {key!r}{nearest_keys(key, env_default)}")
            env_settings[key] = raw
        else:
            raise UsageError(f"unknown config key {key!r} (not a PPO or env config key)"
                             f"{nearest_keys(key, ppo_cfg, env_default)}; --set help lists them")
    return env_settings


def env_overrides(task: str, settings: Iterable[tuple[str, str]], base: dict[str, Any] | None = None) -> dict[str, Any]:
    """`--set` pairs for the env (KEY or env.KEY, dotted for nested sections) on top of `base`, typed by the
    task's defaults and resolved as train resolves them: the overrides to pass to make(). Raises UsageError
    or resolve.ConfigError for an unknown key or a bad value."""
    from bitouch_mjx import envs
    from bitouch_mjx.ppo import config as ppo_config_lib, resolve

    env_default = envs.default_config(task)
    overrides = dict(base or {})
    for key, raw in settings:
        if key == HELP_KEY:
            raise SettingsHelp(settings_help(None, env_default))
        key = key[4:] if key.startswith("env.") else key
        if not ppo_config_lib.has_path(env_default, key):
            raise UsageError(f"unknown env config key {key!r}{nearest_keys(key, env_default)}; --set help lists them")
        overrides.update(coerce_env_settings({key: raw}, env_default))
    overrides, _ = resolve.build_env_config(task, ml_collections.ConfigDict(dict(env={})), overrides)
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


def config_keys(cfg) -> list[str]:
    """Every settable (leaf) key of a ConfigDict or dict, dotted for nested sections."""
    out: list[str] = []
    for name in cfg.keys():
        value = cfg[name]
        if isinstance(value, (ml_collections.ConfigDict, dict)) and len(value):
            out.extend(f"{name}.{sub}" for sub in config_keys(value))
        else:
            out.append(str(name))
    return out


def nearest_keys(key: str, *configs) -> str:
    """'; did you mean A or B?' for the keys of `configs` closest to a misspelt one ('' if none is close).
    A key is compared whole and by its last part, so 'lerning_rate' finds 'learning_rate' and
    'scales.progres' finds 'reward_config.scales.progress'."""
    keys = sorted({k for cfg in configs if cfg is not None for k in config_keys(cfg)})
    found = difflib.get_close_matches(key, keys, n=3, cutoff=0.75)
    if not found:
        leaf = key.rsplit(".", 1)[-1]
        by_leaf: dict[str, list[str]] = {}
        for k in keys:
            by_leaf.setdefault(k.rsplit(".", 1)[-1], []).append(k)
        for near in difflib.get_close_matches(leaf, list(by_leaf), n=3, cutoff=0.75):
            found.extend(by_leaf[near])
    return f"; did you mean {' or '.join(found[:3])}?" if found else ""


def settings_help(ppo_cfg, env_default) -> str:
    """The keys `--set` accepts, with their current values, PPO's first (if given) then the env's."""
    from bitouch_mjx.ppo import config as ppo_config_lib

    lines = []
    for title, cfg in (("PPO config keys (or ppo.KEY)", ppo_cfg), ("env config keys (or env.KEY)", env_default)):
        if cfg is None:
            continue
        lines.append(f"{title}:")
        for key in config_keys(cfg):
            if title.startswith("PPO") and (key == "env" or key.startswith("env.")):
                continue  # the preset's env section: set those keys by their env names
            lines.append(f"  {key} = {ppo_config_lib.get_path(cfg, key)!r}" if ppo_config_lib.has_path(cfg, key)
                         else f"  {key}")
    return "\n".join(lines)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".gif", ".mkv", ".mov", ".avi")


def check_output_path(path: str | Path, what: str, suffixes: tuple[str, ...] | None = None,
                      create_parents: bool = False) -> Path:
    """Refuse, before any work is done, an output path that cannot be written: a directory, a name whose
    extension no writer here knows, a parent that is a file, a missing parent (unless `create_parents`,
    when the nearest existing ancestor must be a directory), or a directory without write permission.
    Raises UsageError with one line naming `what` (e.g. '--out')."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{what} {path} is a directory; give a file name")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise UsageError(f"{what} {path}: unknown extension {path.suffix or '(none)'!r}; use one of {', '.join(suffixes)}")
    parent = path.parent
    ancestor = parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if ancestor.exists() and not ancestor.is_dir():
        raise UsageError(f"{what} {path}: {ancestor} is a file, not a directory")
    if not parent.exists() and not create_parents:
        raise UsageError(f"{what} {path}: no such directory {parent}")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise UsageError(f"{what} {path}: cannot write in {ancestor} (permission denied)")
    if path.exists() and not os.access(path, os.W_OK):
        raise UsageError(f"{what} {path}: the file exists and is not writable")
    return path
