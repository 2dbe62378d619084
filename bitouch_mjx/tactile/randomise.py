"""Optional sim-to-real image randomisation: sub-pixel shift, blur, gain and noise, per image.

Shift and blur are linear maps along each image axis, so both are folded into one (S × S) matrix per
axis and applied as M_row @ image @ M_colᵀ: matrix products instead of per-pixel gathers, and it works
unchanged under vmap. Pixels shifted in from outside the image are 0.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from bitouch_mjx.tactile.config import TactileConfig


def _axis_operator(shift_px, blur_sigma_px, size: int):
    """(..., S, S) matrix that shifts content by shift_px (bilinear) and then blurs it."""
    i = jnp.arange(size, dtype=jnp.float32)
    offset = i[:, None] - i[None, :]  # output index − input index
    # Output pixel i reads the input at i − shift: a tent (bilinear) kernel.
    shift = jnp.maximum(0.0, 1.0 - jnp.abs(offset - shift_px[..., None, None]))
    var = jnp.maximum(blur_sigma_px, 1e-3)[..., None, None] ** 2  # σ → 0 gives the identity
    blur = jnp.exp(-0.5 * offset**2 / var)
    blur = blur / jnp.sum(blur, axis=-1, keepdims=True)
    return blur @ shift


def randomise(images, rng, cfg: TactileConfig):
    """Apply the config's randomisation to images (..., S, S), independently per image."""
    batch, size = images.shape[:-2], images.shape[-1]
    k_shift, k_blur, k_gain, k_noise = jax.random.split(rng, 4)
    if cfg.shift_px > 0 or cfg.blur_px > 0:
        shift = jax.random.uniform(k_shift, batch + (2,), minval=-cfg.shift_px, maxval=cfg.shift_px)
        sigma = jax.random.uniform(k_blur, batch, maxval=cfg.blur_px)
        rows = _axis_operator(shift[..., 0], sigma, size)
        cols = _axis_operator(shift[..., 1], sigma, size)
        images = rows @ images @ jnp.swapaxes(cols, -1, -2)
    if cfg.gain > 0:
        gain = jax.random.uniform(k_gain, batch, minval=1 - cfg.gain, maxval=1 + cfg.gain)
        images = images * gain[..., None, None]
    if cfg.noise > 0:
        images = images + cfg.noise * jax.random.normal(k_noise, images.shape)
    upper = jnp.inf if cfg.image_mode == "indentation" else 1.0
    return jnp.clip(images, 0.0, upper)
