"""The robot's control loop (deploy.loop), its goal trackers' object estimates (deploy.goals), the rigs and
the run_robot CLI: against fakes, by hand, and end to end against the simulator with a shipped policy."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bitouch_mjx import envs, run_robot
from bitouch_mjx.deploy import arms, goals, loop, rigs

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
    """Moves `tick` seconds at each reading: the loop reads it three times a step (before and after its
    compute, then to wait), so a step's compute reads as one tick and its work as three."""

    def __init__(self, tick):
        self.now, self.tick, self.slept = 0.0, tick, []

    def __call__(self):
        self.now += self.tick
        return self.now

    def sleep(self, s):
        self.slept.append(s)
        self.now += s


def forward_policy(seen):
    def policy(obs):
        seen.append(obs)
        return np.array([1.0, 0, 0, 0, 0, 0])  # arm1 forward at full speed, arm2 still
    return policy


def test_the_loop_sends_the_policys_moves_and_gives_it_what_training_gave(env, bridge):
    seen, rig = [], FakeRig(bridge)
    clock = FakeClock(tick=0.01)
    control = loop.ControlLoop(forward_policy(seen), bridge, rig, loop.tracker_factory(env, goal_angle=np.deg2rad(30)),
                               period_s=0.1, clock=clock, sleep=clock.sleep)
    start = rig.dobot.copy()
    log = control.run(5)
    assert len(log) == 5 and log.stopped_by == "max_steps" and not log.success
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
    np.testing.assert_allclose(seen[0]["tactile"][0, :4], 1.0)
    np.testing.assert_allclose(seen[0]["tactile"][0, 4:], 0.0)
    np.testing.assert_allclose(seen[0]["tactile"][1], 0.0)
    # One step per 0.1 s: each wait is the period less the step's 30 ms of (fake) work
    np.testing.assert_allclose(clock.slept, 0.07, atol=1e-9)
    np.testing.assert_allclose(log.compute_s, 0.01, atol=1e-9)
    assert log.overruns == 0
    # Steps of 150 ms at a 100 ms period: no waiting, each counted late, none run early to catch up
    clock = FakeClock(tick=0.05)
    control = loop.ControlLoop(forward_policy([]), bridge, FakeRig(bridge),
                               loop.tracker_factory(env, goal_angle=np.deg2rad(30)), clock=clock, sleep=clock.sleep)
    log = control.run(4)
    assert log.overruns == 4 and clock.slept == []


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
    with pytest.raises(OSError, match="arm2"):
        control.run(10)
    log = control.last_log
    assert len(log) == 3 and log.stopped_by == "OSError: link to arm2 lost"
    path = loop.save_log(log, tmp_path / "run.npz")
    with np.load(path) as data:
        assert data["action"].shape == (3, 6) and data["tactile"].shape == (3, 2, 8, 8)
        assert str(data["stopped_by"]) == "OSError: link to arm2 lost"
    assert [p.name for p in tmp_path.iterdir()] == ["run.npz"]


def test_a_start_outside_the_workspace_and_bad_images_are_refused(env, bridge):
    rig = FakeRig(bridge)
    rig.dobot = rig.dobot + [0.0, 0.0, 30.0, 0.0]  # 30 mm above bi_reorient's working plane
    control = loop.ControlLoop(lambda obs: np.zeros(6), bridge, rig, loop.tracker_factory(env, goal_angle=0.6))
    with pytest.raises(ValueError, match="outside the task's workspace"):
        control.run(3)
    rig = FakeRig(bridge)
    rig.frame = np.zeros((3, 128, 128))
    control = loop.ControlLoop(lambda obs: np.zeros(6), bridge, rig, loop.tracker_factory(env, goal_angle=0.6))
    with pytest.raises(ValueError, match=r"not \(2, H, W\)"):
        control.run(3)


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


class FakeArm:
    def __init__(self, pose):
        self.pose, self.sent = np.asarray(pose, float), []

    def feedback(self):
        return type("Feedback", (), {"pose": np.r_[self.pose, 0.0, 0.0]})()

    def servo_p(self, x, y, z, r):
        self.sent.append((x, y, z, r))


class FakeCamera:
    def read(self):
        frame = np.zeros((480, 640, 3), np.uint8)
        frame[105:425, 160:480] = 255  # the whole crop bright
        return frame


def test_the_real_rig_reads_feedback_poses_and_camera_frames_and_servos_each_arm():
    arm_pair = [FakeArm([300, 0, 10, 5]), FakeArm([280, 5, 12, -5])]
    rig = rigs.RealRig(arm_pair, [FakeCamera(), FakeCamera()])
    np.testing.assert_allclose(rig.poses(), [[300, 0, 10, 5], [280, 5, 12, -5]])
    images = rig.images()
    assert images.shape == (2, 128, 128) and 0.0 <= images.min() and images.max() <= 1.0
    rig.act(np.zeros(6), np.array([[301, 0, 10, 5], [281, 5, 12, -5]]))
    assert arm_pair[0].sent == [(301, 0, 10, 5)] and arm_pair[1].sent == [(281, 5, 12, -5)]
    with pytest.raises(ValueError, match="two arms"):
        rigs.RealRig(arm_pair[:1], [FakeCamera()])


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
    assert "bi_reorient:" in out and "success (success)" in out, out
    ended = out.split("simulator: its episode ended at step ")[1].splitlines()[0]
    metrics = dict(item.rsplit(" ", 1) for item in ended.split(": ", 1)[1].split(", "))
    assert float(metrics["success"]) == 1.0
    assert float(metrics["orientation_error_deg"]) < 3.4 and float(metrics["translation_error_mm"]) < 10.2, metrics
    mm, deg = out.split("simulator's truth: ")[1].split(" (")[0].split(", ")
    assert float(mm.removesuffix(" mm")) < 2.0 and float(deg.removesuffix("°")) < 2.3  # the subgoal tolerance
    with np.load(log_path) as data:
        n = data["action"].shape[0]
        assert 20 < n < 400 and data["tactile"].shape == (n, 2, 64, 64) and bool(data["success"])
        assert np.all(np.abs(data["action"]) <= 1.0)


@pytest.mark.parametrize("argv, message", [
    (["--policy", "nothing.npz", "--sim"], "must be an exported .npz file"),
    (["--policy", "{npz}", "--sim", "--gan", "g"], "no --gan"),
    (["--policy", "{npz}", "--sim", "--goal-angle-deg", "40"], "no goal flags"),
    (["--policy", "{npz}"], "give --gan DIR"),
    (["--policy", "{npz}", "--no-gan"], "needs --goal-angle-deg"),
    (["--policy", "{npz}", "--no-gan", "--path", "linear:0.1"], "--path is not a bi_reorient goal"),
    (["--policy", "{npz}", "--sim", "--steps", "0"], "--steps must be positive"),
    (["--policy", "{npz}", "--sim", "--log", "{npz}"], "exists; not overwriting"),
    (["--policy", "{npz}", "--no-gan", "--goal-angle-deg", "40", "--seed", "3"], "are for --sim runs"),
])
def test_run_robot_rejects_bad_input_with_one_line(argv, message, reorient_npz, capsys):
    argv = [a.replace("{npz}", str(reorient_npz)) for a in argv]
    assert run_robot.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_run_robot_reports_an_unreachable_arm_in_one_line(reorient_npz, capsys):
    # No controller at this address (TEST-NET-1, never routed): the connection fails, nothing moves.
    argv = ["--policy", str(reorient_npz), "--no-gan", "--goal-angle-deg", "40", "--arm1", "192.0.2.1"]
    assert run_robot.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot connect to the MG400 at 192.0.2.1" in err and len(err.splitlines()) == 1, err
