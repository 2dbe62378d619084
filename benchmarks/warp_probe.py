"""Probe (not a test): can a task env run on MuJoCo Warp through MJX (impl="warp"), how fast against the JAX
impl, and how close is its physics? Needs warp-lang importable (mujoco-mjx 4.1 pins 1.19.0, 3.17 pins 1.18.0).

    PYTHONPATH=/tmp/warp_site:. python benchmarks/warp_probe.py --num-envs 64 --steps 20
    python benchmarks/warp_probe.py --impl warp --num-envs 4096 --steps 50 --set arm_drive=cartesian
    python benchmarks/warp_probe.py --compare-steps 0 ...           # throughput only

Throughput as bitouch_mjx.bench: a jitted scan of --steps vmapped env steps (each env step = n_substeps mjx.step
calls) with uniform random actions; the first run (compile + run) is reported apart, then the best of --repeats.
Agreement: a jax env and a warp env with the same config are reset with the same keys and stepped with the same
actions for --compare-steps env steps; printed per step are the largest differences over --compare-envs worlds
(arm joints in rad, object position and skin-core deflection in mm, object orientation in rad, TCP sites in mm),
plus the kinematics fields after reset and an xfrc_applied push on the object. Warp keeps one contact buffer
for all worlds: warp_naconmax defaults to --contacts-per-world x num_envs; an overflow (nacon > naconmax drops
contacts) is reported. Prints one JSON document at the end (and writes it with --json).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bitouch_mjx.envs import base as env_base  # noqa: E402
from bitouch_mjx.ppo import cli  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="bi_reorient")
    p.add_argument("--impl", default="jax,warp", help="comma-separated: jax, warp (default both)")
    p.add_argument("--num-envs", type=cli.positive_int, default=64)
    p.add_argument("--steps", type=cli.positive_int, default=20, help="env steps per env per timed run")
    p.add_argument("--repeats", type=cli.positive_int, default=2)
    p.add_argument("--compare-steps", type=int, default=5, help="env steps of the jax/warp agreement check (0: skip)")
    p.add_argument("--compare-envs", type=cli.positive_int, default=8)
    p.add_argument("--contacts-per-world", type=cli.positive_int, default=env_base.WARP_CONTACTS_PER_WORLD,
                   help="warp_naconmax = this x worlds unless --set warp_naconmax=...")
    p.add_argument("--images", choices=("off", "on"), default="off", help="tactile images (default off)")
    p.add_argument("--set", dest="settings", action="append", type=cli.key_value, default=[], metavar="KEY=VALUE",
                   help="env config key (as bench/train --set); repeatable")
    p.add_argument("--json", dest="json_path", type=Path)
    return p


def make_env(task, impl, num_envs, args, overrides):
    from bitouch_mjx import envs

    o = dict(overrides, impl=impl)
    o.setdefault("warp_contacts_per_world", args.contacts_per_world)
    # The env silences Warp's iteration-cap printfs; overflows still print.
    return envs.make(task, worlds=num_envs, **o)


def nacon_report(env, state):
    if not getattr(env, "_warp", False):
        return {}
    d = state.pipeline_state._impl
    return dict(nacon=int(d.nacon.max()), naconmax=int(d.naconmax), overflow=bool(int(d.nacon.max()) > int(d.naconmax)))


def bench(env, task, num_envs, steps, repeats, overrides):
    """bitouch_mjx.bench's row for this env, with Warp's contact count and physics steps/s."""
    from bitouch_mjx import bench as bench_lib

    row = bench_lib.bench_env(task, num_envs, steps, repeats, overrides, env=env,
                              extra=lambda state: nacon_report(env, state))
    return dict(row, physics_steps_per_s=row["env_steps_per_s"] * row["substeps"])


def compare(envs, n, k_steps):
    """Largest jax-vs-warp differences per env step over n worlds, same reset keys and actions."""
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    from bitouch_mjx.models.sim import physics_steps

    ej, ew = envs["jax"], envs["warp"]
    keys = jax.random.split(jax.random.PRNGKey(7), n)
    sj = jax.jit(jax.vmap(ej.reset))(keys)
    sw = jax.jit(jax.vmap(ew.reset))(keys)
    out = dict(worlds=n, object_size_m=np.asarray(sj.info["object"].size).round(4).tolist())
    fields = ("qpos", "xpos", "xmat", "geom_xpos", "geom_xmat", "site_xpos", "site_xmat")
    out["reset_max_abs_diff"] = {
        f: float(jnp.max(jnp.abs(getattr(sj.pipeline_state, f) - getattr(sw.pipeline_state, f)))) for f in fields}
    obj_q = np.asarray(ej._obj_qpos)[:, None] + np.arange(7)
    core = np.asarray(ej._core_qpos).reshape(-1)
    arm = np.setdiff1d(np.arange(ej.mj_model.nq), np.concatenate([obj_q.reshape(-1), core]))

    def qdiff(qa, qb):
        qa, qb = np.asarray(qa, np.float64), np.asarray(qb, np.float64)
        dot = np.clip(np.abs(np.sum(qa[:, obj_q[:, 3:]] * qb[:, obj_q[:, 3:]], -1)), 0.0, 1.0)
        return dict(
            arm_joint_rad=float(np.max(np.abs(qa[:, arm] - qb[:, arm]))),
            object_pos_mm=float(1e3 * np.max(np.linalg.norm(qa[:, obj_q[:, :3]] - qb[:, obj_q[:, :3]], axis=-1))),
            object_rot_rad=float(np.max(2.0 * np.arccos(dot))),
            core_mm=float(1e3 * np.max(np.abs(qa[:, core] - qb[:, core]))))

    # C MuJoCo (float64) as the reference: each world's reset state, the jax env's ctrl of each step.
    cm = [ej.to_mujoco(jax.tree.map(lambda x, i=i: x[i], sj)) for i in range(n)]

    def c_step(ctrl):
        for i, (m, d) in enumerate(cm):
            d.ctrl[:] = ctrl[i]
            for _ in range(ej.n_substeps):
                mujoco.mj_step(m, d)
        return np.stack([d.qpos.copy() for _, d in cm])

    acts = jax.random.uniform(jax.random.PRNGKey(8), (k_steps, n, int(ej.action_size)), minval=-1.0, maxval=1.0)
    stepj, stepw = jax.jit(jax.vmap(ej.step)), jax.jit(jax.vmap(ew.step))
    per_step = []
    a, b = sj, sw
    for k in range(k_steps):
        a, b = stepj(a, acts[k]), stepw(b, acts[k])
        qc = c_step(np.asarray(a.pipeline_state.ctrl, np.float64))
        pa, pb = a.pipeline_state, b.pipeline_state
        per_step.append(dict(
            warp_vs_jax=dict(qdiff(pa.qpos, pb.qpos),
                             tcp_site_mm=float(1e3 * jnp.max(jnp.abs(pa.site_xpos - pb.site_xpos))),
                             ctrl=float(jnp.max(jnp.abs(pa.ctrl - pb.ctrl))),
                             reward=float(jnp.max(jnp.abs(a.reward - b.reward)))),
            jax_vs_c=qdiff(pa.qpos, qc), warp_vs_c=qdiff(pb.qpos, qc),
            unstable_jax_warp=(float(a.metrics["unstable"].sum()), float(b.metrics["unstable"].sum()))))
    out["per_step"] = per_step
    moved = jnp.linalg.norm(a.pipeline_state.qpos[:, obj_q[:, :3]] - sj.pipeline_state.qpos[:, obj_q[:, :3]], axis=-1)
    out["object_moved_mm_jax"] = float(1e3 * jnp.max(moved))
    ncon_j = jnp.sum(a.pipeline_state._impl.contact.dist < 0, axis=-1)
    out["contacts_jax_dist_lt_0"] = np.asarray(ncon_j).tolist()
    out["ncon_c"] = [int(d.ncon) for _, d in cm]
    out["nacon_warp"] = int(b.pipeline_state._impl.nacon.max())

    # xfrc_applied: 3 N along +x on the object for the first 3 of 10 substeps, ctrl held at the reset targets
    # (C MuJoCo: the object slides 136.38 mm in every world).
    def pushed(env, s, force):
        def one(s):
            model = env._model(s.info)
            d = s.pipeline_state
            xfrc = jnp.zeros_like(d.xfrc_applied).at[jnp.asarray(env._obj_bodies), 0].set(force)
            d = physics_steps(model, d.replace(xfrc_applied=xfrc), env.controller.servo_targets(s.info["target"]),
                              env.n_substeps, 3)
            return d.qpos[obj_q[:, :3]], d.xfrc_applied
        return jax.jit(jax.vmap(one))(s)

    def pushed_c(force):
        dx = []
        for i in range(n):
            m, d = ej.to_mujoco(jax.tree.map(lambda x: x[i], sj))
            d.ctrl[:] = np.asarray(ej.controller.servo_targets(sj.info["target"][i]))
            x0 = d.qpos[obj_q[:, 0]].copy()
            for k in range(ej.n_substeps):
                d.xfrc_applied[:] = 0.0
                if k < 3:
                    d.xfrc_applied[ej._obj_bodies, 0] = force
                mujoco.mj_step(m, d)
            dx.append(1e3 * (d.qpos[obj_q[:, 0]] - x0))
        return np.concatenate(dx).round(3).tolist()

    def dx_mm(p, s):
        return (1e3 * (p[..., 0] - s.pipeline_state.qpos[:, obj_q[:, 0]])).reshape(-1).round(3).tolist()

    res = {}
    for force in (0.0, 3.0):
        (pj, xj), (pw, xw) = pushed(ej, sj, force), pushed(ew, sw, force)
        res[f"{force:g}N"] = dict(
            object_dx_mm_c=pushed_c(force), object_dx_mm_jax=dx_mm(pj, sj), object_dx_mm_warp=dx_mm(pw, sw),
            max_pos_diff_mm=float(1e3 * jnp.max(jnp.abs(pj - pw))),
            xfrc_zeroed_after=(float(jnp.abs(xj).max()), float(jnp.abs(xw).max())))
    out["xfrc_push"] = res
    return out


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    impls = [s.strip() for s in args.impl.split(",") if s.strip()]
    if not impls or any(i not in ("jax", "warp") for i in impls):
        print(f"--impl: choose from jax, warp (got {args.impl!r})", file=sys.stderr)
        return 2
    with cli.quiet_stdout():
        import jax

        from bitouch_mjx.ppo import driver, resolve
    if "warp" in impls:
        import warp as wp

        wp.config.quiet = True  # warp <= 1.18: no banner or per-module load lines; 1.19 has log_level
        if hasattr(wp, "LOG_WARNING"):
            wp.config.log_level = wp.LOG_WARNING
    cli.use_compilation_cache()
    base = {"tactile_enabled": args.images == "on"}
    overrides = resolve.resolve(args.task, settings=args.settings, env=base, env_only=True).env_overrides
    out = dict(task=args.task, overrides=overrides, backend=jax.default_backend(),
               devices=[str(d) for d in jax.local_devices()], versions=driver.versions(), bench=[])
    for impl in impls:
        t = time.time()
        env = make_env(args.task, impl, args.num_envs, args, overrides)
        build_s = time.time() - t
        try:
            row = dict(impl=impl, env_build_s=build_s,
                       **bench(env, args.task, args.num_envs, args.steps, args.repeats, overrides))
        except Exception as e:  # noqa: BLE001 - report and go on
            row = dict(impl=impl, ok=False, error=f"{type(e).__name__}: {e}".splitlines()[0])
        out["bench"].append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    if args.compare_steps > 0 and set(impls) == {"jax", "warp"}:
        n = args.compare_envs
        envs = {i: make_env(args.task, i, n, args, overrides) for i in ("jax", "warp")}
        out["agreement"] = compare(envs, n, args.compare_steps)
    text = json.dumps(out, indent=1)
    print(text)
    if args.json_path is not None:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
