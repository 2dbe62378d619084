"""Per-task layout of the two arms: scene options, TCP rest poses and workspace boxes, control speeds.

World frame (docs/architecture.md): arm1 at y = -s/2 facing +y, arm2 at +s/2 facing -y, table top at
z = table_height_m. Poses are (x, y, z, yaw) of each TCP, yaw = direction of the sensor axis.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from bitouch_mjx.models.controller import ControlConfig
from bitouch_mjx.models.scene import SceneConfig

DEG = np.pi / 180.0
TABLE_M = 0.12


@dataclasses.dataclass(frozen=True)
class Layout:
    scene: SceneConfig
    control: ControlConfig
    rest_tcp: tuple  # ((x, y, z, yaw) arm1, (...) arm2), world frame
    task_origin: tuple = (0.0, 0.0)  # world (x, y) of the task frame's origin on the table


def _mirror(p):
    """arm2's pose from arm1's by the half-turn about the world z axis that swaps the two arms."""
    x, y, z, yaw = p
    return (-x, -y, z, yaw + np.pi)  # unwrapped, in the same branch as arm2's workspace box


def _box(lo1, hi1):
    """Workspace boxes for both arms from arm1's box, arm2's mirrored through the world z axis."""
    lo2 = (-hi1[0], -hi1[1], lo1[2], lo1[3] + np.pi)
    hi2 = (-lo1[0], -lo1[1], hi1[2], hi1[3] + np.pi)
    # Yaw of arm2 is kept in the branch around its rest yaw (±π), so its box may exceed π.
    return (tuple(lo1), lo2), (tuple(hi1), hi2)


def bi_push() -> Layout:
    # Both sensors point along +x at the back face of a 0.40 m bar lying across the arms' line; the goal
    # path runs along +x. Original: bases at y = ±0.40, skin k = 50 N/m, c = 120 N s/m. The task frame
    # sits 50 mm ahead of the bases' line so that the paper's path x ∈ [-280, 50] mm is within reach.
    z = TABLE_M + 0.03
    lo1, hi1 = (-0.28, -0.20, z, -30 * DEG), (0.12, -0.06, z, 30 * DEG)
    lo2, hi2 = (-0.28, 0.06, z, -30 * DEG), (0.12, 0.20, z, 30 * DEG)
    return Layout(
        SceneConfig(base_spacing_m=0.80, skin_stiffness_npm=50.0, skin_damping_nspm=120.0,
                    object_contact_steps=3.0),
        ControlConfig(max_speed_mps=0.010, max_yaw_rate_radps=5 * DEG, action_axes=("x", "rz"),
                      workspace_low=(lo1, lo2), workspace_high=(hi1, hi2)),
        ((-0.26, -0.12, z, 0.0), (-0.26, 0.12, z, 0.0)), task_origin=(0.05, 0.0))


def bi_reorient() -> Layout:
    # The sensors face each other across an object at the centre; rotating the object about z swings the
    # TCPs around it (up to ±90° plus margin).
    z = TABLE_M + 0.05
    lo, hi = _box((-0.20, -0.12, z, -20 * DEG), (0.20, 0.04, z, 200 * DEG))
    rest1 = (0.0, -0.10, z, 90 * DEG)
    return Layout(
        # The paper's "more elastic" skin. Undamped, it stays stable (and 2 mm = 1 N) at 10 ms steps,
        # which halves the physics cost; the damped skins of push and gather chatter there and keep 5 ms
        # (scene.py).
        SceneConfig(skin_stiffness_npm=500.0, skin_damping_nspm=0.0, sim_dt_s=0.01),
        ControlConfig(max_speed_mps=0.005, max_yaw_rate_radps=10 * DEG, action_axes=("x", "y", "rz"),
                      workspace_low=lo, workspace_high=hi),
        (rest1, _mirror(rest1)))


def bi_gather() -> Layout:
    # Two cubes start apart along x; arm1's sensor points +x behind cube 1 (x < 0), arm2's points -x
    # behind cube 2, and each pushes its cube toward the other. The yaw range stops short of the J4 = ±180°
    # seam, which these far-reaching poses otherwise cross. The paper's action (Sec. III-C): each arm's
    # sideways speed and turn; the original adds a forward speed of 0.8 x the maximum, 4 mm/s, by itself
    # (docs/reference.md §4). The env's `action` option swaps in forward speed and turn instead.
    z = TABLE_M + 0.04
    lo, hi = _box((-0.24, -0.14, z, -30 * DEG), (0.24, 0.02, z, 30 * DEG))
    rest1 = (-0.20, -0.05, z, 0.0)
    return Layout(
        SceneConfig(skin_stiffness_npm=45.0, skin_damping_nspm=100.0, object_contact_steps=3.0),
        ControlConfig(max_speed_mps=0.005, max_yaw_rate_radps=10 * DEG, action_axes=("y", "rz"), x_offset=0.8,
                      workspace_low=lo, workspace_high=hi),
        (rest1, _mirror(rest1)))


def bi_lift() -> Layout:
    # The sensors squeeze an object from either side and rise at a constant 5 mm/s, 190 mm at most: the
    # top goal is 180 mm up, and a grip closed from a gap takes hold a few mm above the object's centre
    # (at a 180 mm ceiling half of a CPU policy's episodes ended 2-3 mm short of the top goal's band).
    # 190 mm is within the MG400's joint limits over the whole y range (J3 >= -25° caps it near y = -0.01).
    z = TABLE_M + 0.025
    lo, hi = _box((-0.02, -0.09, z, 90 * DEG), (0.02, -0.01, z + 0.19, 90 * DEG))
    rest1 = (0.0, -0.08, z, 90 * DEG)
    return Layout(
        # The object hangs from friction alone for 36 s: at impratio 1 it creeps 1.4 mm/s down the skins and
        # falls out of the grip after 60-70 mm whatever the squeeze; at 10 it creeps 0.1 mm/s. At impratio 10
        # MJX's Newton solve of the squeeze needs more than 10 iterations now and then: capped at 10, random
        # commands threw the object faster than 0.5 m/s in 19 of 256 worlds within 60 steps; at 20 in none,
        # for 2 % of the CPU env rate (docs/results.md).
        SceneConfig(skin_stiffness_npm=500.0, skin_damping_nspm=0.0, sim_dt_s=0.01, impratio=10.0,
                    solver_iterations=20),
        ControlConfig(max_speed_mps=0.005, max_yaw_rate_radps=10 * DEG, action_axes=("x",),
                      constant_velocity_mps=(0.0, 0.0, 0.005), workspace_low=lo, workspace_high=hi),
        (rest1, _mirror(rest1)))


LAYOUTS = {"bi_push": bi_push, "bi_reorient": bi_reorient, "bi_gather": bi_gather, "bi_lift": bi_lift}
