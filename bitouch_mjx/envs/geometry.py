"""Small geometric helpers shared by the task rewards."""
from __future__ import annotations

import jax.numpy as jnp


def cosine_distance(a, b):
    """S(a, b) = 1 - cos(a - b), the paper's angle distance (0 when aligned, 2 when opposite)."""
    return 1.0 - jnp.cos(a - b)


def wrap_angle(a):
    """Angle wrapped to (-π, π]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2 * jnp.pi)


def nearest_face_angle(yaw, reference, faces: int = 4):
    """The object's face-normal angle closest to `reference`, for a body symmetric under 2π/faces turns."""
    period = 2 * jnp.pi / faces
    d = yaw - reference
    return reference + (d - period * jnp.round(d / period))


def rotate2d(v, angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def mean_angle(angles):
    """The circular mean of angles (rad) along the last axis."""
    return jnp.arctan2(jnp.sin(angles).sum(-1), jnp.cos(angles).sum(-1))


def unit(angle):
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)


def distance_progress(goal, p_prev, p_now):
    """Metres moved towards `goal` between two steps (negative when moving away)."""
    return jnp.linalg.norm(goal - p_prev, axis=-1) - jnp.linalg.norm(goal - p_now, axis=-1)


def tip_targets(th_obj):
    """Sensor yaw that is normal to each end face of an object held between the two sensors (bi_reorient,
    bi_lift): arm1 (at -y) looks along +y at rest, arm2 along -y.
    The paper writes (-1)^i (π/2 + θ) in its own angle convention; here both point into the object."""
    return jnp.stack([th_obj + jnp.pi / 2, th_obj - jnp.pi / 2])


def contact_points(p_obj, th_obj, length, indentation):
    """Desired contact points either side of the object: on its end faces, pressed in by `indentation`."""
    half = length / 2 - indentation
    axis = unit(th_obj + jnp.pi / 2)  # the object's long axis (its local y)
    return jnp.stack([p_obj - half * axis, p_obj + half * axis])
