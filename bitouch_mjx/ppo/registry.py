"""Where the trainer finds environments: `bitouch_mjx.envs` plus anything registered here.

The real tasks come from `bitouch_mjx.envs.make / TASKS / default_config`. Tests (and experiments) add
their own with `register(name, make_fn, default_config_fn)`; a registered name shadows a real one.
"""
from __future__ import annotations

from typing import Any, Callable

import ml_collections

_EXTRA: dict[str, tuple[Callable[..., Any], Callable[[], ml_collections.ConfigDict]]] = {}


def register(name: str, make_fn: Callable[..., Any],
             default_config_fn: Callable[[], ml_collections.ConfigDict]) -> None:
    """Add a task: make_fn(**config_overrides) -> env, default_config_fn() -> ConfigDict."""
    _EXTRA[name] = (make_fn, default_config_fn)


def _project_envs():
    try:
        from bitouch_mjx import envs
    except ImportError:  # pragma: no cover - the package is always there, its content may not be
        return None
    return envs if hasattr(envs, "make") else None


def task_names() -> tuple[str, ...]:
    envs = _project_envs()
    names = tuple(getattr(envs, "TASKS", ())) if envs is not None else ()
    return names + tuple(n for n in _EXTRA if n not in names)


def default_config(name: str) -> ml_collections.ConfigDict:
    if name in _EXTRA:
        return _EXTRA[name][1]()
    envs = _project_envs()
    if envs is None or name not in task_names():
        raise KeyError(name)
    return envs.default_config(name)


def make(name: str, *, worlds: int | None = None, **config_overrides):
    """The env `name` with these config keys; `worlds`: the batch it will run (vmapped resets), which sizes
    MuJoCo Warp's contact buffer when impl=warp leaves warp_naconmax 0 (see warp_sized)."""
    if worlds is not None:
        config_overrides = warp_sized(config_overrides, worlds)
    if name in _EXTRA:
        return _EXTRA[name][0](**config_overrides)
    envs = _project_envs()
    if envs is None or name not in task_names():
        raise KeyError(name)
    return envs.make(name, **config_overrides)


def warp_sized(overrides: dict[str, Any], worlds: int) -> dict[str, Any]:
    """The overrides with warp_naconmax = warp_contacts_per_world x `worlds` if impl=warp leaves it 0
    (MuJoCo Warp keeps one contact buffer for all worlds of a batch); otherwise unchanged. The env
    rejects a non-positive contacts-per-world or a negative warp_naconmax."""
    out = dict(overrides)
    if out.get("impl") == "warp" and int(out.get("warp_naconmax", 0) or 0) == 0:
        from bitouch_mjx.envs import base

        per_world = int(out.get("warp_contacts_per_world", base.WARP_CONTACTS_PER_WORLD))
        out["warp_naconmax"] = max(per_world, 0) * max(int(worlds), 1)
    return out
