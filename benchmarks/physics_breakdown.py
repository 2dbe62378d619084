"""Where an MJX physics substep's time goes (a benchmark, not a test): the task's substeps per env step,
timed for the scene as built and for variants that each drop or change one part of the step.

    python benchmarks/physics_breakdown.py --task bi_reorient --num-envs 8192 --set sim_dt_s=0.0142857

Every variant starts from the same states (the task's worlds after --warmup random-action env steps) and
holds their servo set-points for one env step's substeps. Per variant: physics substeps/s, and how far its
joint positions end from the scene-as-built's (max |Δqpos| over the finite worlds: a few chaotic worlds make
this large even for equivalent models) and how many worlds went non-finite. Variants:
  fused      compiler fusestatic: jointless bodies (base, mount, tactip) merged into their parents
  no_arm_lim the arms' joint limits off (the cores' stay)
  fused_no_arm_lim  both
  iter1      1 Newton iteration, 1 line-search iteration (the solver's floor)
  cg         the CG solver instead of Newton
  elliptic   elliptic friction cones instead of pyramidal (3 rows per condim-3 contact, not 4: 44 -> 37
             rows on bi_reorient; the Newton step then also carries the cones' Hessian terms)
  iter5      5 Newton iterations instead of 10
  ls3        3 line-search iterations instead of 6
  tol1e-6    solver tolerance 1e-6 instead of 1e-8 (Newton stops earlier once every world has converged)
  no_contact contacts disabled
  no_constr  all constraints disabled (contacts and limits)
  rigid_arms the arms' joints and servos removed, static bodies fused: the TacTips' cores keep their skin
             joints, the object its free joint (22 -> 12 dofs). An upper bound on what any lighter drive
             of the TacTips could save; the arms do not move here. (Mocap mounts, which would reach it,
             cannot carry a gripped object: benchmarks/kinematic_drive.py. The drive that can is the
             scene's arm_drive="cartesian", measured with `bench --set arm_drive=cartesian`.)
"""
from __future__ import annotations

import json
import time

import jax
import mujoco
import numpy as np
from mujoco import mjx

from bitouch_mjx.models import scene
from bitouch_mjx.models.sim import physics_steps
from bitouch_mjx import envs
from bitouch_mjx.ppo import cli, resolve


def variants(cfg: scene.SceneConfig) -> dict:
    def built(fuse=False, arm_limits=True, arm_joints=True):
        spec = scene.build_spec(cfg)
        spec.compiler.fusestatic = fuse
        arm = [j for j in spec.joints if "/core_" not in j.name and j.type != mujoco.mjtJoint.mjJNT_FREE]
        if not arm_limits:
            for j in arm:
                j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        if not arm_joints:
            names = {j.name for j in arm}
            for a in [a for a in spec.actuators if a.target in names]:
                spec.delete(a)
            for j in arm:
                spec.delete(j)
        return spec.compile()

    def opt(m, **kw):
        for k, v in kw.items():
            setattr(m.opt, k, v)
        return m

    dsbl = mujoco.mjtDisableBit
    return {
        "as_built": built(),
        "fused": built(fuse=True),
        "no_arm_lim": built(arm_limits=False),
        "fused_no_arm_lim": built(fuse=True, arm_limits=False),
        "iter1": opt(built(), iterations=1, ls_iterations=1),
        "cg": opt(built(), solver=mujoco.mjtSolver.mjSOL_CG),
        "elliptic": opt(built(), cone=mujoco.mjtCone.mjCONE_ELLIPTIC),
        "iter5": opt(built(), iterations=5),
        "ls3": opt(built(), ls_iterations=3),
        "tol1e-6": opt(built(), tolerance=1e-6),
        "no_contact": opt(built(), disableflags=int(dsbl.mjDSBL_CONTACT)),
        "no_constr": opt(built(), disableflags=int(dsbl.mjDSBL_CONSTRAINT)),
        "rigid_arms": built(fuse=True, arm_joints=False),
    }


def joint_columns(m: mujoco.MjModel, ref: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """Where m's qpos and qvel entries sit in ref's (the same joints by name; m may lack some of ref's)."""
    qpos, qvel = [], []
    for j in range(m.njnt):
        r = ref.joint(m.joint(j).name).id
        nq = {0: 7, 1: 4}.get(int(m.jnt_type[j]), 1)
        nv = {0: 6, 1: 3}.get(int(m.jnt_type[j]), 1)
        qpos += range(ref.jnt_qposadr[r], ref.jnt_qposadr[r] + nq)
        qvel += range(ref.jnt_dofadr[r], ref.jnt_dofadr[r] + nv)
    return np.array(qpos, dtype=int), np.array(qvel, dtype=int)


def main() -> None:
    p = cli.OneLineParser(description=__doc__.splitlines()[0])  # bad input: one line, exit 2
    p.add_argument("--task", default="bi_reorient", choices=envs.task_names())
    p.add_argument("--num-envs", type=cli.positive_int, default=8192)
    p.add_argument("--warmup", type=cli.positive_int, default=5, help="random-action env steps before timing")
    p.add_argument("--repeats", type=cli.positive_int, default=3)
    p.add_argument("--only", help="comma-separated variant names (default: all)")
    p.add_argument("--set", dest="settings", action="append", type=cli.key_value, default=[], metavar="KEY=VALUE",
                   help="env config key, as train's --set; repeatable")
    p.add_argument("--json")
    args = p.parse_args()
    try:
        overrides = resolve.resolve(args.task, settings=args.settings, env={"tactile_enabled": False}, env_only=True).env_overrides
    except (cli.UsageError, resolve.ConfigError) as e:
        p.error(str(e))
    env = envs.make(args.task, worlds=args.num_envs, **overrides)
    chosen = variants(env.scene_config)
    if args.only:
        names = [v.strip() for v in args.only.split(",") if v.strip()]
        unknown = sorted(set(names) - set(chosen))
        if unknown:
            p.error(f"unknown variant(s) {', '.join(unknown)}; choose from {', '.join(chosen)}")
        chosen = {k: v for k, v in chosen.items() if k in names or k == "as_built"}
    n, n_sub = args.num_envs, env.n_substeps

    def warm(state, key):
        def body(s, k):
            return jax.vmap(env.step)(s, jax.random.uniform(k, (n, env.action_size), minval=-1, maxval=1)), None
        return jax.lax.scan(body, state, jax.random.split(key, args.warmup))[0]

    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    start = jax.jit(warm)(state, jax.random.PRNGKey(1)).pipeline_state
    qpos, qvel, ctrl = start.qpos, start.qvel, start.ctrl
    rows, ref = [], None
    as_built = chosen["as_built"]
    for name, m in chosen.items():
        mx = mjx.put_model(m)
        iq, iv = joint_columns(m, as_built)
        d = jax.vmap(lambda q, v, c: mjx.make_data(m).replace(qpos=q[iq], qvel=v[iv], ctrl=c[:m.nu]))(qpos, qvel, ctrl)
        f = jax.jit(jax.vmap(lambda d: physics_steps(mx, d, d.ctrl, n_sub)))
        t0 = time.time()
        end = jax.block_until_ready(f(d))
        compile_s = time.time() - t0
        times = []
        for _ in range(args.repeats):
            t = time.time()
            jax.block_until_ready(f(d))
            times.append(time.time() - t)
        q = np.full((n, as_built.nq), np.nan)
        q[:, iq] = np.asarray(end.qpos)  # as_built's layout; joints the variant lacks stay NaN
        ref = q if ref is None else ref
        finite = np.isfinite(q[:, iq]).all(axis=1)
        nefc = int(mjx.make_data(m)._impl.efc_J.shape[0])  # mjx 3.17 keeps the JAX backend's arrays in _impl
        row = dict(variant=name, num_envs=n, substeps=n_sub, nbody=m.nbody, nv=m.nv, nefc=nefc,
                   substeps_per_s=n * n_sub / min(times), env_steps_per_s_physics=n / min(times),
                   compile_s=compile_s, nonfinite_worlds=int((~finite).sum()),
                   max_dqpos_vs_as_built=float(np.nanmax(np.abs(q - ref)[finite][:, iq])) if finite.any() else None)
        rows.append(row)
        print(f"{name:>18}: {row['substeps_per_s'] / 1e6:6.3f} M substeps/s, {row['env_steps_per_s_physics']:>9,.0f}"
              f" env steps/s (physics only), nv {m.nv}, nefc {row['nefc']}, nbody {row['nbody']}, max |dqpos| "
              f"{row['max_dqpos_vs_as_built']}, non-finite worlds {row['nonfinite_worlds']}, compile {compile_s:.1f} s",
              flush=True)
    out = dict(device=jax.local_devices()[0].device_kind, jax=jax.__version__, task=args.task,
               overrides={k: v for k, v in overrides.items()}, rows=rows)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()
