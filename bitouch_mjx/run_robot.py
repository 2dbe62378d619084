"""Run an exported policy on the two MG400s, or first against the simulator or two fake controllers.

    python -m bitouch_mjx.run_robot --policy bi_reorient.npz --sim --log sim.npz        # the simulator
    python -m bitouch_mjx.run_robot --policy bi_reorient.npz --no-gan --goal-angle-deg 60 --fake-arms
    python -m bitouch_mjx.run_robot --policy bi_reorient.npz --gan runs/gan --goal-angle-deg 60 --log real.npz

On the robot (docs/robot.md) each arm's TCP must already be inside the task's workspace; the start-up
checks (deploy.mg400.MG400.prepare: ClearError, Continue, EnableRobot with the TacTip's payload, user and
tool frame 0, the speed factor, then a packet showing the arm enabled, idle, in frames 0/0 and inside its
workspace) run before the first move, and each failure is one line naming the arm. The run stops at the
task's success or failure, after --steps, when an arm strays from its target, on Ctrl-C, SIGTERM or any
error or lost link; whatever stopped it, both arms then get ResetRobot (stop and clear the queue) within a
bounded time, and --log holds every step taken. --fake-arms rehearses that whole path (client, start-up
checks, loop, stop) against two fake controllers on 127.0.0.1 with blank tactile images; --fake-fault
injects one fault into arm2's controller at its 5th move, to see how a run ends. --sim runs the simulated
episode `--seed` draws (its own goal) and prints the simulator's truth beside what the loop saw; with --gan
it also rehearses the real-to-sim translation: each sim image becomes a fake TacTip camera frame
(deploy.pairs.FakeCamera, as collect_pairs --sim makes them), preprocessed, and the GAN translates it. With
--tracker (deploy.aruco, an overhead camera on ArUco markers) the goals advance on the measured objects
instead of the TCPs' estimate.
"""
from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path

import numpy as np

from bitouch_mjx.ppo import cli

PROG = "python -m bitouch_mjx.run_robot"
# The settings that decide what an action does and what the policy sees: a policy runs only with its own.
CONTROL_KEYS = ("ctrl_dt_s", "max_speed_mps", "max_yaw_rate_radps", "base_spacing_m", "lift_speed_mps", "image_mode",
                "image_size")
TRACKING_LIMIT = (5.0, 5.0)  # mm, degrees: a measured TCP this far from its target stops the run
ARM_HOSTS = ("192.168.1.6", "192.168.2.6")  # the controllers' LAN1 and LAN2 defaults, one arm on each
FAKE_FAULT_AT_MOVE = 5


def build_parser() -> cli.OneLineParser:
    p = cli.OneLineParser(prog=PROG, description="Run an exported policy (export_policy's .npz) in the 10 Hz loop.")
    p.add_argument("--policy", required=True, type=Path, help="the exported policy (.npz)")
    p.add_argument("--sim", action="store_true", help="run against the simulator instead of the arms")
    p.add_argument("--seed", type=int, default=None, help="--sim: the episode's draw (default 0)")
    p.add_argument("--objects", choices=("estimate", "true"), default=None,
                   help="--sim: advance the goals on the TCPs' object estimate (as on the robot, the default) or the truth")
    p.add_argument("--steps", type=int, default=None, help="most control steps (default: the episode length)")
    p.add_argument("--log", type=Path, default=None, help="write every step to this .npz")
    p.add_argument("--gan", type=Path, default=None, help="the real-to-sim generator (train_gan's --out)")
    p.add_argument("--no-gan", action="store_true", help="feed the preprocessed real images to the policy as they are")
    p.add_argument("--goal-angle-deg", type=float, default=None, help="bi_reorient: the goal angle (signed)")
    p.add_argument("--path", default=None, help="bi_push: linear:SLOPE or sinusoidal:AMPLITUDE_MM")
    p.add_argument("--z0-mm", type=float, default=None, help="bi_lift: the object's centre height (task frame)")
    p.add_argument("--arm1", default=None, help=f"arm1's controller address (default {ARM_HOSTS[0]})")
    p.add_argument("--arm2", default=None, help=f"arm2's controller address (default {ARM_HOSTS[1]})")
    p.add_argument("--fake-arms", action="store_true",
                   help="rehearse the robot path against two fake controllers on 127.0.0.1 (blank tactile images)")
    p.add_argument("--fake-fault", default=None, metavar="KIND",
                   help="--fake-arms: inject this fault into arm2's controller at its 5th move (one of: "
                        "close, feedback_stop, truncated, corrupt, unaligned, bad_length, nan, stale, lag, alarm, "
                        "late_reply, no_reply)")
    p.add_argument("--servo-p", action="store_true",
                   help="stream ServoP instead of queued MovL, for a controller that has it (the MG400's guide "
                        "does not; checked once at connection)")
    p.add_argument("--payload-kg", type=float, default=None,
                   help="EnableRobot's payload (default: the scene's TacTip and mount, 0.2 kg)")
    p.add_argument("--payload-centre-mm", default=None, metavar="X,Y,Z",
                   help="the payload's centre of mass in the flange frame (default: the scene's, -30,0,-60)")
    p.add_argument("--camera1", default="0", help="arm1's TacTip camera (OpenCV index or device path)")
    p.add_argument("--camera2", default="1", help="arm2's TacTip camera")
    p.add_argument("--tracker", type=Path, default=None,
                   help="an overhead ArUco tracker's config (.json, see deploy.aruco): the goals advance, and the "
                        "run ends, on the objects it measures instead of the TCPs' estimate")
    return p


def check_args(args) -> None:
    if not args.policy.exists():
        raise cli.UsageError(f"--policy {args.policy}: no such file")
    if args.policy.suffix != ".npz" or not args.policy.is_file():
        raise cli.UsageError(f"--policy must be an exported .npz file, not {args.policy}")
    if args.steps is not None and args.steps <= 0:
        raise cli.UsageError(f"--steps must be positive, got {args.steps}")
    if args.log is not None:
        if args.log.suffix != ".npz":
            raise cli.UsageError(f"--log must end in .npz, not {args.log.name!r}")
        if args.log.exists():
            raise cli.UsageError(f"{args.log} exists; not overwriting it")
        if not args.log.absolute().parent.is_dir():
            raise cli.UsageError(f"--log's folder {args.log.absolute().parent} does not exist")
    goals_given = any(v is not None for v in (args.goal_angle_deg, args.path, args.z0_mm))
    if args.sim:
        if args.no_gan:
            raise cli.UsageError("--sim feeds the simulator's own images: no --no-gan (--gan rehearses the "
                                 "translation on fake camera frames)")
        if goals_given:
            raise cli.UsageError("--sim runs the simulated episode's own goal: no goal flags")
    else:
        if (args.gan is None) == (not args.no_gan):
            raise cli.UsageError("on the robot, give --gan DIR (or --no-gan to run without the translation)")
        if args.seed is not None or args.objects is not None:
            raise cli.UsageError("--seed and --objects are for --sim runs")
    if args.tracker is not None and args.sim:
        raise cli.UsageError("--tracker is for the robot; --sim --objects true uses the simulator's own poses")
    if args.fake_arms and (args.sim or args.arm1 or args.arm2):
        raise cli.UsageError("--fake-arms replaces the arms: no --sim, --arm1 or --arm2")
    if args.fake_fault is not None:
        from bitouch_mjx.deploy.fake_mg400 import FAULTS

        if not args.fake_arms:
            raise cli.UsageError("--fake-fault is for --fake-arms")
        if args.fake_fault not in FAULTS:
            raise cli.UsageError(f"--fake-fault must be one of {', '.join(FAULTS)}, not {args.fake_fault!r}")
    if args.sim and (args.servo_p or args.payload_kg is not None or args.payload_centre_mm is not None):
        raise cli.UsageError("--servo-p and --payload-* are for the arms, not --sim")
    if args.payload_kg is not None and not 0.0 <= args.payload_kg <= 0.5:
        raise cli.UsageError(f"--payload-kg must be within the MG400's 0..0.5 kg, not {args.payload_kg}")
    if args.payload_centre_mm is not None:
        payload_centre(args)


def payload_centre(args) -> tuple[float, float, float] | None:
    if args.payload_centre_mm is None:
        return None
    try:
        centre = tuple(float(v) for v in args.payload_centre_mm.split(","))
    except ValueError:
        centre = ()
    if len(centre) != 3 or not all(np.isfinite(centre)) or max(abs(c) for c in centre) > 500:
        raise cli.UsageError(f"--payload-centre-mm must be X,Y,Z in mm within ±500, not {args.payload_centre_mm!r}")
    return centre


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


def _same(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return str(a) == str(b)
    return bool(np.allclose(np.asarray(a, float), np.asarray(b, float)))


def policy_env(policy):
    """The env the policy was trained in (as evaluate rebuilds it), refused if its observation or control
    settings are no longer the policy's."""
    from bitouch_mjx import envs
    from bitouch_mjx.ppo import checkpoint

    try:
        env = envs.make(policy.task, worlds=1, **checkpoint.run_env_overrides(policy.config))
    except KeyError:
        raise cli.UsageError(f"the policy's task {policy.task!r} is not known here") from None
    except ValueError as e:
        raise cli.UsageError(f"cannot rebuild the policy's env: {e}") from None
    trained = checkpoint.with_current_names(policy.config).get("env_config", {})
    for key in CONTROL_KEYS:
        if key in trained and key in env.config and not _same(env.config[key], trained[key]):
            raise cli.UsageError(f"{key} is {env.config[key]} here but {trained[key]} in the policy's training")
    size = env.observation_size["proprio"][-1]
    if size != policy.proprio_size:
        raise cli.UsageError(f"the env's proprio has {size} values, the policy takes {policy.proprio_size}")
    return env


def build_loop(args, policy, env, opened: list):
    """The loop and its rig; hardware opened is appended to `opened` (closed by the caller)."""
    from bitouch_mjx.deploy import goals, loop, rigs
    from bitouch_mjx.deploy.arms import ArmBridge
    from bitouch_mjx.deploy.camera import CameraConfig, TactileCamera

    bridge = ArmBridge(env)
    if args.sim:
        rig = rigs.SimRig(bridge, seed=args.seed or 0)
        factory = lambda tcp: goals.from_episode(env, rig.reset_info, tcp, rig.objects())  # noqa: E731
        objects = (lambda tcp, tracker: rig.objects()) if args.objects == "true" else None
        translate = None
        if args.gan is not None:  # the sim images as a TacTip camera would show them, then translated back
            from bitouch_mjx.deploy.pairs import fake_camera_images

            translate = load_gan(args.gan, int(env.config.image_size), "the policy's images are")
            rig.images = fake_camera_images(rig.images, int(env.config.image_size), seed=args.seed or 0)
        return loop.ControlLoop(policy, bridge, rig, factory, translate=translate, objects=objects, period_s=0.0), rig
    goal = goal_arguments(args, policy.task)
    rest = np.asarray(env.rest_tcp_task)
    try:  # the goal checked against the policy's training before any hardware is touched
        n_objects = len(goals.start(env, rest, **goal).estimate(rest))
    except ValueError as e:
        raise cli.UsageError(str(e)) from None
    objects = None
    if args.tracker is not None:
        objects = open_tracker(args.tracker, env.task, n_objects)
        opened.append(objects)
    translate = None if args.gan is None else load_gan(args.gan, CameraConfig().size, "the cameras give")
    from bitouch_mjx.deploy import mg400

    hosts = [args.arm1 or ARM_HOSTS[0], args.arm2 or ARM_HOSTS[1]]
    ports = [(mg400.DASHBOARD_PORT, mg400.MOTION_PORT, mg400.FEEDBACK_PORT)] * 2
    if args.fake_arms:
        from bitouch_mjx.deploy.fake_mg400 import FakeProcess

        faults = [None, None if args.fake_fault is None else (args.fake_fault, FAKE_FAULT_AT_MOVE)]
        for pose, fault in zip(bridge.dobot_poses(env.rest_tcp), faults):  # each arm at its rest pose
            opened.append(FakeProcess(pose, fault))
        hosts, ports = ["127.0.0.1"] * 2, [fake.ports for fake in opened[-2:]]
    motion = mg400.Motion(servo_p=args.servo_p)
    arms = []
    for arm, host, port, box in zip((1, 2), hosts, ports, rigs.dobot_limits(bridge)):
        arms.append(mg400.MG400(host, limits_mm=box, name=f"arm{arm} ({host})", motion=motion, ports=port))
        opened.append(arms[-1])
    if args.fake_arms:
        cameras = [rigs.BlankCameras(CameraConfig().size) for _ in range(2)]
    else:
        cameras = []
        for arm, source in enumerate((args.camera1, args.camera2), 1):
            cameras.append(TactileCamera(int(source) if source.isdigit() else source, background=True,
                                         name=f"arm{arm}'s TacTip camera {source!r}"))
            opened.append(cameras[-1])
    rig = rigs.RealRig(arms, cameras)
    kg, centre = rigs.sensor_payload(env.mj_model)
    rig.prepare(kg if args.payload_kg is None else args.payload_kg, payload_centre(args) or centre)
    return loop.ControlLoop(policy, bridge, rig, loop.tracker_factory(env, objects, **goal), translate=translate,
                            objects=objects, period_s=float(env.config.ctrl_dt_s), max_tracking_error=TRACKING_LIMIT), rig


def load_gan(path: Path, size: int, what: str):
    """The generator at `path` as a translate function for the loop; UsageError if unreadable or not size²."""
    from absl import logging as absl_logging

    from bitouch_mjx.deploy import gan as gan_lib

    absl_logging.set_verbosity(absl_logging.ERROR)  # Orbax warns on stderr before a failed restore
    try:
        params, gan_config = gan_lib.load(path)
    except Exception as e:  # noqa: BLE001 - a missing, partial or foreign folder: one line
        raise cli.UsageError(f"cannot read the GAN at {path}: {e}") from None
    if gan_config.image_size != size:
        raise cli.UsageError(f"the GAN at {path} takes {gan_config.image_size}² images; {what} {size}²")
    return lambda images: gan_lib.translate(params, gan_config, images)


def open_tracker(path: Path, task: str, n_objects: int):
    """The overhead tracker, its camera located; UsageError for a config that cannot be read or is not the task's."""
    from bitouch_mjx.deploy import aruco

    try:
        config = aruco.TrackerConfig.load(path)
    except ValueError as e:
        raise cli.UsageError(str(e)) from None
    if len(config.objects) != n_objects:
        raise cli.UsageError(f"{path} follows {len(config.objects)} object(s); {task} has {n_objects}")
    return aruco.ObjectTracker.open(config, background=True)


def close_all(opened: list) -> None:
    """Stop every arm not already asked to (both at once, bounded), then close every device opened, last
    first, each even if another's close fails (that is printed)."""
    from bitouch_mjx.deploy import mg400, rigs

    arms = [thing for thing in opened if isinstance(thing, mg400.MG400) and not thing.stop_tried]
    if arms:
        for note in rigs.stop_arms(arms):
            print(f"{PROG}: warning: {note}", file=sys.stderr)
    for thing in reversed(opened):
        try:
            thing.close()
        except Exception as e:  # noqa: BLE001 - the next device must still be closed
            print(f"{PROG}: warning: closing {type(thing).__name__}: {e}", file=sys.stderr)


class Stopped(KeyboardInterrupt):
    """SIGTERM or SIGHUP: stop as Ctrl-C does, so the log is written."""


def _stop(signum, frame):
    raise Stopped(signal.Signals(signum).name)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    opened: list = []
    # Python lets only the main thread set handlers; elsewhere (a notebook's worker thread) SIGTERM keeps its
    # own. Set before any arm connects, so that SIGTERM at any point still stops the arms.
    in_main = threading.current_thread() is threading.main_thread()
    previous = {s: signal.signal(s, _stop) for s in (signal.SIGTERM, signal.SIGHUP)} if in_main else {}
    try:
        return _run(args, opened)
    finally:
        if in_main:  # the last stop and the closing are short (bounded): let no signal cut them
            previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.SIG_IGN)
            for s in (signal.SIGTERM, signal.SIGHUP):
                signal.signal(s, signal.SIG_IGN)
        try:
            close_all(opened)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


def _run(args, opened: list) -> int:
    try:
        check_args(args)
        with cli.quiet_stdout():
            from bitouch_mjx.deploy import loop, numpy_policy
        try:
            policy = numpy_policy.NumpyPolicy.load(args.policy)
        except Exception as e:  # noqa: BLE001 - empty, truncated or foreign .npz: one line
            raise cli.UsageError(f"cannot read policy {args.policy}: {e}") from None
        cli.use_compilation_cache()
        env = policy_env(policy)
        control, rig = build_loop(args, policy, env, opened)
    except cli.UsageError as e:
        return cli.fail(PROG, str(e))  # main then stops and closes what was opened
    except (OSError, RuntimeError, ValueError, KeyboardInterrupt) as e:  # an arm or camera that does not answer,
        return 130 if isinstance(e, KeyboardInterrupt) else cli.fail(PROG, str(e))  # or a start-up check failed
    log = control.run(args.steps or int(env.config.episode_length))  # stops the rig whatever ends the run
    if args.log is not None:
        try:
            print(f"log: {loop.save_log(log, args.log)} ({len(log)} steps)")
        except OSError as e:
            cli.fail(PROG, f"cannot write the log {args.log}: {e}")
    source = ("the overhead tracker's object poses" if args.tracker is not None else
              "the simulator's true object poses" if args.objects == "true" else "the TCPs' object estimate")
    report(log, rig if args.sim else None, source)
    if isinstance(log.error, KeyboardInterrupt):
        return 130
    if log.error is not None:
        # Before the first step (the start check, the first pose) it is the set-up's fault: 2; later, 1.
        cli.fail(PROG, log.stopped_by)
        return 2 if len(log) == 0 and isinstance(log.error, ValueError) else 1
    return 0


def report(log, sim_rig=None, source: str = "the TCPs' estimate") -> None:
    """What stopped the run; the task's metrics on the object poses the loop used (`source`); against the
    simulator, those poses against its truth and its own episode's end."""
    steps = len(log)
    ms = 1e3 * float(np.median(log.compute_s)) if steps else 0.0
    read = "; the tracker read success" if log.success and not log.stopped_by.startswith("success") else ""
    print(f"{log.task}: {steps} steps, stopped by {log.stopped_by}{read}; {ms:.1f} ms of compute per step (median), "
          f"{log.overruns} steps over the period")
    if sim_rig is None and (log.stop_s or log.stop_notes):
        print(f"arms stopped (ResetRobot: stop and clear the queue) in {1e3 * log.stop_s:.0f} ms"
              + "".join(f"; not confirmed: {note}" for note in log.stop_notes))
    if not steps:
        return

    def metrics(m, names):
        return ", ".join(f"{k} {v:.2f}" for k, v in m.items() if k in names)

    caveat = "" if log.metrics_measured else " (not a measurement: the TCPs do not show this task's object)"
    print(f"the task's metrics on {source}: {metrics(log.metrics, log.metrics)}{caveat}")
    if source.startswith("the overhead tracker"):
        print("objects at the end, as the overhead tracker measured them (task frame): " + "; ".join(
            f"({1e3 * x:.1f}, {1e3 * y:.1f}, {1e3 * z:.1f}) mm, {np.rad2deg(yaw):.1f}°"
            for x, y, z, yaw in log.objects[-1]))
    if log.objects_missed:
        missed = np.asarray(log.objects_missed)
        held = int(np.count_nonzero(missed.max(axis=1)))
        print(f"the overhead tracker held a last pose (marker unseen) on {held} of {len(missed)} steps"
              + (f", at most {int(missed.max())} steps running" if held else ""))
    if sim_rig is None:
        return
    truth, seen = sim_rig.objects(), np.asarray(log.objects[-1])
    err_mm = 1e3 * float(np.max(np.linalg.norm(seen[:, :3] - truth[:, :3], axis=-1)))
    err_deg = float(np.rad2deg(np.max(np.abs((seen[:, 3] - truth[:, 3] + np.pi / 2) % np.pi - np.pi / 2))))
    print(f"object poses the loop used, at the end, against the simulator's truth: {err_mm:.1f} mm, {err_deg:.1f}° "
          "(yaw modulo a half turn)")
    if sim_rig.end_step is None:
        print(f"simulator: its episode had not ended by step {steps}; now "
              f"{metrics(sim_rig.metrics, sim_rig.env.eval_metrics)}")
    else:
        print(f"simulator: its episode ended at step {sim_rig.end_step}: "
              f"{metrics(sim_rig.end_metrics, sim_rig.env.eval_metrics)}")


if __name__ == "__main__":
    sys.exit(main())
