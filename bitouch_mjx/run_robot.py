"""Run an exported policy on the two MG400s, or first against the simulator with the same loop.

    python -m bitouch_mjx.run_robot --policy bi_reorient.npz --sim --log sim.npz       # dry run, no hardware
    python -m bitouch_mjx.run_robot --policy bi_reorient.npz --gan runs/gan --goal-angle-deg 60 --log real.npz

On the robot the arms must be enabled and their TCPs already inside the task's workspace (MovL them to the
start pose); the run stops at the task's success, after --steps, on Ctrl-C or on any error, and --log
then holds every step taken. --sim runs the simulated episode `--seed` draws (its own goal) and prints the
task's metrics from the simulator's truth beside what the loop saw.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from bitouch_mjx.ppo import cli

PROG = "python -m bitouch_mjx.run_robot"


def build_parser() -> cli.OneLineParser:
    p = cli.OneLineParser(prog=PROG, description="Run an exported policy (export_policy's .npz) in the 10 Hz loop.")
    p.add_argument("--policy", required=True, type=Path, help="the exported policy (.npz)")
    p.add_argument("--sim", action="store_true", help="run against the simulator instead of the arms")
    p.add_argument("--seed", type=int, default=0, help="--sim: the episode's draw")
    p.add_argument("--objects", choices=("estimate", "true"), default="estimate",
                   help="--sim: advance the goals on the TCPs' object estimate (as on the robot) or the truth")
    p.add_argument("--steps", type=int, default=None, help="most control steps (default: the episode length)")
    p.add_argument("--log", type=Path, default=None, help="write every step to this .npz")
    p.add_argument("--gan", type=Path, default=None, help="the real-to-sim generator (train_gan's --out)")
    p.add_argument("--no-gan", action="store_true", help="feed the preprocessed real images to the policy as they are")
    p.add_argument("--goal-angle-deg", type=float, default=None, help="bi_reorient: the goal angle (signed)")
    p.add_argument("--path", default=None, help="bi_push: linear:SLOPE or sinusoidal:AMPLITUDE_MM")
    p.add_argument("--z0-mm", type=float, default=None, help="bi_lift: the object's centre height (task frame)")
    p.add_argument("--arm1", default="192.168.1.6", help="arm1's controller address")
    p.add_argument("--arm2", default="192.168.2.6", help="arm2's controller address")
    p.add_argument("--camera1", default="0", help="arm1's TacTip camera (OpenCV index or device path)")
    p.add_argument("--camera2", default="1", help="arm2's TacTip camera")
    p.add_argument("--period-s", type=float, default=0.1, help="the control period on the robot")
    return p


def goal_arguments(args, task: str) -> dict:
    """The tracker's goal from the flags, for the task; UsageError for a missing or foreign one."""
    given = {"--goal-angle-deg": args.goal_angle_deg, "--path": args.path, "--z0-mm": args.z0_mm}
    own = {"bi_reorient": "--goal-angle-deg", "bi_push": "--path", "bi_lift": "--z0-mm"}.get(task)
    foreign = [k for k, v in given.items() if v is not None and k != own]
    if foreign:
        raise cli.UsageError(f"{foreign[0]} is not a {task} goal")
    if task == "bi_reorient":
        if args.goal_angle_deg is None:
            raise cli.UsageError("bi_reorient needs --goal-angle-deg")
        return dict(goal_angle=float(np.deg2rad(args.goal_angle_deg)))
    if task == "bi_push":
        kind, _, value = (args.path or "").partition(":")
        try:
            param = float(value) / (1e3 if kind == "sinusoidal" else 1.0)
        except ValueError:
            raise cli.UsageError("bi_push needs --path linear:SLOPE or --path sinusoidal:AMPLITUDE_MM") from None
        return dict(path=(kind, param))
    if task == "bi_lift" and args.z0_mm is not None:
        return dict(z0=args.z0_mm / 1e3)
    return {}


def check_args(args) -> None:
    if args.policy.suffix != ".npz" or not args.policy.is_file():
        raise cli.UsageError(f"--policy must be an exported .npz file, not {args.policy}")
    if args.steps is not None and args.steps <= 0:
        raise cli.UsageError(f"--steps must be positive, got {args.steps}")
    if args.log is not None and args.log.suffix != ".npz":
        raise cli.UsageError(f"--log must end in .npz, not {args.log.name!r}")
    if args.log is not None and args.log.exists():
        raise cli.UsageError(f"{args.log} exists; not overwriting it")
    if args.period_s <= 0:
        raise cli.UsageError(f"--period-s must be positive, got {args.period_s}")
    if args.sim and (args.gan is not None or args.no_gan):
        raise cli.UsageError("--sim feeds the simulator's own images: no --gan or --no-gan")
    if args.sim and any(v is not None for v in (args.goal_angle_deg, args.path, args.z0_mm)):
        raise cli.UsageError("--sim runs the simulated episode's own goal: no goal flags")
    if not args.sim and (args.gan is None) == (not args.no_gan):
        raise cli.UsageError("on the robot, give --gan DIR (or --no-gan to run without the translation)")
    if not args.sim and (args.seed != 0 or args.objects != "estimate"):
        raise cli.UsageError("--seed and --objects are for --sim runs")


def _camera(source: str):
    from bitouch_mjx.deploy.camera import TactileCamera

    return TactileCamera(int(source) if source.isdigit() else source)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_args(args)
        with cli.quiet_stdout():
            from bitouch_mjx.deploy import goals, loop, numpy_policy, rigs
            from bitouch_mjx.deploy.arms import ArmBridge
            from bitouch_mjx.ppo import registry
        try:
            policy = numpy_policy.NumpyPolicy.load(args.policy)
        except (OSError, ValueError, KeyError) as e:
            raise cli.UsageError(f"cannot read policy {args.policy}: {e}") from None
        goal = {} if args.sim else goal_arguments(args, policy.task)
    except cli.UsageError as e:
        return cli.fail(PROG, str(e))
    cli.use_compilation_cache()
    env = registry.make(policy.task, **policy.config.get("env_overrides", {}))
    bridge = ArmBridge(env)
    steps = args.steps or int(env.config.episode_length)
    opened = []
    try:
        if args.sim:
            rig = rigs.SimRig(env, seed=args.seed)
            factory = lambda tcp: goals.from_episode(env, rig.reset_info, tcp, rig.objects())  # noqa: E731
            objects = (lambda tcp, tracker: rig.objects()) if args.objects == "true" else None
            control = loop.ControlLoop(policy, bridge, rig, factory, objects=objects, period_s=0.0)
        else:
            from bitouch_mjx.deploy import gan as gan_lib
            from bitouch_mjx.deploy.mg400 import MG400

            translate = None
            if args.gan is not None:
                params, gan_config = gan_lib.load(args.gan)
                translate = lambda images: gan_lib.translate(params, gan_config, images)  # noqa: E731
            limits = rigs.dobot_limits(bridge)
            for host, box in ((args.arm1, limits[0]), (args.arm2, limits[1])):
                opened.append(MG400(host, limits_mm=box))
            cameras = [_camera(args.camera1), _camera(args.camera2)]
            opened += cameras
            rig = rigs.RealRig(opened[:2], cameras)
            control = loop.ControlLoop(policy, bridge, rig, loop.tracker_factory(env, **goal), translate=translate,
                                       period_s=args.period_s)
    except (ValueError, OSError, RuntimeError) as e:
        for thing in opened:
            thing.close()
        return cli.fail(PROG, str(e))
    rc = 0
    try:
        log = control.run(steps)
    except KeyboardInterrupt:
        log, rc = control.last_log, 130
    except ValueError as e:  # a start outside the workspace, a target past the limits
        log, rc = getattr(control, "last_log", None), cli.fail(PROG, str(e))
    except (OSError, RuntimeError) as e:  # the link to an arm or a camera
        cli.fail(PROG, str(e))
        log, rc = control.last_log, 1  # not the user's input: the link to the hardware failed
    finally:
        for thing in opened:
            thing.close()
    if log is not None:
        report(log, rig if args.sim else None)
        if args.log is not None:
            print(f"log: {loop.save_log(log, args.log)} ({len(log)} steps)")
    return rc


def report(log, sim_rig=None) -> None:
    steps = len(log)
    ms = 1e3 * float(np.median(log.compute_s)) if steps else 0.0
    print(f"{log.task}: {steps} steps, {'success' if log.success else 'no success'} ({log.stopped_by}); "
          f"{ms:.1f} ms of compute per step (median), {log.overruns} steps over the period")
    if sim_rig is None or not steps:
        return
    truth, seen = sim_rig.objects(), np.asarray(log.objects[-1])
    err_mm = 1e3 * float(np.max(np.linalg.norm(seen[:, :3] - truth[:, :3], axis=-1)))
    err_deg = float(np.rad2deg(np.max(np.abs((seen[:, 3] - truth[:, 3] + np.pi / 2) % np.pi - np.pi / 2))))
    print(f"object poses the loop used, at the end, against the simulator's truth: {err_mm:.1f} mm, {err_deg:.1f}° "
          "(yaw modulo a half turn)")
    names = sim_rig.env.eval_metrics

    def metrics(m):
        return ", ".join(f"{k} {v:.2f}" for k, v in m.items() if k in names)

    if sim_rig.end_step is None:
        print(f"simulator: its episode had not ended by step {steps}; now {metrics(sim_rig.metrics)}")
    else:
        print(f"simulator: its episode ended at step {sim_rig.end_step}: {metrics(sim_rig.end_metrics)}")


if __name__ == "__main__":
    sys.exit(main())
