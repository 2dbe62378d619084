"""The four Bi-Touch tasks as batched MJX environments, and the one registry of tasks.

    env = envs.make("bi_reorient", image_size=64)        # a task with config keys replaced
    envs.register("my_task", MyEnv, my_default_config)   # an experiment's (or a test's) own task

`TASKS` are the paper's four; `task_names()` adds whatever was registered (a registered name shadows a
task of the same name). Every command finds its task here.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import ml_collections
import numpy as np
from ml_collections.config_flags import config_path

from bitouch_mjx.envs import base, bi_gather, bi_lift, bi_push, bi_reorient

_TASK_MODULES = {"bi_push": bi_push, "bi_reorient": bi_reorient, "bi_gather": bi_gather, "bi_lift": bi_lift}
TASKS = tuple(_TASK_MODULES)
# name -> (make_fn(config) -> env, default_config_fn() -> ConfigDict); the four tasks and any registered.
_REGISTRY: dict[str, tuple[Callable[[ml_collections.ConfigDict], Any], Callable[[], ml_collections.ConfigDict]]] = {
    "bi_push": (bi_push.BiPush, bi_push.default_config),
    "bi_reorient": (bi_reorient.BiReorient, bi_reorient.default_config),
    "bi_gather": (bi_gather.BiGather, bi_gather.default_config),
    "bi_lift": (bi_lift.BiLift, bi_lift.default_config),
}


def register(name: str, make_fn: Callable[[ml_collections.ConfigDict], Any],
             default_config_fn: Callable[[], ml_collections.ConfigDict]) -> None:
    """Add a task: make_fn(config) -> env (a class taking its config, as the tasks'), default_config_fn() ->
    ConfigDict."""
    _REGISTRY[name] = (make_fn, default_config_fn)


def task_names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def _entry(name: str):
    if name not in _REGISTRY:
        raise KeyError(f"unknown task {name!r}; choose from {', '.join(task_names())}")
    return _REGISTRY[name]


def default_config(name: str) -> ml_collections.ConfigDict:
    return _entry(name)[1]()


def former_defaults(name: str) -> dict:
    """{dotted config key: the default it had before it became the paper's (or the original's)}: the value a
    saved run's config that lacks the key trained with (see ppo/checkpoint.run_env_overrides)."""
    if name not in _TASK_MODULES:
        return {}
    # Every task: the sensor geometry rendered before the sensor types (tactile/config.py: 'legacy').
    return {"tactip": "legacy", **_TASK_MODULES[name].FORMER_DEFAULTS}


# Env config keys renamed to say their unit: old name -> (new name, the old value in the new unit). A saved
# run's config is read through it (ppo/checkpoint.read_config); --set with an old name is told the new one.
RENAMED_KEYS = {"sim_dt": ("sim_dt_s", float), "ctrl_dt": ("ctrl_dt_s", float),
                "max_yaw_rate_dps": ("max_yaw_rate_radps", lambda dps: float(np.deg2rad(dps)))}


def renamed(config: Mapping) -> dict:
    """A saved env config (or its overrides) with today's key names and units."""
    out = {}
    for key, value in config.items():
        new, convert = RENAMED_KEYS.get(key, (key, None))
        out[new] = convert(value) if convert is not None else value
    return out


def flatten(overrides: Mapping, cfg: ml_collections.ConfigDict) -> dict[str, Any]:
    """{dotted key: value}: a mapping given for a section of `cfg` names the keys it sets, the rest keep theirs."""
    out = {}
    for key, value in overrides.items():
        section = cfg.get(key) if isinstance(cfg, ml_collections.ConfigDict) else None
        if isinstance(value, Mapping) and isinstance(section, ml_collections.ConfigDict):
            out.update({f"{key}.{k}": v for k, v in flatten(value, section).items()})
        else:
            out[key] = value
    return out


def has_key(cfg: ml_collections.ConfigDict, key: str) -> bool:
    """Whether `cfg` has the dotted `key`."""
    try:
        config_path.get_value(key, cfg)
    except (KeyError, AttributeError):
        return False
    return True


def update_config(cfg: ml_collections.ConfigDict, overrides: Mapping, where: str) -> None:
    """`overrides` set on `cfg` by ml_collections (dotted keys, or a dict for a section: see flatten), with its
    type checks (TypeError); KeyError for a key `cfg` lacks."""
    flat = flatten(overrides, cfg)
    for key in flat:
        if not has_key(cfg, key):
            raise KeyError(f"{where} has no config key {key!r}")
    cfg.update_from_flattened_dict(flat)


def make(name: str, config: ml_collections.ConfigDict | None = None, *, worlds: int | None = None, **overrides):
    """Build a task env; `overrides` replace config keys, and a dict for a section (e.g.
    `randomise=dict(tip_friction=(0.8, 1.2))`) replaces only the keys it names. Unknown keys and unknown
    tasks are a KeyError. `worlds`: the batch it will run (vmapped resets), which sizes MuJoCo Warp's
    contact buffer when impl=warp leaves warp_naconmax 0 (see warp_sized)."""
    make_fn, default_fn = _entry(name)
    cfg = default_fn() if config is None else config.copy_and_resolve_references()
    update_config(cfg, overrides, name)
    if worlds is not None and cfg.get("impl") == "warp":
        cfg.warp_naconmax = warp_sized(cfg, worlds)["warp_naconmax"]
    return make_fn(cfg)


def warp_sized(overrides: Mapping[str, Any], worlds: int) -> dict[str, Any]:
    """The overrides with warp_naconmax = warp_contacts_per_world x `worlds` if impl=warp leaves it 0
    (MuJoCo Warp keeps one contact buffer for all worlds of a batch); otherwise unchanged. The env
    rejects a non-positive contacts-per-world or a negative warp_naconmax."""
    out = dict(overrides)
    if out.get("impl") == "warp" and int(out.get("warp_naconmax", 0) or 0) == 0:
        per_world = int(out.get("warp_contacts_per_world", base.WARP_CONTACTS_PER_WORLD))
        out["warp_naconmax"] = max(per_world, 0) * max(int(worlds), 1)
    return out
