"""Acceptance tests of issue 2: the MJCF scene, MG400 kinematics, the TCP velocity controller and the
TacTip's compliant core.

Every expectation below is computed by hand from docs/reference.md §2–4 (link lengths, joint limits, speeds,
spring constants) or from plain geometry, never copied from the code's own output. MJX compiles are slow on
CPU, so the one MJX rollout (bi_reorient, 4 scenarios batched with vmap, 50 control steps × 20 substeps)
is compiled once in a module-scoped fixture and shared by the NaN, velocity and workspace-clamp tests; the
other tasks' 1000-step runs and the force tests use CPU MuJoCo on the same models.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from bitouch_mjx.models import controller, layouts, mg400, scene, sim

DEG = np.pi / 180.0
TABLE_Z = 0.12  # paper: 120 mm support table
N_CTRL = 50  # control steps per rollout (5 s at 10 Hz)
N_SUB = 20  # physics substeps per control step here: 50 control steps give the 1000 physics steps
LAYOUT_NAMES = sorted(layouts.LAYOUTS)


# --------------------------------------------------------------------------------------------------
# helpers


def representative_objects(name: str, layout: layouts.Layout) -> tuple:
    """One task-like object set per layout, placed from the layout's rest TCPs (docs/reference.md §4 sizes)."""
    (x1, y1, z1, _), _ = layout.rest_tcp
    if name == "bi_push":
        # 0.06 x 0.40 x 0.06 m bar lying across the arms' line, 1 mm ahead of both skin apexes (+x).
        return (scene.ObjectSpec("bar", size=(0.03, 0.20, 0.03), pos=(x1 + 0.031, 0.0, TABLE_Z + 0.03),
                                 mass_kg=0.6),)
    if name == "bi_gather":
        # Two 0.06 x 0.06 x 0.10 m cubes, each 1 mm ahead of its sensor (arm1 points +x, arm2 -x).
        return (scene.ObjectSpec("cube1", size=(0.03, 0.03, 0.05), pos=(x1 + 0.031, y1, TABLE_Z + 0.05)),
                scene.ObjectSpec("cube2", size=(0.03, 0.03, 0.05), pos=(-x1 - 0.031, -y1, TABLE_Z + 0.05)))
    if name == "bi_lift":
        # A 50 g object squeezed between the two apexes (0.5 mm into each skin), resting on the table.
        half = abs(y1) + 0.0005
        return (scene.ObjectSpec("obj", size=(0.025, half, 0.025), pos=(0.0, 0.0, TABLE_Z + 0.025),
                                 mass_kg=0.05),)
    if name == "bi_reorient":
        # A 50 g block squeezed 1 mm into each skin from either side.
        half = abs(y1) - 0.001
        return (scene.ObjectSpec("obj", size=(0.03, half, 0.05), pos=(0.0, 0.0, TABLE_Z + 0.05),
                                 mass_kg=0.05),)
    raise KeyError(name)


def task_scene(name: str) -> tuple[layouts.Layout, scene.SceneConfig]:
    layout = layouts.LAYOUTS[name]()
    return layout, dataclasses.replace(layout.scene, objects=representative_objects(name, layout))


def rotz(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def joint_qpos(model, name):
    return model.jnt_qposadr[model.joint(name).id]


def rest_data(model, ctl, targets):
    """MjData with both arms placed (and their servos aimed) at TCP targets (2, 4)."""
    data = mujoco.MjData(model)
    t = jnp.asarray(targets, jnp.float32)
    data.qpos[:] = np.asarray(ctl.qpos_for(jnp.asarray(data.qpos), t))
    data.ctrl[:] = np.asarray(ctl.servo_targets(t))
    mujoco.mj_forward(model, data)
    return data


def random_dobot_q(rng, n):
    """Dobot joint angles sampled uniformly in the independent ranges (docs/reference.md §2)."""
    lo = np.array([-160.0, -25.0, -25.0, -180.0]) * DEG
    hi = np.array([160.0, 85.0, 105.0, 180.0]) * DEG
    return rng.uniform(lo, hi, size=(n, 4))


# --------------------------------------------------------------------------------------------------
# 1. models compile (MuJoCo and MJX), carry the right physical parameters


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_scene_compiles_in_mujoco_and_mjx(name):
    layout, cfg = task_scene(name)
    model = scene.build_model(cfg)
    n_obj = len(cfg.objects)
    # Two 5-joint arms, each with a 3-slide core, plus 7 qpos / 6 dof per free object.
    assert model.nu == 10
    assert model.nq == 2 * (5 + 3) + 7 * n_obj
    assert model.nv == 2 * (5 + 3) + 6 * n_obj
    assert model.nmat >= 1  # mjx.ray needs at least one material (docs/reference.md §8)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # Contacts only through explicit pairs: cores x objects, core x core, objects x table, objects x objects.
    assert model.npair == 2 * n_obj + 1 + n_obj + n_obj * (n_obj - 1) // 2
    names = lambda g: model.geom(g).name  # noqa: E731
    for p in range(model.npair):
        pair = {names(model.pair_geom1[p]), names(model.pair_geom2[p])}
        mu = model.pair_friction[p, 0]
        if pair & {"arm1/core_geom", "arm2/core_geom"}:
            assert mu == pytest.approx(0.65)  # tip-object (docs/reference.md §3)
        elif pair & {"table_surface", "table"}:
            assert mu == pytest.approx(0.065)  # object-table
    mx = mjx.put_model(model)
    assert mx.nq == model.nq and mx.nu == model.nu


def test_physical_parameters_match_reference():
    expected_skin = {"bi_push": (50.0, 120.0), "bi_gather": (45.0, 100.0), "bi_reorient": (500.0, 0.0),
                     "bi_lift": (500.0, 0.0)}
    for name, (k, c) in expected_skin.items():
        model = scene.build_model(layouts.LAYOUTS[name]().scene)
        for arm in scene.ARMS:
            for ax in "xyz":
                j = model.joint(f"{arm}/core_{ax}")
                assert model.jnt_stiffness[j.id] == pytest.approx(k), (name, arm, ax)
                assert model.dof_damping[model.jnt_dofadr[j.id]] == pytest.approx(c), (name, arm, ax)
    model = scene.build_model(scene.SceneConfig())
    # Dobot URDF masses (docs/reference.md §2).
    assert model.body("arm1/base").mass[0] == pytest.approx(3.62)
    assert model.body("arm1/link1").mass[0] == pytest.approx(1.77)
    # Joint ranges of the serial chain: j3 = J3 - J2 in ±60°, j3w = -J3 in [-105°, 25°].
    rng_deg = {n: np.rad2deg(model.jnt_range[model.joint(f"arm2/{n}").id]) for n in ("j1", "j2", "j3", "j3w")}
    np.testing.assert_allclose(rng_deg["j1"], [-160, 160], atol=1e-9)
    np.testing.assert_allclose(rng_deg["j2"], [-25, 85], atol=1e-9)
    np.testing.assert_allclose(rng_deg["j3"], [-60, 60], atol=1e-9)
    np.testing.assert_allclose(rng_deg["j3w"], [-105, 25], atol=1e-9)
    # Paper: arm bases 0.70 m apart.
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    gap = d.xpos[model.body("arm2/base").id] - d.xpos[model.body("arm1/base").id]
    np.testing.assert_allclose(gap, [0.0, 0.70, 0.0], atol=1e-12)


@pytest.mark.parametrize("task,steps", [("bi_push", 3), ("bi_gather", 3), ("bi_reorient", 2), ("bi_lift", 2)])
def test_object_contacts_time_constant_is_20ms_or_the_tasks_step_floor(task, steps):
    """The object-table and object-object pairs: 20 ms at 5 ms steps for every task; at 14.3 ms, 3 steps
    (42.9 ms) for bi_push's bar and bi_gather's cubes, 2 (28.6 ms, MuJoCo's own floor) for the 50 g objects."""
    lay = layouts.LAYOUTS[task]()
    cubes = tuple(scene.ObjectSpec(f"o{i}", size=(0.02, 0.02, 0.02), pos=(0.1 * i, 0.0, TABLE_Z + 0.02),
                                   mass_kg=0.05) for i in range(2))
    for dt, tau in [(0.005, 0.02), (1 / 70, steps / 70)]:
        model = scene.build_model(dataclasses.replace(lay.scene, objects=cubes, sim_dt_s=dt))
        names = [{model.geom(model.pair_geom1[i]).name, model.geom(model.pair_geom2[i]).name}
                 for i in range(model.npair)]
        rigid = [i for i, pair in enumerate(names) if scene.TABLE_GEOMS[lay.scene.table_contact] in pair
                 or pair == {"o0_geom", "o1_geom"}]
        assert len(rigid) == 3
        np.testing.assert_allclose(model.pair_solref[rigid, 0], tau, rtol=1e-6)


@pytest.mark.parametrize("table_contact,dt", [("plane", 0.01), ("box", 1 / 70)])
def test_bar_rests_flat_on_the_table_at_long_steps_in_mjx(table_contact, dt):
    """bi_push's 0.6 kg bar (0.06 m square section) left on the table for 2 s at 10 ms physics steps
    (bi_reorient's and bi_lift's), or 14.3 ms on the table box: a rigid bar would sit flat on its four bottom
    corners with its centre 30 mm above the surface; the soft contact may give under 1 mm. With the table
    contact's time constant at 2 steps (MuJoCo's own floor, 20 ms at 10 ms) MJX let it sink 4.4 mm onto two
    contacts of the plane (C MuJoCo: 0)."""
    layout = layouts.LAYOUTS["bi_push"]()
    (x1, _, _, _), _ = layout.rest_tcp
    bar = scene.ObjectSpec("bar", size=(0.03, 0.20, 0.03), pos=(x1 + 0.08, 0.0, TABLE_Z + 0.03), mass_kg=0.6)
    cfg = dataclasses.replace(layout.scene, objects=(bar,), sim_dt_s=dt, arm_drive="cartesian",
                              table_contact=table_contact)
    model = scene.build_model(cfg)
    ctl = controller.TcpController(model, cfg.base_spacing_m, layout.control, cfg.arm_drive)
    mx = mjx.put_model(model)
    adr = joint_qpos(model, "bar_free")

    def steps(d, _):  # 0.1 s
        d = sim.physics_steps(mx, d, d.ctrl, round(0.1 / dt))
        return d, d.qpos[adr:adr + 7]

    d, pose = jax.jit(lambda d: jax.lax.scan(steps, d, None, length=20))(
        mjx.put_data(model, rest_data(model, ctl, layout.rest_tcp)))
    pose = np.asarray(pose)
    sink_mm = (TABLE_Z + 0.03 - pose[-5:, 2]) * 1e3  # the last 0.5 s
    assert np.all(np.abs(sink_mm) < 1.0), sink_mm
    tilt_deg = np.rad2deg(2 * np.arccos(np.minimum(1.0, np.abs(pose[-5:, 3]))))
    assert np.all(tilt_deg < 0.2), tilt_deg
    assert int((np.asarray(d._impl.contact.dist) < 0).sum()) == 4


# --------------------------------------------------------------------------------------------------
# 2. one MJX rollout, shared: NaN check, TCP velocity, workspace clamp


REORIENT_SCENARIOS = ("random", "translate", "rotate", "clamp")


@pytest.fixture(scope="module")
def reorient_mjx():
    """bi_reorient in MJX, 4 scenarios × 50 control steps × 20 substeps, compiled once.

    Returns a dict of numpy arrays: tcp (B, T, 2, 4) measured TCP poses after each control step, target
    (B, T, 2, 4), qpos (B, T, nq), qvel (B, T, nv), plus the model, controller, layout and inputs.
    """
    name = "bi_reorient"
    layout, cfg = task_scene(name)
    model = scene.build_model(cfg)
    mx = mjx.put_model(model)
    ctl = controller.TcpController(model, cfg.base_spacing_m, layout.control)
    assert layout.control.action_axes == ("x", "y", "rz")
    d0 = mjx.make_data(mx)

    def rollout(qpos0, target0, actions):
        d = d0.replace(qpos=ctl.qpos_for(qpos0, target0), ctrl=ctl.servo_targets(target0))
        d = mjx.forward(mx, d)

        def body(carry, action):
            d, target = carry
            target = ctl.integrate(target, action)
            d = sim.physics_steps(mx, d, ctl.servo_targets(target), N_SUB)
            return (d, target), (ctl.measured_tcp(d.site_xpos, d.site_xmat), target, d.qpos, d.qvel)

        _, out = jax.lax.scan(body, (d, target0), actions)
        return out

    rest = np.asarray(layout.rest_tcp, np.float64)
    obj_adr = joint_qpos(model, "obj_free")
    far = model.qpos0.copy()
    far[obj_adr:obj_adr + 3] = (0.40, 0.0, TABLE_Z + 0.05)  # object well away from both sensors
    rng = np.random.default_rng(0)
    B = len(REORIENT_SCENARIOS)
    qpos0 = np.stack([model.qpos0, far, far, far])
    target0 = np.stack([rest] * B)
    actions = np.zeros((B, N_CTRL, 2, 3))
    # 0: random TCP commands with the object squeezed between the skins.
    actions[0] = rng.uniform(-1.0, 1.0, size=(N_CTRL, 2, 3))
    # 1: 5 settle steps, then 1 s of full speed: arm1 along its TCP x, arm2 along its TCP y; then settle.
    actions[1, 5:15, 0, 0] = 1.0
    actions[1, 5:15, 1, 1] = 1.0
    # 2: the same with full yaw rate, arm1 +, arm2 -.
    actions[2, 5:15, 0, 2] = 1.0
    actions[2, 5:15, 1, 2] = -1.0
    # 3: start 10 mm inside a box face and keep pushing through it for the whole rollout.
    lo, hi = np.asarray(layout.control.workspace_low), np.asarray(layout.control.workspace_high)
    target0[3, 0, 1] = lo[0, 1] + 0.010  # arm1 backs off (TCP -x = world -y) toward y_low
    actions[3, :, 0, 0] = -1.0
    target0[3, 1, 0] = hi[1, 0] - 0.010  # arm2 moves along its TCP +y = world +x toward x_high
    actions[3, :, 1, 1] = 1.0

    fn = jax.jit(jax.vmap(rollout))
    tcp, target, qpos, qvel = jax.device_get(
        fn(jnp.asarray(qpos0, jnp.float32), jnp.asarray(target0, jnp.float32), jnp.asarray(actions, jnp.float32)))
    return dict(model=model, ctl=ctl, layout=layout, target0=target0, actions=actions, lo=lo, hi=hi,
                tcp=np.asarray(tcp, np.float64), target=np.asarray(target, np.float64),
                qpos=np.asarray(qpos), qvel=np.asarray(qvel))


def test_mjx_1000_steps_random_commands_no_nan(reorient_mjx):
    r = reorient_mjx
    model = r["model"]
    assert r["qpos"].shape[1] * N_SUB == 1000
    for key in ("qpos", "qvel", "tcp", "target"):
        assert np.all(np.isfinite(r[key])), key
    i = REORIENT_SCENARIOS.index("random")
    # The commands did press the skins: the normal core slide went in (negative) by more than 0.5 mm.
    core_x = r["qpos"][i][:, [joint_qpos(model, f"{a}/core_x") for a in scene.ARMS]]
    assert core_x.min() < -0.0005
    # Targets never left the workspace box; the object stayed on the table and near the centre.
    assert np.all(r["target"][i] >= r["lo"] - 1e-6) and np.all(r["target"][i] <= r["hi"] + 1e-6)
    obj = r["qpos"][i][:, joint_qpos(model, "obj_free"):][:, :3]
    assert np.all(np.abs(obj[:, :2]) < 0.2) and np.all(obj[:, 2] > TABLE_Z) and np.all(obj[:, 2] < 0.3)
    # TCPs move at 5 mm/s: an object moving at 0.5 m/s (or spinning at 20 rad/s) means the contact
    # solve is pumping energy in.
    dof = model.jnt_dofadr[model.joint("obj_free").id]
    assert np.linalg.norm(r["qvel"][i][:, dof:dof + 3], axis=-1).max() < 0.5
    assert np.linalg.norm(r["qvel"][i][:, dof + 3:dof + 6], axis=-1).max() < 20.0


def test_tcp_velocity_5mm_per_s_for_1s_moves_5mm(reorient_mjx):
    r = reorient_mjx
    assert r["layout"].control.max_speed_mps == pytest.approx(0.005)
    i = REORIENT_SCENARIOS.index("translate")
    start, end = r["tcp"][i, 4], r["tcp"][i, -1]  # after 5 settle steps; after 35 settle steps
    expected_local = {0: np.array([0.005, 0.0]), 1: np.array([0.0, 0.005])}  # arm1 along x, arm2 along y
    for arm in (0, 1):
        d_world = end[arm, :3] - start[arm, :3]
        d_local = rotz(-start[arm, 3]) @ d_world  # in the TCP frame at the start
        np.testing.assert_allclose(d_local[:2], expected_local[arm], atol=0.00025)
        assert abs(d_local[2]) < 0.00025
        assert abs(wrap(end[arm, 3] - start[arm, 3])) < 0.5 * DEG


def test_tcp_yaw_rate_10deg_per_s_for_1s_turns_10deg(reorient_mjx):
    r = reorient_mjx
    assert r["layout"].control.max_yaw_rate_radps == pytest.approx(10 * DEG)
    i = REORIENT_SCENARIOS.index("rotate")
    start, end = r["tcp"][i, 4], r["tcp"][i, -1]
    for arm, sign in ((0, 1.0), (1, -1.0)):
        turned = wrap(end[arm, 3] - start[arm, 3])
        assert turned == pytest.approx(sign * 10 * DEG, abs=0.5 * DEG)
        # A pure yaw command turns the sensor about its own apex: the TCP stays put.
        assert np.linalg.norm(end[arm, :3] - start[arm, :3]) < 0.00025


def test_commands_past_workspace_box_stop_at_the_box(reorient_mjx):
    r = reorient_mjx
    i = REORIENT_SCENARIOS.index("clamp")
    lo, hi = r["lo"], r["hi"]
    tgt, tcp = r["target"][i], r["tcp"][i]
    # 10 mm at 0.5 mm per control step: 1 mm short of the face after 18 steps (index 17), on it after 20,
    # and it stays there for the remaining 30 steps of pushing.
    assert tgt[-1, 0, 1] == pytest.approx(lo[0, 1], abs=1e-6)
    assert tgt[-1, 1, 0] == pytest.approx(hi[1, 0], abs=1e-6)
    assert tgt[:, 0, 1].min() >= lo[0, 1] - 1e-6 and tgt[:, 1, 0].max() <= hi[1, 0] + 1e-6
    np.testing.assert_allclose(tgt[17, :, :2], [[r["target0"][i, 0, 0], lo[0, 1] + 0.001],
                                                [hi[1, 0] - 0.001, r["target0"][i, 1, 1]]], atol=1e-6)
    # The measured TCP ends on the face (servo error under 0.3 mm) and never got more than 0.3 mm past it.
    assert tcp[-1, 0, 1] == pytest.approx(lo[0, 1], abs=0.0003)
    assert tcp[-1, 1, 0] == pytest.approx(hi[1, 0], abs=0.0003)
    assert tcp[:, 0, 1].min() > lo[0, 1] - 0.0003 and tcp[:, 1, 0].max() < hi[1, 0] + 0.0003


def test_integrate_clamps_every_axis_to_the_box():
    """Pure controller check (no physics): pushing each axis for long ends on the box, both ways."""
    for name in LAYOUT_NAMES:
        layout = layouts.LAYOUTS[name]()
        cc = dataclasses.replace(layout.control, constant_velocity_mps=(0.0, 0.0, 0.0))
        model = scene.build_model(layout.scene)
        ctl = controller.TcpController(model, layout.scene.base_spacing_m, cc)
        lo, hi = np.asarray(cc.workspace_low), np.asarray(cc.workspace_high)
        # 1000 control steps (100 s): far more than any box dimension at these speeds.
        push = jax.jit(lambda t, a: jax.lax.fori_loop(0, 1000, lambda _, t: ctl.integrate(t, a), t))
        for ax_i, ax in enumerate(cc.action_axes):
            for sign in (1.0, -1.0):
                action = np.zeros((2, len(cc.action_axes)), np.float32)
                action[:, ax_i] = sign
                target = push(jnp.asarray(layout.rest_tcp, jnp.float32), jnp.asarray(action))
                t = np.asarray(target, np.float64)
                assert np.all(t >= lo - 1e-6) and np.all(t <= hi + 1e-6), (name, ax, sign)
                if ax == "rz":  # yaw runs into its own limit
                    face = hi[:, 3] if sign > 0 else lo[:, 3]
                    np.testing.assert_allclose(t[:, 3], face, atol=1e-5, err_msg=f"{name} {ax} {sign}")
                    continue
                # Translation at fixed yaw: the world direction of the commanded TCP axis; the target
                # slides along the box and ends on the face (or corner) that direction points at.
                yaw = np.asarray(layout.rest_tcp)[:, 3]
                ang = yaw if ax == "x" else yaw + np.pi / 2
                direction = sign * np.stack([np.cos(ang), np.sin(ang)], -1)  # (2 arms, xy)
                for arm in (0, 1):
                    for k in (0, 1):
                        if abs(direction[arm, k]) > 1e-3:
                            face = hi[arm, k] if direction[arm, k] > 0 else lo[arm, k]
                            assert t[arm, k] == pytest.approx(face, abs=1e-6), (name, ax, sign, arm, k)


# --------------------------------------------------------------------------------------------------
# 3. 1000 CPU MuJoCo steps with random TCP commands for the other tasks


# bi_reorient's servoed arms run in MJX above. The cartesian drive runs bi_push, which does not squeeze its
# object (bi_gather's cartesian rollout at this seed stays finite and slow but presses only 0.1995 mm, short
# of the contact bound below, so it would test the seed, not the drive). Under random commands C MuJoCo's
# line search decides whether a squeezed light object is thrown: at the scene's 6 line-search iterations
# bi_lift's servoed arms throw it past 0.5 m/s (up to 15.7 m/s) in 7 of 20 seeds, at 50 in none (fastest
# 0.095 m/s). So the check runs at 50, where a pass does not depend on the seed. MJX's env, which trains,
# needs the Newton cap instead: test_envs.py.
@pytest.mark.parametrize("name,drive", [(n, "servo") for n in LAYOUT_NAMES if n != "bi_reorient"]
                         + [("bi_push", "cartesian")])
def test_cpu_1000_steps_random_commands_no_nan(name, drive):
    layout, cfg = task_scene(name)
    cfg = dataclasses.replace(cfg, arm_drive=drive)
    model = scene.build_model(cfg)
    model.opt.ls_iterations = 50
    ctl = controller.TcpController(model, cfg.base_spacing_m, layout.control, drive)
    integrate, servo = jax.jit(ctl.integrate), jax.jit(ctl.servo_targets)
    data = rest_data(model, ctl, layout.rest_tcp)
    target = jnp.asarray(layout.rest_tcp, jnp.float32)
    rng = np.random.default_rng(1)
    lo, hi = np.asarray(layout.control.workspace_low), np.asarray(layout.control.workspace_high)
    min_core_x, max_v, max_w = 0.0, 0.0, 0.0
    core_adr = [joint_qpos(model, f"{a}/core_x") for a in scene.ARMS]
    obj_dof = [model.jnt_dofadr[model.joint(f"{o.name}_free").id] for o in cfg.objects]
    obj_adr = [joint_qpos(model, f"{o.name}_free") for o in cfg.objects]
    for _ in range(N_CTRL):
        action = rng.uniform(-1.0, 1.0, size=(2, len(layout.control.action_axes)))
        target = integrate(target, jnp.asarray(action, jnp.float32))
        data.ctrl[:] = np.asarray(servo(target))
        mujoco.mj_step(model, data, nstep=N_SUB)
        assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
        t = np.asarray(target)
        assert np.all(t >= lo - 1e-6) and np.all(t <= hi + 1e-6)
        min_core_x = min(min_core_x, data.qpos[core_adr].min())
        for a, v in zip(obj_adr, obj_dof):
            max_v = max(max_v, np.linalg.norm(data.qvel[v:v + 3]))
            max_w = max(max_w, np.linalg.norm(data.qvel[v + 3:v + 6]))
            assert TABLE_Z < data.qpos[a + 2] < 0.35 and np.all(np.abs(data.qpos[a:a + 2]) < 0.5)
    assert data.time == pytest.approx(N_CTRL * N_SUB * cfg.sim_dt_s)
    # TCPs move at 5-10 mm/s: objects at 0.5 m/s or 20 rad/s mean the contact solve pumps energy in.
    assert max_v < 0.5 and max_w < 20.0
    assert min_core_x < -0.0002  # the skins touched the objects at some point


# --------------------------------------------------------------------------------------------------
# 4. kinematics


def test_zero_pose_flange_position():
    # rho = 43.5 (J2 forward) + 175 (forearm, horizontal) + 66 (flange forward) = 284.5 mm;
    # z = 228 (J2 height) + 175 (upper arm, vertical) - 53 (flange drop) = 350 mm.
    pose = np.asarray(mg400.forward_kinematics(jnp.zeros(4)))
    np.testing.assert_allclose(pose, [0.2845, 0.0, 0.350, 0.0], atol=1e-7)
    # A hand-computed non-trivial pose: J1 = 90°, J2 = 30°, J3 = 0°, J4 = -90° (tool yaw 0).
    rho = 0.1095 + 0.175 * np.sin(30 * DEG) + 0.175
    z = 0.228 - 0.053 + 0.175 * np.cos(30 * DEG)
    pose = np.asarray(mg400.forward_kinematics(jnp.asarray([90, 30, 0, -90]) * DEG))
    np.testing.assert_allclose(pose, [0.0, rho, z, 0.0], atol=1e-6)


def test_fk_ik_round_trip_float64():
    rng = np.random.default_rng(2)
    with jax.enable_x64(True):
        q = random_dobot_q(rng, 4000)
        ok = np.asarray(mg400.within_limits(jnp.asarray(q)))
        q = q[ok]
        assert len(q) >= 1000
        pose = mg400.forward_kinematics(jnp.asarray(q))
        assert pose.dtype == jnp.float64
        q_back = np.asarray(mg400.inverse_kinematics(pose))
        pose_back = np.asarray(mg400.forward_kinematics(jnp.asarray(q_back)))
    assert np.all(np.isfinite(q_back))
    assert np.max(np.abs(wrap(q_back - q))) < 1e-6  # rad
    assert np.max(np.abs(pose_back[:, :3] - np.asarray(pose)[:, :3])) < 1e-6  # m
    assert np.max(np.abs(wrap(pose_back[:, 3] - np.asarray(pose)[:, 3]))) < 1e-6
    # Reach: no flange beyond the documented maximum radius of about 0.448 m.
    assert np.hypot(pose[:, 0], pose[:, 1]).max() < 0.449


def test_ik_nan_out_of_reach():
    # 0.40 m radius at 0.80 m height is far beyond 2 x 175 mm of links.
    assert np.all(np.isnan(np.asarray(mg400.inverse_kinematics(jnp.asarray([0.40, 0.0, 0.80, 0.0])))[1:3]))


def test_within_limits_coupled_j3_minus_j2():
    q = lambda j2, j3: jnp.asarray([0.0, j2, j3, 0.0]) * DEG  # noqa: E731
    assert bool(mg400.within_limits(q(0, 59)))
    assert not bool(mg400.within_limits(q(0, 61)))  # J2, J3 each in range, J3 - J2 = 61°
    assert bool(mg400.within_limits(q(50, -9)))
    assert not bool(mg400.within_limits(q(50, -11)))  # J3 - J2 = -61°
    assert not bool(mg400.within_limits(q(-26, 0)))  # J2 below -25°
    assert not bool(mg400.within_limits(q(80, 106)))  # J3 above 105°
    assert not bool(mg400.within_limits(jnp.asarray([161, 0, 0, 0]) * DEG))
    assert not bool(mg400.within_limits(jnp.asarray([0, 0, 0, 181]) * DEG))
    assert not bool(mg400.within_limits(jnp.full(4, jnp.nan)))


def test_mujoco_bodies_agree_with_fk():
    model = scene.build_model(scene.SceneConfig())
    ctl = controller.TcpController(model, 0.70, controller.ControlConfig())
    data = mujoco.MjData(model)
    flange = [model.body(f"{a}/flange").id for a in scene.ARMS]
    tcp_site = [model.site(f"{a}/tcp").id for a in scene.ARMS]
    bases = [scene.arm_base_pose(a, 0.70) for a in scene.ARMS]
    rng = np.random.default_rng(3)
    q = random_dobot_q(rng, 1200)
    q = q[np.asarray(mg400.within_limits(jnp.asarray(q)))][:400].reshape(200, 2, 4)
    # Zero pose first (checked against the hand-computed 284.5 mm / 350 mm).
    q = np.concatenate([np.zeros((1, 2, 4)), q])
    fk = np.asarray(mg400.forward_kinematics(jnp.asarray(q, jnp.float32)), np.float64)
    tcp_fk = np.asarray(mg400.flange_to_tcp(jnp.asarray(fk, jnp.float32)), np.float64)
    worst_p, worst_yaw, worst_tilt, worst_tcp = 0.0, 0.0, 0.0, 0.0
    for n in range(len(q)):
        data.qpos[ctl.qpos_adr.reshape(-1)] = np.asarray(mg400.serial_joint_angles(jnp.asarray(q[n]))).reshape(-1)
        mujoco.mj_forward(model, data)
        for a, (bpos, byaw) in enumerate(bases):
            R = rotz(-byaw)
            p = R @ (data.xpos[flange[a]] - bpos)  # flange centre in the arm's mounting frame
            m = R @ data.xmat[flange[a]].reshape(3, 3)
            if n == 0:
                np.testing.assert_allclose(p, [0.2845, 0.0, 0.350], atol=1e-9)
            worst_p = max(worst_p, np.abs(p - fk[n, a, :3]).max())
            worst_yaw = max(worst_yaw, abs(wrap(np.arctan2(m[1, 0], m[0, 0]) - fk[n, a, 3])))
            worst_tilt = max(worst_tilt, 1.0 - m[2, 2])  # the parallelogram keeps the flange vertical
            pt = R @ (data.site_xpos[tcp_site[a]] - bpos)
            worst_tcp = max(worst_tcp, np.abs(pt - tcp_fk[n, a, :3]).max())
    assert worst_p < 1e-3
    assert worst_yaw < 1e-3
    assert worst_tilt < 1e-9
    assert worst_tcp < 1e-3


def test_tcp_mount_geometry():
    """Sensor axis horizontal along the tool x axis, apex on the J4 axis 70 mm below the flange, and
    the TCP site 20 mm (the skin radius) ahead of the dome centre (architecture.md)."""
    model = scene.build_model(scene.SceneConfig())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for arm in scene.ARMS:
        f = data.xpos[model.body(f"{arm}/flange").id]
        centre = data.xpos[model.body(f"{arm}/tactip").id]
        tcp = data.site_xpos[model.site(f"{arm}/tcp").id]
        sensor_x = data.xmat[model.body(f"{arm}/tactip").id].reshape(3, 3)[:, 0]
        assert abs(sensor_x[2]) < 1e-12  # horizontal axis
        np.testing.assert_allclose(tcp - centre, 0.020 * sensor_x, atol=1e-12)
        assert model.geom(f"{arm}/core_geom").size[0] == pytest.approx(0.020)
        # Round trip of the fixed transform.
        pose = jnp.asarray([0.3, -0.1, 0.2, 0.7])
        np.testing.assert_allclose(mg400.tcp_to_flange(mg400.flange_to_tcp(pose)), pose, atol=1e-6)
        np.testing.assert_allclose(tcp[:2], f[:2], atol=1e-9)  # apex on the J4 axis


# --------------------------------------------------------------------------------------------------
# 5. the compliant core


def press_fixed_box(k, c, depth=0.002, seconds=2.0, arm_drive="servo"):
    """Arm1 (bi_reorient rest pose, sensor along world +y) against a welded box whose face touches the
    skin apex at rest; the TCP target is then set `depth` into the box. Returns the time-averaged normal
    force (N), core_x slide (m) and measured TCP penetration (m) after `seconds` of settling."""
    layout = layouts.bi_reorient()
    rest = np.asarray(layout.rest_tcp, np.float64)
    apex_y = rest[0, 1]
    assert rest[0, 3] == pytest.approx(90 * DEG)  # arm1's sensor points along world +y
    half = 0.03
    box = scene.ObjectSpec("wall", size=(0.05, half, 0.05), pos=(rest[0, 0], apex_y + half, rest[0, 2]))
    # Damped skins are bi_push's and bi_gather's, which step at 5 ms; the undamped one steps at 10 ms.
    dt = layouts.bi_push().scene.sim_dt_s if c > 0 else layout.scene.sim_dt_s
    cfg = dataclasses.replace(layout.scene, skin_stiffness_npm=k, skin_damping_nspm=c, fixed_objects=True,
                              objects=(box,), sim_dt_s=dt, arm_drive=arm_drive)
    model = scene.build_model(cfg)
    ctl = controller.TcpController(model, cfg.base_spacing_m, layout.control, arm_drive)
    data = rest_data(model, ctl, rest)
    core_geom = model.geom("arm1/core_geom").id
    wall_geom = model.geom("wall_geom").id
    target = rest.copy()
    target[0, 1] += depth
    data.ctrl[:] = np.asarray(ctl.servo_targets(jnp.asarray(target, jnp.float32)))
    mujoco.mj_step(model, data, nstep=int(round(seconds / model.opt.timestep)))
    # Average over a further second: with the tasks' heavy skin damping (c = 100-120 N s/m on the core)
    # the hard skin contact settles into a small stick-bounce limit cycle rather than a constant force;
    # over whole cycles the damper's mean force is zero, so the mean is the static value.
    f6 = np.zeros(6)
    forces, core_xs, tcp_pens = [], [], []
    for _ in range(int(round(1.0 / model.opt.timestep))):
        mujoco.mj_step(model, data)
        force = 0.0
        for i in range(data.ncon):
            con = data.contact[i]
            if {con.geom1, con.geom2} == {core_geom, wall_geom}:
                mujoco.mj_contactForce(model, data, i, f6)
                np.testing.assert_allclose(np.abs(con.frame[:3]), [0, 1, 0], atol=1e-6)  # normal = box face
                force += f6[0]
        forces.append(force)
        core_xs.append(data.qpos[joint_qpos(model, "arm1/core_x")])
        tcp_pens.append(data.site_xpos[model.site("arm1/tcp").id][1] - apex_y)
    return float(np.mean(forces)), float(np.mean(core_xs)), float(np.mean(tcp_pens))


@pytest.mark.parametrize("k,c,expected_n,drive", [(500.0, 0.0, 1.0, "servo"), (50.0, 0.0, 0.1, "servo"),
                                                 (50.0, 120.0, 0.1, "servo"), (45.0, 100.0, 0.09, "servo"),
                                                 (500.0, 0.0, 1.0, "cartesian"), (45.0, 100.0, 0.09, "cartesian")])
def test_core_pressed_2mm_pushes_back_k_times_depth(k, c, expected_n, drive):
    force, core_x, tcp_pen = press_fixed_box(k, c, arm_drive=drive)
    # Hooke: F = k x 2 mm = 1.0 N for k = 500 N/m, 0.1 N for k = 50 N/m, 0.09 N for 45 N/m.
    assert force == pytest.approx(expected_n, rel=0.10)
    assert core_x == pytest.approx(-0.002, abs=0.0002)  # the normal slide took the 2 mm
    assert tcp_pen == pytest.approx(-core_x, abs=0.00005)  # the core, not the contact, absorbed it
    assert force == pytest.approx(k * -core_x, rel=0.02)  # the force is the spring's


def servo_step_response(model, actuator: str, step: float, n_steps: int):
    """(response, t90 in s): one servo's set-point raised by `step` from where every servo holds its joint;
    response = the joint's travel per step, one value per physics step."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    act = model.actuator(actuator).id
    qadr = model.jnt_qposadr[model.actuator_trnid[act, 0]]
    data.ctrl[:] = data.qpos[model.jnt_qposadr[model.actuator_trnid[:, 0]]]
    start = data.qpos[qadr]
    data.ctrl[act] += step
    response = []
    for _ in range(n_steps):
        mujoco.mj_step(model, data)
        response.append((data.qpos[qadr] - start) / step)
    response = np.array(response)
    return response, (np.argmax(response >= 0.9) + 1) * model.opt.timestep


@pytest.mark.parametrize("armature", [0.2, 0.6])
def test_wrist_servo_step_response_is_critically_damped_at_sqrt_kp_over_inertia(armature):
    """A 0.01 rad set-point step on the wrist (a vertical axis: no gravity load). kp = 3000 N m/rad on the
    armature (the links beyond add ~1e-4 kg m²) gives w = sqrt(kp / I): 122 rad/s at 0.2, 71 at 0.6;
    critically damped, 90 % of the step is reached at w t = 3.89 (1 - (1 + w t) exp(-w t) = 0.9)."""
    model = scene.build_model(scene.SceneConfig(arm_armature_kgm2=armature, sim_dt_s=0.001))
    response, t90 = servo_step_response(model, "arm1/j4", 0.01, 400)
    assert t90 == pytest.approx(3.89 / np.sqrt(3000.0 / armature), rel=0.08)
    assert response.max() < 1.01  # no overshoot to speak of: critically damped
    assert response[-1] == pytest.approx(1.0, abs=1e-3)


def test_carriage_servo_step_response_is_critically_damped():
    """The cartesian drive's x slide, a 1 mm set-point step (horizontal: no gravity load). kp = 1e4 N/m on
    the moving mass (carriage 1 kg + the TacTip's 0.2 kg + 1 kg armature = 2.2 kg) gives w = 67.4 rad/s;
    critically damped, 90 % of the step at w t = 3.89, i.e. after 58 ms."""
    model = scene.build_model(scene.SceneConfig(arm_drive="cartesian", sim_dt_s=0.001))
    response, t90 = servo_step_response(model, "arm1/x", 0.001, 300)
    assert t90 == pytest.approx(3.89 / np.sqrt(1e4 / 2.2), rel=0.08)
    assert response.max() < 1.01
    # The undamped core (50 g on 500 N/m) rings on the carriage by ±0.2 % of the step; its mean is the step.
    assert response[-100:].mean() == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("drive", scene.ARM_DRIVES)
def test_reset_places_each_tcp_at_its_target(drive):
    """qpos_for puts the measured TCP (the skin apex site) on the target, both drives, every layout's rest."""
    for name in LAYOUT_NAMES:
        layout = layouts.LAYOUTS[name]()
        model = scene.build_model(dataclasses.replace(layout.scene, arm_drive=drive))
        ctl = controller.TcpController(model, layout.scene.base_spacing_m, layout.control, drive)
        data = rest_data(model, ctl, layout.rest_tcp)
        tcp = np.asarray(ctl.measured_tcp(jnp.asarray(data.site_xpos), jnp.asarray(data.site_xmat)))
        np.testing.assert_allclose(tcp[:, :3], np.asarray(layout.rest_tcp)[:, :3], atol=2e-6)
        np.testing.assert_allclose(wrap(tcp[:, 3] - np.asarray(layout.rest_tcp)[:, 3]), 0.0, atol=1e-5)


def test_unknown_arm_drive_is_a_value_error():
    with pytest.raises(ValueError, match="arm_drive"):
        scene.build_model(scene.SceneConfig(arm_drive="mocap"))


def test_core_rests_centred_under_gravity():
    """The core's springs read zero with nothing touching (the shear signal is contact only)."""
    for name in LAYOUT_NAMES:
        layout = layouts.LAYOUTS[name]()
        model = scene.build_model(layout.scene)
        ctl = controller.TcpController(model, layout.scene.base_spacing_m, layout.control)
        data = rest_data(model, ctl, layout.rest_tcp)
        mujoco.mj_step(model, data, nstep=200)
        for arm in scene.ARMS:
            for ax in "xyz":
                assert abs(data.qpos[joint_qpos(model, f"{arm}/core_{ax}")]) < 1e-4, (name, arm, ax)


@pytest.mark.parametrize("drive", scene.ARM_DRIVES)
def test_squeezed_object_rises_with_the_sensors(drive):
    """bi_lift: a 50 g box 4 mm into each skin (k = 500 N/m: 2 N a side) is carried by friction alone.
    Coulomb: the grip holds 2 x 0.65 x 2 N = 2.6 N against 0.05 x 9.81 = 0.49 N, so the box must not
    slide. Allowed: the cores' sag under the weight (0.49 N / 2 / 500 N/m = 0.5 mm) and a little creep."""
    layout = layouts.bi_lift()
    rest = np.asarray(layout.rest_tcp, np.float64)
    half = abs(rest[0, 1]) + 0.004
    box = scene.ObjectSpec("obj", size=(0.025, half, 0.025), pos=(0.0, 0.0, TABLE_Z + 0.025), mass_kg=0.05)
    model = scene.build_model(dataclasses.replace(layout.scene, objects=(box,), arm_drive=drive))
    ctl = controller.TcpController(model, layout.scene.base_spacing_m, layout.control, drive)
    data = rest_data(model, ctl, rest)
    body = model.body("obj").id
    z0 = data.xpos[body, 2]
    target = jnp.asarray(rest, jnp.float32)
    n_sub = int(round(0.1 / model.opt.timestep))
    for _ in range(100):  # 10 s at the constant 5 mm/s, no squeeze command
        target = ctl.integrate(target, jnp.zeros((2, 1)))
        data.ctrl[:] = np.asarray(ctl.servo_targets(target))
        mujoco.mj_step(model, data, nstep=n_sub)
    assert float(target[0, 2] - rest[0, 2]) == pytest.approx(0.050, abs=1e-4)
    # MuJoCo's default soft friction (impratio 1) lets it creep down 14 mm in these 10 s.
    assert data.xpos[body, 2] - z0 == pytest.approx(0.050, abs=0.003)


# --------------------------------------------------------------------------------------------------
# 6. workspace reachability and arm-arm clearance


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_workspace_box_reachable_by_both_arms(name):
    layout = layouts.LAYOUTS[name]()
    model = scene.build_model(layout.scene)
    ctl = controller.TcpController(model, layout.scene.base_spacing_m, layout.control)
    lo, hi = np.asarray(layout.control.workspace_low), np.asarray(layout.control.workspace_high)
    axes = [np.linspace(lo[:, i], hi[:, i], 5) for i in range(4)]  # each (5, 2), corners included
    grid = np.stack(np.meshgrid(*[np.arange(5)] * 4, indexing="ij"), -1).reshape(-1, 4)
    pts = np.stack([axes[i][grid[:, i]] for i in range(4)], axis=-1)  # (625, 2, 4)
    reach = np.asarray(ctl.reachable(jnp.asarray(pts, jnp.float32)))
    assert reach.shape == (625, 2)
    bad = pts[~reach.all(axis=1)]
    assert reach.all(), f"{name}: {len(bad)} unreachable box points, e.g. {bad[:3].tolist()}"
    # Independently: IK is within the hard joint limits and FK takes it back to the point.
    q = ctl.tcp_ik(jnp.asarray(pts, jnp.float32))
    assert bool(jnp.all(mg400.within_limits(q)))
    back = np.asarray(ctl.tcp_fk(q), np.float64)
    np.testing.assert_allclose(back[..., :3], pts[..., :3], atol=2e-5)
    assert np.abs(wrap(back[..., 3] - pts[..., 3])).max() < 1e-4
    # The rest poses lie in the box and are reachable.
    rest = np.asarray(layout.rest_tcp)
    assert np.all(rest >= lo - 1e-9) and np.all(rest <= hi + 1e-9)
    assert bool(jnp.all(ctl.reachable(jnp.asarray(rest, jnp.float32))))


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_arm_clearance(name):
    layout = layouts.LAYOUTS[name]()
    model = scene.build_model(layout.scene)
    ctl = controller.TcpController(model, layout.scene.base_spacing_m, layout.control)
    data = rest_data(model, ctl, layout.rest_tcp)
    assert scene.arm_clearance(model, data) > 0.01
    # Overlap: arm1's apex at the origin pointing +y (its core centred at y = -0.02); arm2's apex at
    # y = -0.02 pointing -y (its core centred at the origin). Two R = 20 mm spheres 20 mm apart overlap
    # by 20 mm, so the clearance is at most -0.02 m.
    z = layout.rest_tcp[0][2]
    overlap = np.array([[0.0, 0.0, z, 90 * DEG], [0.0, -0.02, z, 270 * DEG]])
    assert np.all(np.isfinite(np.asarray(ctl.tcp_ik(jnp.asarray(overlap, jnp.float32)))))
    data = rest_data(model, ctl, overlap)
    core_gap = np.linalg.norm(data.geom_xpos[model.geom("arm1/core_geom").id]
                              - data.geom_xpos[model.geom("arm2/core_geom").id])
    assert core_gap == pytest.approx(0.02, abs=1e-4)
    assert scene.arm_clearance(model, data) < -0.019


def test_external_force_acts_only_for_the_forced_substeps():
    # A 2 kg free body in zero gravity, 10 N along +x for the first 3 of 8 substeps of 5 ms:
    # Δv = F·3·dt/m = 0.075 m/s, and the force is cleared afterwards.
    m = mujoco.MjModel.from_xml_string("""
        <mujoco><option gravity="0 0 0" timestep="0.005" integrator="implicitfast"/>
          <worldbody><body name="b"><freejoint/><geom type="sphere" size="0.05" mass="2"/></body></worldbody>
        </mujoco>""")
    mx = mjx.put_model(m)
    d = mjx.make_data(m)
    d = d.replace(xfrc_applied=d.xfrc_applied.at[1, 0].set(10.0))
    run = jax.jit(sim.physics_steps, static_argnums=(3, 4))
    d1 = run(mx, d, d.ctrl, 8, 3)
    assert float(d1.qvel[0]) == pytest.approx(10.0 * 3 * 0.005 / 2.0, rel=1e-5)
    assert float(jnp.abs(d1.xfrc_applied).max()) == 0.0
    d_all = run(mx, d, d.ctrl, 8, None)
    assert float(d_all.qvel[0]) == pytest.approx(10.0 * 8 * 0.005 / 2.0, rel=1e-5)
