"""The four Bi-Touch tasks as batched MJX environments. `make(name, **overrides)` is the door."""
from __future__ import annotations

import importlib

import ml_collections

TASKS = ("bi_push", "bi_reorient", "bi_gather", "bi_lift")
_CLASSES = {"bi_push": "BiPush", "bi_reorient": "BiReorient", "bi_gather": "BiGather", "bi_lift": "BiLift"}


def _module(name: str):
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose from {', '.join(TASKS)}")
    return importlib.import_module(f"bitouch_mjx.envs.{name}")


def default_config(name: str) -> ml_collections.ConfigDict:
    return _module(name).default_config()


def make(name: str, config: ml_collections.ConfigDict | None = None, **overrides):
    """Build a task env; `overrides` replace config keys (unknown keys are an error)."""
    cfg = default_config(name) if config is None else config.copy_and_resolve_references()
    for key, value in overrides.items():
        if key not in cfg:
            raise KeyError(f"{name} has no config key {key!r}")
        cfg[key] = value
    return getattr(_module(name), _CLASSES[name])(cfg)
