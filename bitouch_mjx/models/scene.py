"""Compose the Bi-Touch scene with MjSpec: one MG400 (with its TacTip) attached twice, the support table,
and the task's objects. Contacts are explicit pairs only, where they matter for the task.

Timestep: every substep per 0.1 s control step costs MJX throughput, so each task uses the largest step
that stays stable with implicitfast. The stiffest elements are the skin spring on a 50 g core (k = 500 N/m:
ω ≈ 100 rad/s) and the arm's stiff position servos (their damping is integrated implicitly). The undamped
k = 500 skins of bi_reorient and bi_lift run at 10 ms (10 substeps; ω·dt ≈ 1, the 2 mm = 1 N press holds);
the heavily damped skins of bi_push and bi_gather (c = 100-120 N s/m) make the stiff skin contact chatter
at 10 ms (the mean force falls 4 % below k·x), so they keep the 5 ms default (20 substeps), although bi_push's
bar steers as well at 10 ms with the object-table contact's time constant at 3 steps
(SceneConfig.object_contact_steps), and at 14.3 ms on the table box (SceneConfig.table_contact).
"""
from __future__ import annotations

import dataclasses
from importlib import resources

import mujoco
import numpy as np

# The MJCF files are package data (pyproject.toml): beside the code in a checkout and in any install.
ASSETS = resources.files("bitouch_mjx") / "assets" / "mjcf"
ARMS = ("arm1", "arm2")
ARM_DRIVES = ("servo", "cartesian")
TABLE_GEOMS = {"plane": "table_surface", "box": "table"}  # SceneConfig.table_contact: the geom objects touch
# The joints (and their servos) that move each arm's flange, per drive.
DRIVE_JOINTS = {"servo": ("j1", "j2", "j3", "j3w", "j4"), "cartesian": ("x", "y", "z", "yaw")}


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """A free rigid object resting on (or above) the table. size: MuJoCo geom half-sizes (m)."""

    name: str
    type: str = "box"  # box | sphere | capsule (MJX has no cylinder-box collision)
    size: tuple = (0.03, 0.03, 0.03)
    pos: tuple = (0.0, 0.0, 0.15)  # world position of the centre (m)
    mass_kg: float = 0.4
    rgba: tuple = (0.95, 0.55, 0.15, 1.0)


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    base_spacing_m: float = 0.70  # paper: arm bases 700 mm apart, facing each other
    table_height_m: float = 0.12  # paper: 120 mm support table between the arms
    table_size_m: tuple = (1.0, 0.5)
    skin_stiffness_npm: float = 500.0  # TacTip core spring, normal and tangential (N/m)
    skin_damping_nspm: float = 0.0  # (N s/m)
    # Rotor inertia reflected at each arm joint: with the servos' kp = 3000 N m/rad it sets their natural
    # frequency (0.2: ~122 rad/s at the wrist). A heavier one rings less at long physics steps (0.6 lets
    # bi_reorient run at 16.7 ms; docs/results.md).
    arm_armature_kgm2: float = 0.2
    tip_friction: float = 0.65  # tip-object
    table_friction: float = 0.065  # object-table
    object_friction: float = 0.3  # object-object
    sim_dt_s: float = 0.005
    # Newton iterations (a cap: MJX stops early once converged, but a batch of worlds runs until its
    # slowest has). 4 left the solver unconverged when a light object is squeezed between the skins and
    # objects were launched at metres per second; 10 keep bi_push, bi_reorient and bi_gather stable under
    # random commands, bi_lift's stiffer friction (impratio 10) takes 20 (layouts.py).
    solver_iterations: int = 10
    solver_ls_iterations: int = 6  # line-search iterations per Newton iteration, also a cap
    # Friction-to-normal impedance ratio. MuJoCo's soft friction creeps under a steady load: at 1, a 50 g
    # box held by two skins 4 mm deep (2.6 N of grip for 0.49 N of weight) slides down 1.4 mm/s.
    impratio: float = 1.0
    # How each TacTip is moved: "servo", the MG400's five servoed joints (the arm's inertia and tracking lag
    # included), or "cartesian", one carriage per arm on servoed x/y/z slides and a yaw hinge in the arm's
    # mounting frame: the same TCP motion (the controller still checks it against the MG400's reach and
    # limits) with 8 instead of 10 arm dofs and no joint chain (2x faster training on the CPU). A
    # mocap-driven mount would drop the arm dofs altogether but cannot carry a gripped object: friction
    # sees a mocap body as at rest (benchmarks/kinematic_drive.py).
    arm_drive: str = "servo"
    # What objects touch on the table: "plane", its surface as a plane (plane-box, the cheapest contact), or
    # "box", the table top itself (box-box). MJX's plane-box contact keeps only the corners within 1 mm of the
    # deepest, so a long box tipped more than that end to end loses the far corners (_add_pairs); box-box clips
    # faces and keeps all four: bi_push steers at 14.3 ms steps with it (docs/results.md).
    table_contact: str = "plane"
    # The object-table and object-object contacts' time constant: MuJoCo's default 20 ms, but never under
    # this many physics steps (2 is MuJoCo's own floor). At 2 the contact bounces at 10 ms steps and MJX's
    # plane-box contact keeps only the corners within 1 mm of the deepest: bi_push's 400 mm bar, tipped 0.2°
    # along its length, settles on the two corners of one end, 4.4 mm deep (8.9 at 14.3 ms), and a push slews
    # it (C MuJoCo holds it flat). 3 mends that (bi_push, bi_gather). The 50 g objects of bi_reorient and
    # bi_lift keep 2: they never sank, and at 3 random squeezes at 14.3 ms threw 7 of 2,048 (docs/results.md).
    object_contact_steps: float = 2.0
    objects: tuple = ()
    fixed_objects: bool = False  # objects welded to the world (tests: pressing into a fixed box)


def arm_base_pose(arm: str, base_spacing_m: float):
    """(position, yaw) of an arm's mounting frame: arm1 at y = -s/2 facing +y, arm2 at +s/2 facing -y."""
    sign = -1.0 if arm == "arm1" else 1.0
    return np.array([0.0, sign * base_spacing_m / 2, 0.0]), -sign * np.pi / 2


def asset_spec(name: str) -> mujoco.MjSpec:
    """One of ASSETS' MJCF files, parsed. Read as text, which works from any install (a zip too): the files
    name no other file (no meshes, no includes); one that did would need importlib.resources.as_file."""
    return mujoco.MjSpec.from_string((ASSETS / name).read_text())


def _tactip_spec(cfg: SceneConfig) -> mujoco.MjSpec:
    tactip = asset_spec("tactip.xml")
    for j in tactip.joints:
        j.stiffness = [cfg.skin_stiffness_npm, 0.0, 0.0]  # linear term only (N/m)
        j.damping = [cfg.skin_damping_nspm, 0.0, 0.0]
    return tactip


def build_spec(cfg: SceneConfig) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.modelname = "bitouch"
    spec.compiler.degree = False
    opt = spec.option
    opt.timestep = cfg.sim_dt_s
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.iterations = cfg.solver_iterations
    opt.ls_iterations = cfg.solver_ls_iterations
    opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    opt.impratio = cfg.impratio
    spec.add_material(name="table", rgba=[0.35, 0.55, 0.85, 1])
    spec.add_material(name="floor", rgba=[0.5, 0.5, 0.5, 1])
    wb = spec.worldbody
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    wb.add_light(pos=[0, 0, 1.5], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.05], material="floor",
                contype=0, conaffinity=0)
    # The table top is a box; objects touch it, or a plane at its surface (table_contact).
    lx, ly = cfg.table_size_m
    h = cfg.table_height_m
    wb.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[lx / 2, ly / 2, 0.01], pos=[0, 0, h - 0.01],
                material="table", contype=0, conaffinity=0)
    wb.add_geom(name="table_surface", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[lx / 2, ly / 2, 0.01],
                pos=[0, 0, h], contype=0, conaffinity=0, group=3, material="table")
    if cfg.arm_drive not in ARM_DRIVES:
        raise ValueError(f"unknown arm_drive {cfg.arm_drive!r}; choose from {', '.join(ARM_DRIVES)}")
    if cfg.table_contact not in TABLE_GEOMS:
        raise ValueError(f"unknown table_contact {cfg.table_contact!r}; choose from {', '.join(TABLE_GEOMS)}")
    if not cfg.object_contact_steps > 0:
        raise ValueError(f"object_contact_steps must be > 0 (physics steps), got {cfg.object_contact_steps}")
    for arm in ARMS:
        pos, yaw = arm_base_pose(arm, cfg.base_spacing_m)
        quat = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        if cfg.arm_drive == "cartesian":
            _add_carriage(spec, arm, pos, quat, cfg)
        else:
            mg400 = asset_spec("mg400.xml")
            for j in mg400.joints:
                j.armature = cfg.arm_armature_kgm2  # the servos' dampratio="1" is resolved against it at compile
            spec.attach(mg400, frame=wb.add_frame(pos=pos, quat=quat), prefix=f"{arm}/")
        spec.attach(_tactip_spec(cfg), site=spec.site(f"{arm}/flange"), prefix=f"{arm}/")
    gtype = {"box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
             "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE}
    for obj in cfg.objects:
        body = wb.add_body(name=obj.name, pos=list(obj.pos))
        if not cfg.fixed_objects:
            body.add_freejoint(name=f"{obj.name}_free")
        body.add_geom(name=f"{obj.name}_geom", type=gtype[obj.type], size=list(obj.size), mass=obj.mass_kg,
                      rgba=list(obj.rgba), contype=0, conaffinity=0)
    _add_pairs(spec, cfg)
    return spec


def _add_carriage(spec: mujoco.MjSpec, arm: str, pos, quat, cfg: SceneConfig):
    """The "cartesian" drive: a carriage in the arm's mounting frame whose joints are the flange pose (x, y, z,
    yaw) that mg400.tcp_to_flange gives, on one body (no chain to traverse), its own weight compensated (it
    would sag 1 mm on its slide). The slides' kp 1e4 N/m on 1 kg + 1 kg armature (+ the TacTip's 0.2 kg): 67
    rad/s, 0.1 mm of give under a 1 N contact. 3e4 N/m, nearer the wrist's 122 rad/s, threw bi_lift's
    squeezed 50 g object at 10 Newton iterations under random commands, 1e5 at once (docs/results.md)."""
    body = spec.worldbody.add_body(name=f"{arm}/carriage", pos=pos, quat=quat, gravcomp=1.0)
    body.add_geom(name=f"{arm}/flange_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.02, 0.008, 0],
                  pos=[0, 0, 0.008], mass=1.0, contype=0, conaffinity=0, group=2, rgba=[0.25, 0.25, 0.28, 1])
    body.add_site(name=f"{arm}/flange", size=[0.005, 0, 0])
    slide, hinge = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE
    for name, jtype, axis, kp, armature in (("x", slide, [1, 0, 0], 1e4, 1.0), ("y", slide, [0, 1, 0], 1e4, 1.0),
                                            ("z", slide, [0, 0, 1], 1e4, 1.0),
                                            ("yaw", hinge, [0, 0, 1], 3000.0, cfg.arm_armature_kgm2)):
        body.add_joint(name=f"{arm}/{name}", type=jtype, axis=axis, armature=armature)
        act = spec.add_actuator(name=f"{arm}/{name}", target=f"{arm}/{name}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, dampratio=1.0)


def _add_pairs(spec: mujoco.MjSpec, cfg: SceneConfig):
    # Pair friction: (slide, slide, torsional, rolling, rolling). Explicit pairs set friction exactly;
    # MuJoCo would otherwise take the larger of the two geoms' frictions.
    def pair(g1, g2, mu, **kw):
        spec.add_pair(geomname1=g1, geomname2=g2, condim=3, friction=[mu, mu, 0.005, 0.0001, 0.0001], **kw)

    cores = [f"{arm}/core_geom" for arm in ARMS]
    objects = [f"{o.name}_geom" for o in cfg.objects]
    # A short contact time constant and hard impedance keep skin-contact penetration well below the spring
    # deflection, so the skin's N/m stiffness is what the object feels.
    skin = dict(solref=[2 * cfg.sim_dt_s, 1.0], solimp=[0.99, 0.999, 0.001, 0.5, 2.0])
    for c in cores:
        for o in objects:
            pair(c, o, cfg.tip_friction, **skin)
    pair(cores[0], cores[1], cfg.tip_friction, **skin)
    rigid = dict(solref=[max(0.02, cfg.object_contact_steps * cfg.sim_dt_s), 1.0])
    if not cfg.fixed_objects:
        for o in objects:
            pair(o, TABLE_GEOMS[cfg.table_contact], cfg.table_friction, **rigid)
    for i, a in enumerate(objects):
        for b in objects[i + 1:]:
            pair(a, b, cfg.object_friction, **rigid)


def build_model(cfg: SceneConfig) -> mujoco.MjModel:
    return build_spec(cfg).compile()


def arm_clearance(model: mujoco.MjModel, data: mujoco.MjData, distmax: float = 0.2) -> float:
    """Smallest distance (m) between any geom of arm1 and any geom of arm2 (negative: they overlap).

    Arm links take no part in physics contacts for speed; this check is how arm-arm collision is caught.
    """
    ids = {arm: [g for g in range(model.ngeom) if model.geom(g).name.startswith(f"{arm}/")] for arm in ARMS}
    fromto = np.zeros(6)
    best = distmax
    for g1 in ids["arm1"]:
        for g2 in ids["arm2"]:
            best = min(best, mujoco.mj_geomDistance(model, data, g1, g2, distmax, fromto))
    return best


def scene_camera(lookat=(0.0, 0.0, 0.15), distance=0.85, azimuth=150.0, elevation=-32.0):
    """MuJoCo's free camera on both arms and the table, as the images and videos show the scene."""
    cam = mujoco.MjvCamera()
    cam.lookat[:] = lookat
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    return cam
