"""Per-pixel image formulas from the hit depths: indentation and the Tactile Gym depth image.

All inputs are camera depths along the optical axis (ray parameter t with dir_x = 1); t_skin is ≥ the
dome base depth everywhere (camera.skin_depth), t_hit is +inf where nothing is hit. Elementwise only.
"""
from __future__ import annotations

import jax.numpy as jnp


def axial_indentation(t_hit, t_skin):
    """How far (m, measured along the optical axis) the object surface lies inside the undeformed skin."""
    return jnp.maximum(t_skin - t_hit, 0.0)


def indentation_mm(t_hit, t_skin, ray_length):
    """Indentation in mm measured along each pixel's ray (ray_length = |dir| of that pixel)."""
    return axial_indentation(t_hit, t_skin) * ray_length * 1000.0


def depth_buffer(z, near_m: float, far_m: float):
    """OpenGL depth-buffer value of camera depth z: (1/near − 1/z) / (1/near − 1/far)."""
    return (1.0 / near_m - 1.0 / z) / (1.0 / near_m - 1.0 / far_m)


def depth_image(t_hit, t_skin, near_m: float, far_m: float, full_scale: float, zero_below: float):
    """The original's tactile image: clip(|depth − undeformed depth| / full_scale, 0, 1), small ones zeroed.

    The depth-buffer difference is Δz / (z_obj · z_skin) / (1/near − 1/far) with z_obj = z_skin − Δz:
    exactly 0 where there is no indentation (no inf − inf where nothing is hit). The zero_below test is
    multiplied out so that the one division has one use: XLA will not fuse an expensive op into two
    consumers, and a second use splits the image into two kernels with an image-sized intermediate.
    """
    dz = axial_indentation(t_hit, t_skin)
    denom = (t_skin - dz) * t_skin * (1.0 / near_m - 1.0 / far_m)  # diff = dz / denom, denom > 0
    return jnp.where(dz >= zero_below * denom, jnp.minimum(dz / (denom * full_scale), 1.0), 0.0)
