"""Advance MJX physics by one control step (the servo set-points held for n substeps)."""
from __future__ import annotations

import jax
from mujoco import mjx


def physics_steps(mjx_model: mjx.Model, data: mjx.Data, ctrl, n_substeps: int) -> mjx.Data:
    data = data.replace(ctrl=ctrl)
    return jax.lax.fori_loop(0, n_substeps, lambda _, d: mjx.step(mjx_model, d), data)
