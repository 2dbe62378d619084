"""What the command-line tools share: one-line errors with exit code 2, `--set key=value` pairs (resolved by
ppo/resolve.py; `--set help` lists the keys; a misspelt key gets the nearest ones), output paths checked before
any work, and a persistent compilation cache."""
from __future__ import annotations

import argparse
import contextlib
import difflib
import io
import os
import sys
from pathlib import Path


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


def settings_help(ppo_cfg, env_cfg) -> str:
    """The keys `--set` accepts, with their current values, PPO's first (if given) then the env's."""
    lines = []
    for title, cfg in (("PPO config keys (or ppo.KEY)", ppo_cfg), ("env config keys (or env.KEY)", env_cfg)):
        if cfg is None:
            continue
        lines.append(f"{title}:")
        flat = cfg.to_dict()
        for key in config_keys(cfg):
            if cfg is ppo_cfg and key.split(".")[0] == "env":
                continue  # the preset's env section: set those keys by their env names
            value = flat
            for part in key.split("."):
                value = value[part]
            lines.append(f"  {key} = {value!r}")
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
