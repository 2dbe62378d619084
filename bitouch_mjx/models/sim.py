"""Advance MJX physics by one control step (the servo set-points held for n substeps)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

# Matmul precision of the physics. On H100 JAX's default runs float32 matmuls as TF32 (10-bit mantissa),
# with which bi_lift's squeezed object was thrown out of the grip (5 % of worlds under zero action, most
# training episodes); "highest" is true float32. The policy network keeps the default
# (benchmarks/physics_precision.py compares the two).
PRECISION = "highest"


def physics_steps(mjx_model: mjx.Model, data: mjx.Data, ctrl, n_substeps: int, force_substeps: int | None = None
                  ) -> mjx.Data:
    """`n_substeps` MJX steps with `ctrl` held. data.xfrc_applied acts for the first `force_substeps` of
    them (None: all) and is zero afterwards. One loop either way: a second loop for the unforced substeps
    would put a second copy of mjx.step into the compiled program."""
    with jax.default_matmul_precision(PRECISION):
        data = data.replace(ctrl=ctrl)
        if force_substeps is None or force_substeps >= n_substeps:
            return jax.lax.fori_loop(0, n_substeps, lambda _, d: mjx.step(mjx_model, d), data)
        xfrc = data.xfrc_applied

        def substep(i, d):
            d = d.replace(xfrc_applied=jnp.where(i < force_substeps, xfrc, jnp.zeros_like(xfrc)))
            return mjx.step(mjx_model, d)

        data = jax.lax.fori_loop(0, n_substeps, substep, data)
        return data.replace(xfrc_applied=jnp.zeros_like(xfrc))
