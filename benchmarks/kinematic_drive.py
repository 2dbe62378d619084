"""Why the TacTips are not driven as mocap bodies: friction does not carry a gripped object with them.

Two spring-skin cores (500 N/m, as the TacTip model) squeeze a 50 g box 4 mm each, then their mounts rise at
5 mm/s (bi_lift's speed) for 2.5 s, either as mocap bodies moved every 10 ms step or as bodies on a servoed
slide joint (kp 1e4 N/m, as models/scene.py's "cartesian" drive). MuJoCo's friction acts on relative
velocity, and a mocap body has none, so under mocap the skins slide up along a box that stays where it was.
Prints the mounts' and the box's rise. CPU, a second.
    python benchmarks/kinematic_drive.py
"""
from __future__ import annotations

import mujoco

PAIR = ('friction="0.65 0.65 0.005 1e-4 1e-4" condim="3" solref="0.02 1" '
        'solimp="0.99 0.999 0.001 0.5 2"')  # the scene's tip-object pair (models/scene.py)


def _tip(name: str, y: float, mocap: bool) -> str:
    core = f"""<body name="{name}_core" gravcomp="1">
        <joint type="slide" axis="0 1 0" stiffness="500" range="-0.012 0.012"/>
        <joint type="slide" axis="0 0 1" stiffness="500" range="-0.006 0.006"/>
        <geom name="{name}_skin" type="sphere" size="0.02" mass="0.05" contype="0" conaffinity="0"/></body>"""
    if mocap:
        return f'<body name="{name}" mocap="true" pos="0 {y} 0.2">{core}</body>'
    return f"""<body name="{name}" pos="0 {y} 0.2" gravcomp="1">
        <joint name="{name}_z" type="slide" axis="0 0 1" armature="1"/>
        <inertial pos="0 0 0" mass="1" diaginertia="1e-3 1e-3 1e-3"/>{core}</body>"""


def model(mocap: bool) -> mujoco.MjModel:
    servos = "" if mocap else """<actuator><position joint="a_z" kp="1e4" dampratio="1"/>
        <position joint="b_z" kp="1e4" dampratio="1"/></actuator>"""
    return mujoco.MjModel.from_xml_string(f"""<mujoco>
      <option timestep="0.01" integrator="implicitfast" cone="pyramidal" impratio="10"/>
      <worldbody>{_tip("a", -0.046, mocap)}{_tip("b", 0.046, mocap)}
        <body name="box" pos="0 0 0.2"><freejoint/>
          <geom name="box" type="box" size="0.03 0.03 0.03" mass="0.05" contype="0" conaffinity="0"/></body>
      </worldbody>
      <contact><pair geom1="a_skin" geom2="box" {PAIR}/><pair geom1="b_skin" geom2="box" {PAIR}/></contact>
      {servos}</mujoco>""")


def lift(mocap: bool, settle_s: float = 0.5, rise_s: float = 2.5, speed: float = 0.005) -> tuple[float, float]:
    """(mount rise, box rise) in m after settling and rising."""
    m = model(mocap)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    box = m.body("box").id
    z0 = None
    while d.time < settle_s + rise_s - 1e-9:
        up = speed * max(0.0, d.time - settle_s)
        if mocap:
            d.mocap_pos[:, 2] = 0.2 + up
        else:
            d.ctrl[:] = up
        mujoco.mj_step(m, d)
        if z0 is None and d.time >= settle_s:
            z0 = d.xpos[box, 2]
    return speed * rise_s, d.xpos[box, 2] - z0


def main() -> None:
    for mocap in (True, False):
        mount, box = lift(mocap)
        print(f"{'mocap mounts' if mocap else 'servoed slides'}: mounts rose {mount * 1e3:.1f} mm, "
              f"the box {box * 1e3:.1f} mm")


if __name__ == "__main__":
    main()
