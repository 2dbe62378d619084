"""Closed-form ray / primitive intersections in the geom's own frame, written for XLA fusion.

Every function takes a ray origin `o` and direction `d` as 3-tuples of arrays that broadcast against each
other (the origin is one point per geom, the direction one vector per pixel), and returns the interval
(t_in, t_out) of ray parameters inside the solid; an empty interval has t_in > t_out (miss: +inf, −inf).
Only elementwise jnp ops are used, no gathers and no control flow, so that a whole image batch compiles
to one elementwise kernel. Conventions follow MuJoCo: box half-sizes; sphere radius; capsule and
cylinder radius and half-length along local z; ellipsoid semi-axes; a plane is the half-space z ≤ 0.
"""
from __future__ import annotations

import jax.numpy as jnp
import mujoco
import numpy as np

_TINY = 1e-12  # stands in for a zero direction component, so 1/d stays finite (no 0·inf = NaN)


def _reciprocal(x):
    return 1.0 / jnp.where(jnp.abs(x) > _TINY, x, _TINY)


def _quadratic_interval(a, b, c):
    """Roots of a·t² + 2b·t + c ≤ 0 for a > 0, as (t_in, t_out); empty when the discriminant is < 0."""
    disc = b * b - a * c
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    inv_a = _reciprocal(a)
    hit = disc >= 0
    return jnp.where(hit, (-b - root) * inv_a, jnp.inf), jnp.where(hit, (-b + root) * inv_a, -jnp.inf)


def ray_sphere(o, d, radius):
    ox, oy, oz = o
    dx, dy, dz = d
    return _quadratic_interval(dx * dx + dy * dy + dz * dz, ox * dx + oy * dy + oz * dz,
                               ox * ox + oy * oy + oz * oz - radius * radius)


def ray_ellipsoid(o, d, semi_axes):
    # Scaling space by 1/semi_axes maps the ellipsoid onto the unit sphere and leaves t unchanged.
    o = tuple(oi / si for oi, si in zip(o, semi_axes))
    d = tuple(di / si for di, si in zip(d, semi_axes))
    return ray_sphere(o, d, 1.0)


def _slab(o, d, half):
    """Interval of |o + t·d| ≤ half along one axis."""
    inv = _reciprocal(d)
    t1 = (-half - o) * inv
    t2 = (half - o) * inv
    return jnp.minimum(t1, t2), jnp.maximum(t1, t2)


def ray_box(o, d, half_sizes):
    """Slab test: the intersection of the three axis slabs."""
    t_in, t_out = -jnp.inf, jnp.inf
    for ok, dk, hk in zip(o, d, half_sizes):
        lo, hi = _slab(ok, dk, hk)
        t_in, t_out = jnp.maximum(t_in, lo), jnp.minimum(t_out, hi)
    return t_in, t_out


def _infinite_cylinder(o, d, radius):
    ox, oy, _ = o
    dx, dy, _ = d
    a = dx * dx + dy * dy
    c = ox * ox + oy * oy - radius * radius
    t_in, t_out = _quadratic_interval(a, ox * dx + oy * dy, c)
    # A ray parallel to the axis is inside everywhere or nowhere.
    parallel = a <= _TINY * _TINY
    return (jnp.where(parallel, jnp.where(c <= 0, -jnp.inf, jnp.inf), t_in),
            jnp.where(parallel, jnp.where(c <= 0, jnp.inf, -jnp.inf), t_out))


def ray_cylinder(o, d, radius, half_length):
    t_in, t_out = _infinite_cylinder(o, d, radius)
    lo, hi = _slab(o[2], d[2], half_length)
    return jnp.maximum(t_in, lo), jnp.minimum(t_out, hi)


def ray_capsule(o, d, radius, half_length):
    """A capsule is convex, so its interval is the hull of the intervals of its cylinder and two caps."""
    t_in, t_out = ray_cylinder(o, d, radius, half_length)
    # An empty cylinder interval must not stretch the hull: make it the neutral (+inf, −inf).
    empty = t_in > t_out
    t_in, t_out = jnp.where(empty, jnp.inf, t_in), jnp.where(empty, -jnp.inf, t_out)
    for end in (-half_length, half_length):
        s_in, s_out = ray_sphere((o[0], o[1], o[2] - end), d, radius)
        t_in, t_out = jnp.minimum(t_in, s_in), jnp.maximum(t_out, s_out)
    return t_in, t_out


def ray_plane(o, d):
    """Half-space z ≤ 0 (MuJoCo planes collide as infinite half-spaces, whatever their visual size)."""
    t0 = -o[2] * _reciprocal(d[2])
    down = d[2] < 0
    return jnp.where(down, t0, -jnp.inf), jnp.where(down, jnp.inf, t0)


def ray_geom(geom_type: int, o, d, size):
    """Dispatch on a static MuJoCo geom type; `size` is the geom's 3 MuJoCo size values."""
    g = mujoco.mjtGeom
    if geom_type == g.mjGEOM_PLANE:
        return ray_plane(o, d)
    if geom_type == g.mjGEOM_SPHERE:
        return ray_sphere(o, d, size[0])
    if geom_type == g.mjGEOM_CAPSULE:
        return ray_capsule(o, d, size[0], size[1])
    if geom_type == g.mjGEOM_ELLIPSOID:
        return ray_ellipsoid(o, d, size)
    if geom_type == g.mjGEOM_CYLINDER:
        return ray_cylinder(o, d, size[0], size[1])
    if geom_type == g.mjGEOM_BOX:
        return ray_box(o, d, size)
    raise NotImplementedError(f"tactile ray casting does not support geom type {mujoco.mjtGeom(geom_type)}")


SUPPORTED_GEOM_TYPES = tuple(int(t) for t in (
    mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE,
    mujoco.mjtGeom.mjGEOM_ELLIPSOID, mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX))


def entry_depth(t_in, t_out, t_min):
    """Where the ray first enters the solid beyond t_min (the dome base plane), +inf when it does not.

    Clipping the entry at t_min guards t > 0 (the camera sits behind the dome base, inside the sensor
    housing: a solid reaching there, or one around the camera, is treated as filling the dome from its
    base on) and keeps the indentation continuous instead of dropping to zero for absurd penetrations.
    """
    hit = (t_out > t_min) & (t_in <= t_out)
    return jnp.where(hit, jnp.maximum(t_in, t_min), jnp.inf)


def nearest_entry(geom_types, rel_rot, rel_pos, geom_size, dir_y, dir_z, t_min):
    """Camera depth of the nearest object surface along each sensor-frame ray (1, dir_y, dir_z).

    geom_types: static tuple of G MuJoCo geom types. rel_rot (..., G, 3, 3): rotation taking sensor-frame
    vectors into each geom's frame; rel_pos (..., G, 3): camera position in each geom's frame;
    geom_size (..., G, 3). dir_y, dir_z: the rays, broadcastable to a ray shape of `ndim` dims.
    Returns (..., *ray_shape): +inf where no object is hit beyond t_min.
    """
    ray_ndim = max(np.ndim(dir_y), np.ndim(dir_z))
    tail = (Ellipsis,) + (None,) * ray_ndim  # turn per-geom scalars into (..., 1, ..., 1)
    t_hit = jnp.inf
    for g, geom_type in enumerate(geom_types):
        m = rel_rot[..., g, :, :]
        # The sensor-frame direction (1, dir_y, dir_z) rotated into the geom frame: three FMAs per axis.
        d = tuple(m[..., k, 0][tail] + m[..., k, 1][tail] * dir_y + m[..., k, 2][tail] * dir_z
                  for k in range(3))
        o = tuple(rel_pos[..., g, k][tail] for k in range(3))
        size = tuple(geom_size[..., g, k][tail] for k in range(3))
        t_in, t_out = ray_geom(geom_type, o, d, size)
        t_hit = jnp.minimum(t_hit, entry_depth(t_in, t_out, t_min))
    return t_hit
