"""The robot's control loop (deploy.loop), its goal trackers' object estimates (deploy.goals), the rigs and
the run_robot CLI: against fakes, by hand, and end to end against the simulator with a shipped policy."""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bitouch_mjx import envs, run_robot
from bitouch_mjx.deploy import arms, camera, fake_mg400, goals, loop, mg400, rigs
from bitouch_mjx.observation import TACTILE_KEY
from fake_capture import Capture

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def env():
    return envs.make("bi_reorient", image_size=8)


@pytest.fixture(scope="module")
def bridge(env):
    return arms.ArmBridge(env)


def pair_across(theta, half_length, z=0.05):
    """Task-frame TCPs either side of an object at the origin turned by theta (arm1 on its −y end)."""
    ends = np.array([[np.sin(theta), -np.cos(theta)], [-np.sin(theta), np.cos(theta)]]) * half_length
    yaw = np.array([theta + np.pi / 2, theta - np.pi / 2])
    return np.concatenate([ends, np.full((2, 1), z), yaw[:, None]], -1)


def test_a_held_objects_pose_is_read_from_the_two_tcps(env):
    tracker = goals.start(env, pair_across(0.0, 0.08), goal_angle=np.deg2rad(45))
    for theta in np.deg2rad([0.0, 20.0, -35.0, 80.0]):
        np.testing.assert_allclose(tracker.estimate(pair_across(theta, 0.08) + [0.01, -0.02, 0, 0]),
                                   [[0.01, -0.02, 0.05, theta]], atol=1e-9)


def test_the_push_and_gather_estimates_put_the_object_ahead_of_the_sensors():
    push = goals.start(envs.make("bi_push", image_size=8), np.zeros((2, 4)), path=("linear", 0.1))
    yaw = np.deg2rad(10.0)
    tcp = np.array([[0.0, -0.1, 0.03, yaw], [0.0, 0.1, 0.03, yaw]])
    # the bar (60 mm deep) 2 mm ahead of the skins: its centre 32 mm ahead of their midpoint
    np.testing.assert_allclose(push.estimate(tcp)[0], [0.032 * np.cos(yaw), 0.032 * np.sin(yaw), 0.03, yaw])
    gather = goals.start(envs.make("bi_gather", image_size=8), np.zeros((2, 4)))
    tcp = np.array([[-0.2, -0.05, 0.05, 0.0], [0.2, 0.05, 0.05, np.pi]])
    # each 60 mm cube 3 mm ahead of its sensor: centres 33 mm in from each TCP, along its heading
    np.testing.assert_allclose(gather.estimate(tcp)[:, :2], [[-0.167, -0.05], [0.167, 0.05]], atol=1e-12)


def test_goal_arguments_are_checked(env):
    with pytest.raises(ValueError, match="needs a goal angle"):
        goals.start(env, pair_across(0.0, 0.05))
    with pytest.raises(ValueError, match="outside the trained"):
        goals.start(env, pair_across(0.0, 0.05), goal_angle=np.deg2rad(120))
    with pytest.raises(ValueError, match="path must be one of"):
        goals.start(envs.make("bi_push", image_size=8), np.zeros((2, 4)), path=("circle", 1.0))


class FakeRig:
    """Arms that go exactly where they are sent; cameras that see one fixed 128² frame each."""

    def __init__(self, bridge, fail_at=None):
        self.bridge = bridge
        self.dobot = bridge.dobot_poses(bridge.env.rest_tcp)
        self.sent, self.fail_at = [], fail_at
        self.frame = np.zeros((2, 128, 128), np.float32)
        self.frame[0, :64] = 1.0  # arm1's top half pressed

    def poses(self):
        return self.dobot

    def images(self):
        return self.frame

    def act(self, action, dobot_targets):
        if self.fail_at is not None and len(self.sent) == self.fail_at:
            raise OSError("link to arm2 lost")
        self.sent.append(np.asarray(dobot_targets))
        self.dobot = np.asarray(dobot_targets)


class FakeClock:
    """Time that moves only while the (fake) policy computes and while the loop sleeps."""

    def __init__(self):
        self.now, self.slept = 0.0, []

    def __call__(self):
        return self.now

    def sleep(self, s):
        self.slept.append(s)
        self.now += s


def forward_policy(seen, clock=None, compute_s=0.0):
    def policy(obs):
        seen.append(obs)
        if clock is not None:
            clock.now += compute_s
        return np.array([1.0, 0, 0, 0, 0, 0])  # arm1 forward at full speed, arm2 still
    return policy


def test_the_loop_sends_the_policys_moves_and_gives_it_what_training_gave(env, bridge):
    seen, rig, clock = [], FakeRig(bridge), FakeClock()
    control = loop.ControlLoop(forward_policy(seen, clock, 0.03), bridge, rig,
                               loop.tracker_factory(env, goal_angle=np.deg2rad(30)), period_s=0.1, clock=clock,
                               sleep=clock.sleep)
    start = rig.dobot.copy()
    log = control.run(5)
    assert len(log) == 5 and log.stopped_by == "max_steps" and not log.success and log.error is None
    seen = seen[1:]  # the first call compiled everything without acting on it
    # 5 mm/s for 0.1 s a step: arm1's flange 0.5 mm further along its heading each step; arm2 stays
    heading = np.deg2rad(start[0, 3])
    for k, sent in enumerate(rig.sent, 1):
        np.testing.assert_allclose(sent[0], start[0] + [0.5 * k * np.cos(heading), 0.5 * k * np.sin(heading), 0, 0],
                                   atol=2e-3)
        np.testing.assert_allclose(sent[1], start[1], atol=2e-3)
    # The first observation is what env.reset's would be: the measured TCPs' features, then the goal
    # (subgoal 1 of 10 of 30°: cos 3°, sin 3°, and the goal angle)
    tcp = np.asarray(env.task_frame(bridge.tcp_world(start)))
    want = np.concatenate([np.asarray(arms.arm_features(tcp)), [np.cos(np.deg2rad(3)), np.sin(np.deg2rad(3)),
                                                                np.deg2rad(30)]])
    np.testing.assert_allclose(seen[0]["proprio"], want, atol=1e-6)
    # The 128² frames reach the policy area-averaged to the env's 8²: arm1's top half 1, the rest 0
    np.testing.assert_allclose(seen[0][TACTILE_KEY][0, :4], 1.0)
    np.testing.assert_allclose(seen[0][TACTILE_KEY][0, 4:], 0.0)
    np.testing.assert_allclose(seen[0][TACTILE_KEY][1], 0.0)
    # One step per 0.1 s: each wait is the period less the step's 30 ms of (fake) compute; the warm-up's
    # 30 ms came before the first tick
    np.testing.assert_allclose(clock.slept, 0.07, atol=1e-9)
    np.testing.assert_allclose(log.compute_s, 0.03, atol=1e-9)
    assert log.overruns == 0
    # Steps of 150 ms at a 100 ms period: each counted late, and each late act still followed by a whole
    # period before the next measurement (the arms never get less time than in training)
    clock = FakeClock()
    control = loop.ControlLoop(forward_policy([], clock, 0.15), bridge, FakeRig(bridge),
                               loop.tracker_factory(env, goal_angle=np.deg2rad(30)), clock=clock, sleep=clock.sleep)
    log = control.run(4)
    assert log.overruns == 4 and clock.slept == [0.1] * 4
    with pytest.raises(ValueError, match="finite"):
        loop.ControlLoop(forward_policy([]), bridge, FakeRig(bridge), None, period_s=float("nan"))


def _sure_tracker(env, tcp):
    tracker = goals.start(env, tcp, goal_angle=np.deg2rad(30))
    tracker.update = lambda tcp, objects: setattr(tracker, "success", True)
    return tracker


def test_the_loop_stops_at_the_trackers_success(env, bridge):
    # The object turns onto each subgoal in one step, then holds the last: 10 subgoals, success on
    # the 10th step of the hold (the env's rule), i.e. after 19 steps.
    def on_subgoal(tcp, tracker):
        k = tracker.info["subgoal"]
        return np.array([[0.0, 0.0, 0.05, tracker.info["goal_angle"] * k / env.config.n_subgoals]])

    control = loop.ControlLoop(lambda obs: np.zeros(6), bridge, FakeRig(bridge),
                               loop.tracker_factory(env, goal_angle=np.deg2rad(-60)), objects=on_subgoal, period_s=0.0)
    log = control.run(100)
    assert log.success and log.stopped_by == "success" and len(log) == 19
    np.testing.assert_allclose(log.proprio[-1][-3:], [np.cos(np.deg2rad(-60)), np.sin(np.deg2rad(-60)),
                                                     np.deg2rad(-60)], atol=1e-6)
    # A success read from the TCPs' estimate is marked as such
    control = loop.ControlLoop(lambda obs: np.zeros(6), bridge, FakeRig(bridge),
                               loop.tracker_factory(env, goal_angle=np.deg2rad(30)), period_s=0.0)
    control.tracker_factory = lambda tcp: _sure_tracker(env, tcp)
    log = control.run(5)
    assert log.stopped_by == "success (estimated)" and len(log) == 1


def test_the_log_keeps_which_steps_a_tracker_held_a_pose_on(env, bridge, tmp_path, capsys):
    class Holding:  # as aruco.ObjectTracker: `missed` counts the steps since its marker was last seen
        def __init__(self):
            self.gaps, self.missed = iter([0, 1, 2, 0, 1]), [0]

        def __call__(self, tcp, tracker):
            self.missed = [next(self.gaps)]
            return tracker.estimate(tcp)

    log = loop.ControlLoop(lambda obs: np.zeros(6), bridge, FakeRig(bridge),
                           loop.tracker_factory(env, goal_angle=np.deg2rad(30)), objects=Holding(), period_s=0.0).run(5)
    with np.load(loop.save_log(log, tmp_path / "log.npz")) as data:
        np.testing.assert_array_equal(data["objects_missed"], [[0], [1], [2], [0], [1]])
    run_robot.report(log, None, "the overhead tracker's object poses")
    assert "held a last pose (marker unseen) on 3 of 5 steps, at most 2 steps running" in capsys.readouterr().out
    # poses from elsewhere (the TCPs' estimate, the simulator's truth) are not held: nothing is logged
    log = loop.ControlLoop(lambda obs: np.zeros(6), bridge, FakeRig(bridge),
                           loop.tracker_factory(env, goal_angle=np.deg2rad(30)), period_s=0.0).run(2)
    assert log.arrays()["objects_missed"].size == 0


def test_an_estimated_gather_does_not_end_the_run_but_a_tracked_one_does():
    genv = envs.make("bi_gather", image_size=8)
    gbridge = arms.ArmBridge(genv)

    def touching(tcp, tracker=None):  # centres 40 mm apart: gathered (ε = 90 mm)
        return np.array([[-0.02, 0.0, 0.05, 0.0], [0.02, 0.0, 0.05, 0.0]])

    def believing(tcp):
        tracker = goals.start(genv, tcp)
        tracker.estimate = touching
        return tracker

    log = loop.ControlLoop(lambda obs: np.zeros(4), gbridge, FakeRig(gbridge), believing, period_s=0.0).run(5)
    assert log.success and log.stopped_by == "max_steps" and len(log) == 5
    log = loop.ControlLoop(lambda obs: np.zeros(4), gbridge, FakeRig(gbridge), loop.tracker_factory(genv),
                           objects=touching, period_s=0.0).run(5)
    assert log.success and log.stopped_by == "success" and len(log) == 1


def test_a_failing_arm_stops_the_loop_and_the_steps_taken_are_kept(env, bridge, tmp_path):
    rig = FakeRig(bridge, fail_at=3)
    control = loop.ControlLoop(forward_policy([]), bridge, rig, loop.tracker_factory(env, goal_angle=np.deg2rad(30)),
                               period_s=0.0)
    log = control.run(10)
    assert len(log) == 3 and log.stopped_by == "OSError: link to arm2 lost" and isinstance(log.error, OSError)
    path = loop.save_log(log, tmp_path / "run.npz")
    with np.load(path) as data:
        assert data["action"].shape == (3, 6) and data["tactile"].shape == (3, 2, 8, 8)
        assert str(data["stopped_by"]) == "OSError: link to arm2 lost"
    assert [p.name for p in tmp_path.iterdir()] == ["run.npz"]


def test_a_start_outside_the_workspace_and_bad_images_are_refused(env, bridge):
    rig = FakeRig(bridge)
    rig.dobot = rig.dobot + [0.0, 0.0, 30.0, 0.0]  # 30 mm above bi_reorient's working plane
    control = loop.ControlLoop(lambda obs: np.zeros(6), bridge, rig, loop.tracker_factory(env, goal_angle=0.6))
    log = control.run(3)
    assert len(log) == 0 and "outside the task's workspace" in log.stopped_by and rig.sent == []
    rig = FakeRig(bridge)
    rig.frame = np.zeros((3, 128, 128))
    log = loop.ControlLoop(lambda obs: np.zeros(6), bridge, rig, loop.tracker_factory(env, goal_angle=0.6)).run(3)
    assert len(log) == 0 and "not (2, H, W)" in log.stopped_by and rig.sent == []
    # An arm that does not follow its targets stops the run at once
    rig = FakeRig(bridge)
    rig.act = lambda action, dobot: rig.sent.append(dobot)  # sent, never reached
    log = loop.ControlLoop(forward_policy([]), bridge, rig, loop.tracker_factory(env, goal_angle=0.6),
                           period_s=0.0, max_tracking_error=(0.3, 5.0)).run(5)
    assert len(log) == 1 and log.stopped_by.startswith("arm1 is 0.5 mm"), log.stopped_by


def test_the_mg400_limits_are_the_tasks_workspace_in_each_arms_frame(bridge):
    c = bridge.controller
    low, high = np.asarray(c.low), np.asarray(c.high)
    limits = rigs.dobot_limits(bridge, margin_mm=0.0)
    for arm in range(2):
        # the arms face each other along world y: an arm's own x is world ±y and its y world ∓x
        size = np.diff(limits[arm], axis=1)[:, 0]
        np.testing.assert_allclose(size, 1e3 * (high[arm, [1, 0, 2]] - low[arm, [1, 0, 2]]), atol=1e-2)
    inside = bridge.dobot_poses((low + high) / 2)
    for arm in range(2):
        assert np.all((limits[arm][:, 0] <= inside[arm, :3]) & (inside[arm, :3] <= limits[arm][:, 1]))


class RedirectedMG400(mg400.MG400):
    """deploy.mg400.MG400 as run_robot makes it, but each connected to a new in-process fake controller
    on 127.0.0.1 (deploy.fake_mg400) that starts at `start_poses`' next pose."""
    made: list = []
    fakes: list = []
    start_poses = None

    def __init__(self, host, limits_mm=None, **kw):
        fake = fake_mg400.FakeMG400(RedirectedMG400.start_poses[len(RedirectedMG400.made)])
        RedirectedMG400.fakes.append(fake)
        self.host_asked = host
        kw["ports"] = fake.ports
        super().__init__("127.0.0.1", limits_mm, **kw)
        self.fake = fake
        RedirectedMG400.made.append(self)


TACTIP_FRAME = np.zeros((480, 640, 3), np.uint8)
TACTIP_FRAME[105:425, 160:480] = 255  # a TacTip whose whole crop is bright


def FakeCapture(source):  # noqa: N802 - stands in for cv2.VideoCapture
    return Capture([TACTIP_FRAME], period_s=1 / 30)  # a 30 fps camera


def moves(fake) -> list[str]:
    return [c for c in fake.commands("motion") if c.startswith("MovL")]


@pytest.fixture
def fake_pair(bridge):
    """Two fake controllers at the env's rest pose, and two clients prepared on them (a RealRig)."""
    fakes = [fake_mg400.FakeMG400(pose) for pose in bridge.dobot_poses(bridge.env.rest_tcp)]
    arms = [mg400.MG400("127.0.0.1", limits_mm=box, name=f"arm{i}", ports=f.ports)
            for i, (f, box) in enumerate(zip(fakes, rigs.dobot_limits(bridge)), 1)]
    rig = rigs.RealRig(arms, [rigs.BlankCameras(128)] * 2)
    rig.prepare(*rigs.sensor_payload(bridge.env.mj_model))
    yield rig, fakes
    for thing in arms + fakes:
        thing.close()


def test_the_sensor_payload_is_the_scenes_tactip_in_the_flange_frame(env):
    # tactip.xml: the mount 50 g at (0, 0, −30) mm, the housing 100 g at (−50, 0, −70), the core 50 g at
    # (−20, 0, −70), in the flange frame: 0.2 kg at (−30, 0, −60) mm
    kg, centre = rigs.sensor_payload(env.mj_model)
    assert kg == pytest.approx(0.2)
    np.testing.assert_allclose(centre, [-30.0, 0.0, -60.0], atol=1e-6)


def test_the_real_rig_reads_feedback_and_camera_frames_and_queues_a_movl_per_arm(monkeypatch, fake_pair):
    monkeypatch.setattr(camera.cv2, "VideoCapture", FakeCapture)
    rig, fakes = fake_pair
    rig.cameras = [camera.TactileCamera(0), camera.TactileCamera(1)]
    start = rig.poses()
    np.testing.assert_allclose(start, [f.pose for f in fakes])
    images = rig.images()  # TactileCamera.read's preprocessed images, as they are
    np.testing.assert_array_equal(images, np.stack([camera.preprocess(TACTIP_FRAME)] * 2))
    rig.act(np.zeros(6), start + [0.5, 0, 0, 0])
    assert [len(moves(f)) for f in fakes] == [1, 1]
    assert moves(fakes[0])[0] == "MovL({:.3f},{:.3f},{:.3f},{:.3f},User=0,Tool=0,SpeedL=25,AccL=100,CP=50)".format(
        *(start[0] + [0.5, 0, 0, 0]))
    # A two-arm step checks both arms' moves before sending either: arm2's out of its box, arm1's not sent
    with pytest.raises(ValueError, match="arm2: target z"):
        rig.act(np.zeros(6), start + [[1.0, 0, 0, 0], [0, 0, 50.0, 0]])
    fakes[1]._raise_alarm(22)  # Dobot's ERROR
    time.sleep(0.03)
    with pytest.raises(RuntimeError, match=r"arm2 reports robot mode 9 \(error\), an alarm, not 5 \(enabled\) or 7"):
        rig.poses()
    assert [len(moves(f)) for f in fakes] == [1, 1]
    assert rig.stop() == [] and all(f.commands("dashboard")[-1] == "ResetRobot()" for f in fakes)
    with pytest.raises(ValueError, match="two arms"):
        rigs.RealRig(rig.arms[:1], [None])


LOOP_FAULTS = {
    "close": "arm2: MovL(", "feedback_stop": "arm2: no new feedback packet within 0.25 s (nothing came)",
    "truncated": "none an aligned 1440-byte packet", "corrupt": "none an aligned 1440-byte packet",
    "unaligned": "none an aligned 1440-byte packet", "bad_length": "none an aligned 1440-byte packet",
    "nan": "arm2: feedback packet rejected: non-finite", "stale": "is not after the last one's",
    "lag": "arm2: the newest feedback packet is", "alarm": "arm2 reports robot mode 9 (error)",
    "late_reply": "no reply within 0.25 s", "no_reply": "no reply within 0.25 s",
}


@pytest.mark.parametrize("fault", sorted(LOOP_FAULTS))
def test_each_fault_ends_the_run_within_a_second_with_both_arms_stopped_and_the_log_kept(fault, env, bridge,
                                                                                         fake_pair):
    rig, fakes = fake_pair
    injected = []
    fault_of = fakes[1].fault
    fakes[1].fault = lambda kind: (injected.append(time.monotonic()), fault_of(kind))
    fakes[1].fault_at_move(fault, 3)
    control = loop.ControlLoop(forward_policy([]), bridge, rig, loop.tracker_factory(env, goal_angle=np.deg2rad(30)),
                               period_s=0.1, max_tracking_error=run_robot.TRACKING_LIMIT)
    log = control.run(20)
    took = time.monotonic() - injected[0]
    assert LOOP_FAULTS[fault] in log.stopped_by and "\n" not in log.stopped_by, log.stopped_by
    assert took < 1.0, (fault, took)  # detected and both arms stopped
    # the steps before the fault, each whole (a lagging stream is caught once 200 ms behind, a few steps on)
    assert 2 <= len(log) <= (7 if fault == "lag" else 3) and len(log.measured_task) == len(log), len(log)
    stopped = [f.commands("dashboard")[-1] == "ResetRobot()" for f in fakes]
    if fault == "close":
        assert stopped[0] and len(log.stop_notes) == 1 and log.stop_notes[0].startswith("arm2: ResetRobot()")
    else:
        assert stopped == [True, True] and log.stop_notes == []
    assert log.stop_s < 0.55


def test_a_non_finite_measurement_counts_as_strayed(env, bridge):
    control = loop.ControlLoop(None, bridge, FakeRig(bridge), None, max_tracking_error=None)
    tcp = np.array(env.task_frame(env.rest_tcp))
    assert control._strayed(tcp, env.rest_tcp) is None
    tcp[1, 2] = np.nan
    assert control._strayed(tcp, env.rest_tcp) == "arm2's measured TCP is not finite: " + str(tcp[1].tolist())
    control.max_tracking_error = (5.0, 5.0)
    assert control._strayed(tcp, env.rest_tcp).startswith("arm2's measured TCP is not finite")


@pytest.fixture
def fake_hardware(monkeypatch):
    """run_robot's real path on fake controllers (starting at the policy's rest TCPs) and fake cameras."""
    monkeypatch.setattr(camera.cv2, "VideoCapture", FakeCapture)
    monkeypatch.setattr(mg400, "MG400", RedirectedMG400)
    bridge = arms.ArmBridge(envs.make("bi_reorient", image_size=64))
    RedirectedMG400.made, RedirectedMG400.fakes = [], []
    RedirectedMG400.start_poses = bridge.dobot_poses(bridge.env.rest_tcp)
    yield RedirectedMG400.fakes
    for fake in RedirectedMG400.fakes:
        fake.close()


@pytest.fixture(scope="module")
def reorient_npz(tmp_path_factory):
    from bitouch_mjx.deploy import export

    out, _ = export.export(REPO / "policies" / "bi_reorient", tmp_path_factory.mktemp("policy") / "reorient.npz")
    return out


def test_the_shipped_reorient_policy_runs_the_loop_against_the_simulator(reorient_npz, tmp_path, capsys):
    # Goals advanced on the TCPs' estimate of the object, as on the robot; the simulator's truth then
    # judges the result against the paper's simulated row (10.2 mm, 3.4°).
    log_path = tmp_path / "sim.npz"
    assert run_robot.main(["--policy", str(reorient_npz), "--sim", "--log", str(log_path)]) == 0
    out = capsys.readouterr().out
    assert "bi_reorient:" in out and "stopped by success (estimated)" in out, out
    assert "the task's metrics on the TCPs' object estimate: translation_error_mm " in out and "success 1.00" in out
    ended = out.split("simulator: its episode ended at step ")[1].splitlines()[0]
    metrics = dict(item.rsplit(" ", 1) for item in ended.split(": ", 1)[1].split(", "))
    assert float(metrics["success"]) == 1.0
    assert float(metrics["orientation_error_deg"]) < 3.4 and float(metrics["translation_error_mm"]) < 10.2, metrics
    mm, deg = out.split("simulator's truth: ")[1].split(" (")[0].split(", ")
    assert float(mm.removesuffix(" mm")) < 2.0 and float(deg.removesuffix("°")) < 2.3  # the subgoal tolerance
    # Step by step with the true object poses, the loop's observation is the env's own
    from bitouch_mjx.deploy import numpy_policy

    policy = numpy_policy.NumpyPolicy.load(reorient_npz)
    sim_env = run_robot.policy_env(policy)
    sim_bridge = arms.ArmBridge(sim_env)
    rig = rigs.SimRig(sim_bridge, seed=0)
    checked = []

    def checking(obs):
        np.testing.assert_allclose(obs["proprio"], np.asarray(rig.state.obs["proprio"]), atol=1e-5)
        checked.append(True)
        return policy(obs)

    control = loop.ControlLoop(checking, sim_bridge, rig,
                               lambda tcp: goals.from_episode(sim_env, rig.reset_info, tcp, rig.objects()),
                               objects=lambda tcp, tracker: rig.objects(), period_s=0.0)
    steps = control.run(20)
    assert steps.error is None and len(steps) == 20 and len(checked) == 21
    with np.load(log_path) as data:
        n = data["action"].shape[0]
        assert 20 < n < 400 and data["tactile"].shape == (n, 2, 64, 64) and bool(data["success"])
        assert np.all(np.abs(data["action"]) <= 1.0)


@pytest.mark.parametrize("argv, message", [
    (["--policy", "missing.npz", "--sim"], "--policy missing.npz: no such file"),
    (["--policy", "{dir}", "--sim"], "must be an exported .npz file"),
    (["--policy", "{npz}", "--sim", "--no-gan"], "no --no-gan"),
    (["--policy", "{npz}", "--sim", "--goal-angle-deg", "40"], "no goal flags"),
    (["--policy", "{npz}"], "give --gan DIR"),
    (["--policy", "{npz}", "--no-gan"], "needs --goal-angle-deg"),
    (["--policy", "{npz}", "--no-gan", "--path", "linear:0.1"], "--path is not a bi_reorient goal"),
    (["--policy", "{npz}", "--sim", "--steps", "0"], "--steps must be positive"),
    (["--policy", "{npz}", "--sim", "--log", "{npz}"], "exists; not overwriting"),
    (["--policy", "{npz}", "--no-gan", "--goal-angle-deg", "40", "--seed", "3"], "are for --sim runs"),
    (["--policy", "{npz}", "--sim", "--log", "/nonexistent/dir/x.npz"], "does not exist"),
    # checked against the policy's training before any arm is connected (192.0.2.1 is never routed)
    (["--policy", "{npz}", "--no-gan", "--goal-angle-deg", "120", "--arm1", "192.0.2.1"], "outside the trained"),
    (["--policy", "{npz}", "--no-gan", "--goal-angle-deg", "nan", "--arm1", "192.0.2.1"], "must be a finite"),
])
def test_run_robot_rejects_bad_input_with_one_line(argv, message, reorient_npz, capsys):
    argv = [a.replace("{npz}", str(reorient_npz)).replace("{dir}", str(reorient_npz.parent)) for a in argv]
    assert run_robot.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_run_robot_reports_an_unreachable_arm_in_one_line(reorient_npz, capsys):
    # No controller at this address (TEST-NET-1, never routed): the connection fails, nothing moves.
    argv = ["--policy", str(reorient_npz), "--no-gan", "--goal-angle-deg", "40", "--arm1", "192.0.2.1"]
    assert run_robot.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot connect to the MG400 at 192.0.2.1" in err and len(err.splitlines()) == 1, err


def test_run_robot_drives_the_arms_and_writes_the_log(reorient_npz, fake_hardware, tmp_path, capsys):
    log_path = tmp_path / "real.npz"
    argv = ["--policy", str(reorient_npz), "--no-gan", "--goal-angle-deg", "40", "--steps", "3", "--log", str(log_path)]
    assert run_robot.main(argv) == 0
    assert [m.host_asked for m in RedirectedMG400.made] == list(run_robot.ARM_HOSTS)
    for fake in fake_hardware:
        # the start-up checks, three queued moves, then the stop
        assert fake.commands("dashboard")[:6] == ["ClearError()", "Continue()", "EnableRobot(0.200,-30.0,0.0,-60.0)",
                                                  "User(0)", "Tool(0)", "SpeedFactor(10)"]
        assert len(moves(fake)) == 3 and fake.commands("dashboard")[-1] == "ResetRobot()"
    assert "arms stopped (ResetRobot: stop and clear the queue) in " in capsys.readouterr().out
    with np.load(log_path) as data:
        assert data["action"].shape == (3, 6) and str(data["stopped_by"]) == "max_steps"
        assert data["stop_notes"].size == 0
        seen = loop.resize(np.stack([camera.preprocess(TACTIP_FRAME)] * 2), 64)
        np.testing.assert_allclose(data["tactile"][0], seen)  # the cameras' images, at the policy's 64²
    # the first MovL within one full-speed step of where the arm was: 5 mm/s along x and y each
    # (0.5·√2 mm in 0.1 s), 10°/s (1°)
    first = np.array([float(v) for v in moves(fake_hardware[0])[0][5:].split(",")[:4]])
    step = first - RedirectedMG400.start_poses[0]
    assert np.linalg.norm(step[:3]) <= 0.5 * np.sqrt(2) + 1e-3 and abs(step[3]) <= 1.0 + 1e-3


def test_ctrl_c_and_sigterm_on_the_robot_stop_both_arms_and_keep_the_log(reorient_npz, fake_hardware, tmp_path,
                                                                        monkeypatch, capsys):
    act = rigs.RealRig.act

    def interrupting(self, action, targets):
        if len(moves(fake_hardware[0])) == 2:
            raise KeyboardInterrupt  # Ctrl-C before arm1's third move
        act(self, action, targets)

    monkeypatch.setattr(rigs.RealRig, "act", interrupting)
    log_path = tmp_path / "real.npz"
    argv = ["--policy", str(reorient_npz), "--no-gan", "--goal-angle-deg", "40", "--log", str(log_path)]
    assert run_robot.main(argv) == 130
    with np.load(log_path) as data:
        assert data["action"].shape[0] == 2 and str(data["stopped_by"]).startswith("KeyboardInterrupt")
        assert data["stop_notes"].size == 0 and float(data["stop_s"]) < 0.5
    assert all(f.commands("dashboard")[-1] == "ResetRobot()" for f in fake_hardware)
    # SIGTERM (a process manager's stop) takes the same path
    def terminated(self, action, targets):
        act(self, action, targets)
        if len(moves(fake_hardware[0])) == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(rigs.RealRig, "act", terminated)
    RedirectedMG400.made.clear()
    for fake in list(fake_hardware):
        fake.close()
    fake_hardware.clear()
    log_path = tmp_path / "term.npz"
    assert run_robot.main(argv[:-1] + [str(log_path)]) == 130
    with np.load(log_path) as data:
        assert str(data["stopped_by"]) == "Stopped: SIGTERM" and data["stop_notes"].size == 0
    assert all(f.commands("dashboard")[-1] == "ResetRobot()" for f in fake_hardware)
    assert signal.getsignal(signal.SIGTERM) is not run_robot._stop  # handlers restored


def test_run_robot_runs_outside_the_main_thread(reorient_npz, fake_hardware, capsys):
    # where no signal handler can be set (a notebook's worker thread): the run goes on without them
    codes = []
    argv = ["--policy", str(reorient_npz), "--no-gan", "--goal-angle-deg", "40", "--steps", "2"]
    worker = threading.Thread(target=lambda: codes.append(run_robot.main(argv)))
    worker.start()
    worker.join(120)
    assert not worker.is_alive() and codes == [0] and [len(moves(f)) for f in fake_hardware] == [2, 2]
    assert all(f.commands("dashboard")[-1] == "ResetRobot()" for f in fake_hardware)


def test_an_arm_in_alarm_fails_the_start_up_check_and_neither_arm_moves(reorient_npz, fake_hardware, monkeypatch,
                                                                          capsys):
    init = RedirectedMG400.__init__

    def alarmed(self, *a, **k):
        init(self, *a, **k)
        self.timeouts = mg400.Timeouts(ready_s=0.2)  # how long the alarm may take to clear: not 5 s here
        if len(RedirectedMG400.made) == 2:
            self.fake._raise_alarm(22, clearable=False)  # arm2 in an alarm ClearError cannot clear

    monkeypatch.setattr(RedirectedMG400, "__init__", alarmed)
    assert run_robot.main(["--policy", str(reorient_npz), "--no-gan", "--goal-angle-deg", "40"]) == 2
    err = capsys.readouterr().err.strip()
    assert "arm2 (192.168.2.6): is in alarm (robot mode 9 (error), GetErrorID [[22]" in err, err
    assert "still so 0.2 s after start-up" in err, err
    assert len(err.splitlines()) == 1, err
    assert [moves(f) for f in fake_hardware] == [[], []]
    assert fake_hardware[0].commands("dashboard")[-1] == "ResetRobot()"  # arm1, already enabled, is stopped


def test_fake_arms_rehearse_the_robot_path(reorient_npz, tmp_path, capsys):
    log_path = tmp_path / "rehearsal.npz"
    argv = ["--policy", str(reorient_npz), "--no-gan", "--goal-angle-deg", "40", "--fake-arms", "--steps", "3",
            "--log", str(log_path)]
    assert run_robot.main(argv) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "bi_reorient: 3 steps, stopped by max_steps" in out and "arms stopped (ResetRobot" in out
    assert "not confirmed" not in out
    with np.load(log_path) as data:
        assert data["action"].shape == (3, 6) and np.all(data["tactile"] == 0.0)  # blank stand-in images


@pytest.mark.parametrize("fault, reason", [
    ("alarm", "arm2 (127.0.0.1) reports robot mode 9 (error)"),
    ("no_reply", "arm2 (127.0.0.1): MovL("),
    ("close", "arm2 (127.0.0.1): MovL("),
])
def test_a_fake_fault_ends_the_rehearsal_with_one_line_and_the_log_kept(fault, reason, reorient_npz, tmp_path, capsys):
    log_path = tmp_path / "fault.npz"
    argv = ["--policy", str(reorient_npz), "--no-gan", "--goal-angle-deg", "40", "--fake-arms", "--fake-fault", fault,
            "--log", str(log_path)]
    assert run_robot.main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert reason in err[0], err
    with np.load(log_path) as data:
        # the fault came with arm2's 5th move: 4 steps (or 5, an alarm being seen a step later) logged
        assert data["action"].shape[0] in (4, 5), data["action"].shape
        notes = [str(n) for n in data["stop_notes"]]
    if fault == "close":  # arm2's controller is gone: its stop cannot be confirmed, arm1's is
        assert len(notes) == 1 and notes[0].startswith("arm2 (127.0.0.1): ResetRobot()"), notes
    else:
        assert notes == []
    assert len(err) == 1, err


@pytest.mark.parametrize("argv, message", [
    (["--fake-arms", "--sim"], "--fake-arms replaces the arms"),
    (["--no-gan", "--goal-angle-deg", "40", "--fake-fault", "alarm"], "--fake-fault is for --fake-arms"),
    (["--no-gan", "--goal-angle-deg", "40", "--fake-arms", "--fake-fault", "fire"], "--fake-fault must be one of"),
    (["--no-gan", "--goal-angle-deg", "40", "--fake-arms", "--payload-kg", "0.9"], "within the MG400's 0..0.5 kg"),
    (["--no-gan", "--goal-angle-deg", "40", "--fake-arms", "--payload-centre-mm", "1,2"], "X,Y,Z in mm"),
    (["--no-gan", "--goal-angle-deg", "40", "--fake-arms", "--servo-p"],
     "arm1 (127.0.0.1): this controller does not take ServoP"),
])
def test_fake_arms_flags_are_checked_with_one_line(argv, message, reorient_npz, capsys):
    assert run_robot.main(["--policy", str(reorient_npz), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_run_robot_rejects_an_unreadable_policy(tmp_path, capsys):
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    assert run_robot.main(["--policy", str(empty), "--sim"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot read policy" in err and len(err.splitlines()) == 1, err


def test_run_robot_refuses_a_gan_for_other_images_before_the_arms_connect(reorient_npz, tmp_path, capsys):
    import jax

    from bitouch_mjx.deploy import gan

    small = gan.GanConfig(image_size=32, downsamplings=3, base_channels=4)
    # the generator's shapes are enough (it is refused before it runs); gan.init compiles for 23 s cold
    shapes = jax.eval_shape(gan.Generator(small).init, jax.random.PRNGKey(0), jax.ShapeDtypeStruct((1, 32, 32), float))
    gan.save(tmp_path / "gan", jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes), small)
    argv = ["--policy", str(reorient_npz), "--gan", str(tmp_path / "gan"), "--goal-angle-deg", "40",
            "--arm1", "192.0.2.1"]
    assert run_robot.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "takes 32² images; the cameras give 128²" in err and len(err.splitlines()) == 1, err


def tracker_file(tmp_path, objects_at, n_objects=1) -> Path:
    """An overhead tracker's config for test_aruco's rendered camera, its objects' markers 30 mm above their
    centres; VideoCapture("overhead") then renders them at `objects_at` ((n, 4) task frame)."""
    import json

    import test_aruco

    path = tmp_path / "tracker.json"
    path.write_text(json.dumps(dict(
        camera="overhead", camera_matrix=test_aruco.K.tolist(), dist_coeffs=[0.0] * 5, frame_size=list(test_aruco.SIZE),
        table_markers={str(k): list(v) for k, v in test_aruco.TABLE.items()}, table_marker_size_m=0.04,
        calibration_frames=1, objects=[dict(id=i, size_m=0.03, offset_m=[0, 0, -0.03]) for i in range(n_objects)])))
    scene = test_aruco.table_scene() + [(i, 0.03, test_aruco.marker_pose(x, y, z + 0.03, np.rad2deg(yaw)))
                                        for i, (x, y, z, yaw) in enumerate(objects_at)]
    frame = test_aruco.render(scene)
    return path, lambda source: Capture([frame], period_s=1 / 30) if source == "overhead" else FakeCapture(source)


def test_run_robot_advances_the_goal_on_an_overhead_trackers_objects(reorient_npz, fake_hardware, tmp_path,
                                                                      monkeypatch, capsys):
    # The object held where the TCPs say, but turned 4.5°: within 2.3° of the first of ten subgoals (4° of
    # 40°), so the goal advances on the marker after the first step; the TCPs' estimate (0°) would not.
    env = envs.make("bi_reorient", image_size=64)
    held = goals.start(env, np.asarray(env.rest_tcp_task), goal_angle=np.deg2rad(40)).estimate(env.rest_tcp_task)
    seen = held.copy()
    seen[0, 3] = np.deg2rad(4.5)
    path, capture = tracker_file(tmp_path, seen)
    monkeypatch.setattr(camera.cv2, "VideoCapture", capture)
    log_path = tmp_path / "real.npz"
    argv = ["--policy", str(reorient_npz), "--no-gan", "--goal-angle-deg", "40", "--steps", "2", "--tracker", str(path),
            "--log", str(log_path)]
    assert run_robot.main(argv) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "as the overhead tracker measured them (task frame): (" in out
    # the paper's real-world row on the marker: drift from where it started, angle from the 40° goal
    line = out.split("the task's metrics on the overhead tracker's object poses: ")[1].splitlines()[0]
    metrics = dict(item.rsplit(" ", 1) for item in line.split(", "))
    assert float(metrics["translation_error_mm"]) < 1.0 and float(metrics["success"]) == 0.0
    assert float(metrics["orientation_error_deg"]) == pytest.approx(35.5, abs=1.0)
    with np.load(log_path) as data:
        assert float(data["metric_orientation_error_deg"]) == pytest.approx(float(metrics["orientation_error_deg"]),
                                                                            abs=0.01)
        objects = data["objects"]
        assert objects.shape == (2, 1, 4) and str(data["stopped_by"]) == "max_steps"
        np.testing.assert_allclose(objects[:, 0, :2], np.broadcast_to(seen[0, :2], (2, 2)), atol=1.5e-3)
        np.testing.assert_allclose(np.rad2deg(objects[:, 0, 3]), 4.5, atol=1.0)
        # proprio ends with the goal: cos, sin of the subgoal angle, the goal angle
        np.testing.assert_allclose(data["proprio"][:, -3:], [[np.cos(np.deg2rad(a)), np.sin(np.deg2rad(a)),
                                                              np.deg2rad(40)] for a in (4, 8)], atol=1e-5)
    assert all(f.commands("dashboard")[-1] == "ResetRobot()" for f in fake_hardware)


@pytest.mark.parametrize("argv, n_objects, message", [
    (["--sim"], 1, "--tracker is for the robot"),
    (["--no-gan"], 2, "follows 2 object(s); bi_reorient has 1"),
    (["--no-gan"], 0, "does not see object marker(s) [0]: place the objects in view first"),
    (["--gan", "no-such-gan"], 1, "cannot read the GAN at no-such-gan"),
])
def test_run_robot_refuses_a_tracker_that_cannot_track_the_task(argv, n_objects, message, reorient_npz,
                                                                fake_hardware, tmp_path, monkeypatch, capsys):
    # each refused before any arm connects, and the overhead camera released
    path, capture = tracker_file(tmp_path, np.zeros((n_objects, 4)), max(n_objects, 1))
    captures = []
    monkeypatch.setattr(camera.cv2, "VideoCapture", lambda source: captures.append(capture(source)) or captures[-1])
    goal = [] if "--sim" in argv else ["--goal-angle-deg", "40"]
    assert run_robot.main(["--policy", str(reorient_npz), *argv, *goal, "--tracker", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert fake_hardware == [] and all(c.released for c in captures)


def test_bi_lifts_goals_count_a_trackers_heights_from_its_first_reading():
    # A tracker reading 7 mm low throughout (deploy.aruco's absolute height bias) still reaches each 18 mm
    # goal (tolerance 9 mm) as the object rises: its heights count from z0, the TCPs' height at the start.
    env = envs.make("bi_lift", image_size=8)
    tcp = np.asarray(env.rest_tcp_task, np.float64)
    z0 = tcp[:, 2].mean()
    low = np.array([[0.0, 0.0, z0 - 0.007, 0.0]])
    tracker = goals.start(env, tcp, low)
    assert tracker.info["z0"] == pytest.approx(z0) and tracker.z_offset == pytest.approx(0.007)
    for rise_mm, index in ((0, 1), (5, 1), (18, 2), (36, 3)):
        tracker.update(tcp + [0, 0, rise_mm / 1e3, 0], low + [0, 0, rise_mm / 1e3, 0])
        assert tracker.info["goal_index"] == index, rise_mm
    untared = goals.start(env, tcp)  # no measurement at the start: heights as given
    untared.update(tcp, low - [0, 0, 0.003, 0])
    assert untared.info["goal_index"] == 0 and untared.z_offset == 0.0


def test_a_reoriented_objects_start_is_checked_against_the_envs():
    # bi_reorient's goal is an angle from its episodes' start at 0°: a marker stuck on turned would aim it wrong
    env = envs.make("bi_reorient", image_size=8)
    tcp = np.asarray(env.rest_tcp_task, np.float64)
    with pytest.raises(ValueError, match="reads 30.0° at the start"):
        goals.start(env, tcp, np.array([[0.0, 0.0, 0.03, np.deg2rad(30)]]), goal_angle=np.deg2rad(40))
    with pytest.raises(ValueError, match="reads -178.0° at the start"):
        goals.start(env, tcp, np.array([[0.0, 0.0, 0.03, np.deg2rad(-178)]]), goal_angle=np.deg2rad(40))
    tracker = goals.start(env, tcp, np.array([[0.01, 0.0, 0.03, np.deg2rad(8)]]), goal_angle=np.deg2rad(40))
    np.testing.assert_allclose(tracker.start_xy, [0.01, 0.0])
