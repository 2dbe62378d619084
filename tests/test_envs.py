"""The four tasks as batched MJX envs. Each task compiles one wrapped reset and one wrapped step
(the training path: episode + full auto-reset wrappers, batch of 4), shared by every test of that task."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bitouch_mjx import envs
from bitouch_mjx.envs import bi_gather, bi_lift, bi_push, bi_reorient, geometry
from bitouch_mjx.envs.wrappers import wrap_for_training
from bitouch_mjx.envs.base import NONFINITE_METRIC, zero_nonfinite
from bitouch_mjx.observation import TACTILE_KEY

N = 4
EPISODE = 25  # short episodes so that "done after the episode length" is seen within the test
ACTION_SIZES = {"bi_push": 4, "bi_reorient": 6, "bi_gather": 4, "bi_lift": 2}


@functools.lru_cache(maxsize=None)
def compiled(task):
    env = envs.make(task, image_size=32)
    wrapped = wrap_for_training(env, episode_length=EPISODE)
    return env, jax.jit(wrapped.reset), jax.jit(wrapped.step)


def rollout(task, actions, state=None, seed=0):
    env, reset, step = compiled(task)
    if state is None:
        state = reset(jax.random.split(jax.random.PRNGKey(seed), N))
    for a in actions:
        state = step(state, jnp.broadcast_to(jnp.asarray(a, jnp.float32), (N, env.action_size)))
    return state


def finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating))


@pytest.mark.parametrize("task", envs.TASKS)
def test_random_rollout_shapes_and_episode_end(task):
    env, reset, step = compiled(task)
    assert env.action_size == ACTION_SIZES[task]
    state = reset(jax.random.split(jax.random.PRNGKey(1), N))
    s = env.config.image_size
    assert state.obs[TACTILE_KEY].shape == (N, 2, s, s)
    assert state.obs["proprio"].shape == (N,) + env.observation_size["proprio"]
    assert state.obs["privileged"].shape == (N,) + env.observation_size["privileged"]
    rng = jax.random.PRNGKey(2)
    ended = np.zeros(N, bool)
    types = [x.aval for x in jax.tree.leaves(state)]
    for t in range(EPISODE):
        rng, k = jax.random.split(rng)
        state = step(state, jax.random.uniform(k, (N, env.action_size), minval=-1, maxval=1))
        if t == 0:  # a state of other types (a weak-typed constant in reset's info) compiles the step again
            assert [x.aval for x in jax.tree.leaves(state)] == types
        assert finite(state.obs) and finite(state.reward), f"non-finite at step {t}"
        ended |= np.asarray(state.done) > 0
        if t < EPISODE - 1:
            # Before the limit an episode ends only by the task's own termination.
            assert np.all(np.asarray(state.info["steps"])[~ended] == t + 1)
        assert np.all(np.asarray(state.info["episodes_done"])[~ended] == 0)
    assert ended.all(), "every world is done once the episode length is reached"
    assert np.all(np.asarray(state.info["episodes_done"]) >= 1)
    tactile = np.asarray(state.obs[TACTILE_KEY])
    assert tactile.min() >= 0.0 and tactile.max() <= 1.0
    assert np.asarray(state.metrics["unstable"]).sum() == 0 and np.asarray(state.metrics[NONFINITE_METRIC]).sum() == 0


def test_bi_lift_random_commands_do_not_throw_the_squeezed_object():
    # The TCPs move at 5 mm/s; an object at 0.5 m/s was flung by an unconverged contact solve. With the
    # Newton solve capped at 10 iterations (bi_lift's impratio 10), 19 of 256 worlds did so within 60 random
    # steps, so about 5 of these 64 would (docs/results.md); none may at the task's cap.
    env = envs.make("bi_lift", tactile_enabled=False)
    n, steps = 64, 60
    dof = int(env._obj_dof[0])

    @jax.jit
    def max_object_speed(key):
        state = jax.vmap(env.reset)(jax.random.split(key, n))

        def body(carry, k):
            state, vmax = carry
            state = jax.vmap(env.step)(state, jax.random.uniform(k, (n, env.action_size), minval=-1, maxval=1))
            v = jnp.linalg.norm(state.pipeline_state.qvel[:, dof:dof + 3], axis=-1)
            return (state, jnp.maximum(vmax, v)), state.metrics["unstable"]

        (state, vmax), unstable = jax.lax.scan(body, (state, jnp.zeros(n)), jax.random.split(key, steps))
        return vmax, unstable.sum()

    vmax, unstable = max_object_speed(jax.random.PRNGKey(1))
    assert int(unstable) == 0
    assert float(vmax.max()) < 0.5, np.sort(np.asarray(vmax))[-5:]


@pytest.mark.parametrize("task", envs.TASKS)
def test_holding_still_does_not_end_the_episode(task):
    # Zero actions hold the start pose (bi_gather's sensors advance 4 mm in the 10 steps by themselves, the
    # cubes start at least 100 mm apart): no task may terminate (drift, a dropped object) from that alone.
    state = rollout(task, [np.zeros(ACTION_SIZES[task])] * 10, seed=11)
    assert np.all(np.asarray(state.info["steps"]) == 10), np.asarray(state.info["steps"])
    assert np.asarray(state.metrics["unstable"]).sum() == 0


def test_make_rejects_unknown_task_and_key():
    with pytest.raises(KeyError, match="unknown task"):
        envs.make("bi_juggle")
    with pytest.raises(KeyError, match="no config key"):
        envs.make("bi_push", not_a_key=1)
    with pytest.raises(KeyError, match="bi_push has no config key 'randomise.friction'"):
        envs.make("bi_push", randomise=dict(friction=(0.8, 1.2)))
    section = envs.make("bi_push", tactile_enabled=False, randomise=dict(tip_friction=(0.8, 1.2))).config.randomise
    assert section.tip_friction == (0.8, 1.2) and section.object_mass == (1.0, 1.0)  # the rest kept
    with pytest.raises(ValueError, match="gum_line must be objects or tcps"):
        envs.make("bi_gather", gum_line="cubes")


# --- reward functions against hand-computed values ------------------------------------------------
def test_bi_push_reward_terms():
    scales = dict(position=2.0, orientation=1.0, tip_alignment=1.0)
    # Bar 3-4-5 away from the goal, turned 60° off the goal tangent; one sensor aligned, one 90° off.
    r, t = bi_push.bi_push_reward(jnp.array([0.03, 0.04]), jnp.zeros(2), 0.0, np.pi / 3,
                                  jnp.array([np.pi / 3, np.pi / 3 + np.pi / 2]), scales)
    assert t["position"] == pytest.approx(-0.05, abs=1e-6)
    assert t["orientation"] == pytest.approx(-(1 - 0.5), abs=1e-6)
    assert t["tip_alignment"] == pytest.approx(-1.0, abs=1e-6)
    assert r == pytest.approx(2 * -0.05 - 0.5 - 1.0, abs=1e-6)
    # At the goal, aligned: zero, the maximum.
    r0, _ = bi_push.bi_push_reward(jnp.zeros(2), jnp.zeros(2), 0.3, 0.3, jnp.array([0.3, 0.3]), scales)
    assert r0 == pytest.approx(0.0, abs=1e-6) and r < r0


def test_bi_reorient_reward_terms():
    scales = dict(position=2.0, orientation=1.0, tip_alignment=2.0, contact_point=3.0, over_squeeze=1.0)
    th = np.pi / 6
    tips = geometry.tip_targets(th)
    assert np.allclose(tips, [th + np.pi / 2, th - np.pi / 2])
    ctrl = geometry.contact_points(jnp.zeros(2), 0.0, 0.10, 0.005)
    assert np.allclose(ctrl, [[0, -0.045], [0, 0.045]], atol=1e-7)  # end faces pressed in by 5 mm
    r, t = bi_reorient.bi_reorient_reward(
        jnp.zeros(2), jnp.array([0.006, 0.008]), np.pi / 2, 0.0, jnp.array([th + np.pi / 2, th - np.pi]), tips,
        ctrl, ctrl + jnp.array([[0.0, 0.01], [0.0, 0.0]]), jnp.array([0.010, 0.002]), 0.008, scales)
    assert t["position"] == pytest.approx(-0.010, abs=1e-6)
    assert t["orientation"] == pytest.approx(-1.0, abs=1e-6)  # 90° to go: S = 1
    assert t["tip_alignment"] == pytest.approx(-(0.0 + 1.0), abs=1e-5)  # second sensor 90° off
    assert t["contact_point"] == pytest.approx(-0.01, abs=1e-6)
    assert t["over_squeeze"] == pytest.approx(-2.0, abs=1e-4)  # 2 mm beyond the 8 mm limit
    assert r == pytest.approx(2 * -0.01 - 1.0 - 2 * 1.0 - 3 * 0.01 - 2.0, abs=1e-4)


def test_bi_reorient_progress_is_the_angle_turned_towards_the_goal():
    deg = np.pi / 180
    assert bi_reorient.rotation_progress(60 * deg, 0.0, 10 * deg) == pytest.approx(10 * deg, abs=1e-6)
    assert bi_reorient.rotation_progress(-60 * deg, 0.0, 10 * deg) == pytest.approx(-10 * deg, abs=1e-6)
    # Overshooting by 5° after being 5° short is no progress; angles wrap at ±180°.
    assert bi_reorient.rotation_progress(60 * deg, 55 * deg, 65 * deg) == pytest.approx(0.0, abs=1e-6)
    assert bi_reorient.rotation_progress(175 * deg, -175 * deg, 179 * deg) == pytest.approx(6 * deg, abs=1e-5)


def test_bi_push_progress_is_the_distance_gained_on_the_last_goal():
    from bitouch_mjx.envs.geometry import distance_progress

    goal = jnp.array([0.30, 0.0])
    assert distance_progress(goal, jnp.array([0.0, 0.0]), jnp.array([0.01, 0.0])) == pytest.approx(0.01, abs=1e-7)
    # 3-4-5: from 0.5 m to 0.4 m away is 0.1 m gained; sideways on a circle around the goal gains nothing.
    assert distance_progress(jnp.zeros(2), jnp.array([0.3, 0.4]), jnp.array([0.4, 0.0])) == pytest.approx(0.1, abs=1e-6)
    assert distance_progress(jnp.zeros(2), jnp.array([0.3, 0.4]), jnp.array([0.4, 0.3])) == pytest.approx(0.0, abs=1e-6)


def test_bi_gather_rewards_and_gum_geometry():
    scales = dict(gather=1.0, tip_alignment=1.0, contact_point=1.0, subgoal=1.0, line_alignment=1.0)
    p_o = jnp.array([[-0.1, 0.0], [0.1, 0.0]])
    r, t = bi_gather.bi_gather_reward(p_o, jnp.array([0.0, np.pi]), jnp.array([[-0.14, 0.0], [0.13, 0.0]]),
                                      jnp.array([0.0, np.pi / 2]), jnp.array([[-0.13, 0.0], [0.13, 0.0]]), scales)
    assert t["gather"] == pytest.approx(-0.2, abs=1e-6)
    assert t["tip_alignment"] == pytest.approx(-1.0, abs=1e-6)  # sensor 2 is 90° off its cube's face
    assert t["contact_point"] == pytest.approx(-0.01, abs=1e-6)
    # GUM: n equally spaced interior points on the line; each cube's subgoal is the nearest one ahead.
    a, b = jnp.array([-0.1, -0.05]), jnp.array([0.1, 0.05])
    pts = bi_gather.gum_points(a, b, 10)
    gaps = np.linalg.norm(np.diff(np.asarray(pts), axis=0), axis=1)
    assert np.allclose(gaps, np.linalg.norm(b - a) / 11, atol=1e-7)
    cross = np.cross(np.asarray(pts - a), np.asarray(b - a))
    assert np.allclose(cross, 0.0, atol=1e-9)  # on the line through a and b
    goals = bi_gather.gum_subgoals(pts, jnp.stack([a, b]))
    assert np.allclose(goals, [pts[0], pts[-1]], atol=1e-7)
    th_c = np.arctan2(0.1, 0.2)  # the line's angle: atan2 of its direction, not its slope
    r2, t2 = bi_gather.bi_gather_gum_reward(jnp.stack([a, b]), jnp.array([th_c, th_c + np.pi]), goals,
                                            jnp.array([th_c, th_c + np.pi]), scales)
    assert t2["subgoal"] == pytest.approx(-2 * np.linalg.norm(b - a) / 11, abs=1e-6)
    assert t2["line_alignment"] == pytest.approx(0.0, abs=1e-6)


def test_bi_lift_reward_terms():
    scales = dict(height=1.0, tip_alignment=1.0, contact_point=1.0)
    ctrl = jnp.array([[0.0, -0.03], [0.0, 0.03]])
    r, t = bi_lift.bi_lift_reward(jnp.array([0.0, 0.0, 0.05]), jnp.array([0.0, 0.0, 0.02]),
                                  jnp.array([np.pi / 2, -np.pi / 2]), geometry.tip_targets(0.0), ctrl, ctrl, scales)
    assert t["height"] == pytest.approx(-0.03, abs=1e-6)
    assert t["tip_alignment"] == pytest.approx(0.0, abs=1e-6)
    assert r == pytest.approx(-0.03, abs=1e-6)


# --- task mechanics --------------------------------------------------------------------------------
def with_object_pose(env, state, k, xy, yaw):
    """A copy of world k's state with object 0 moved (kinematically) to task-frame xy and yaw."""
    d = jax.tree.map(lambda x: x[k], state.pipeline_state)
    adr = int(env._obj_qpos[0])
    q = d.qpos.at[adr:adr + 2].set(jnp.asarray(xy) + jnp.asarray(env._origin[:2]))
    q = q.at[adr + 3:adr + 7].set(jnp.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]))
    return d.replace(qpos=q)


def info_of(state, k):
    return jax.tree.map(lambda x: x[k], {key: v for key, v in state.info.items()
                                          if key not in ("steps", "truncation", "episode_done", "episode_metrics", "reset_key")})


def test_bi_push_path_ranges_and_goal_advance():
    env, reset, _ = compiled("bi_push")
    c = env.config
    state = reset(jax.random.split(jax.random.PRNGKey(3), 64))
    kind, param = np.asarray(state.info["path_kind"]), np.asarray(state.info["path_param"])
    assert set(kind.tolist()) == {0, 1}
    assert np.all(np.abs(param[kind == 0]) <= 0.28) and np.all(np.abs(param[kind == 1]) <= 0.020)
    info = dict(info_of(state, 0), goal_index=jnp.int32(0))  # training starts at a drawn goal: take goal 0
    goals, _ = env.goals(info)
    assert np.all(np.asarray(goals[:, 0]) >= c.path_x_m[0]) and np.all(np.asarray(goals[:, 0]) <= c.path_x_m[1])
    assert np.allclose(np.diff(np.asarray(goals[:, 0])), c.goal_spacing_m, atol=1e-6)
    task_step = jax.jit(env.task_step)
    tcp = jnp.asarray(env.rest_tcp_task)
    idx = []
    for j in range(3):  # put the bar on goal j: the index moves on to j + 1
        d = with_object_pose(env, state, 0, goals[j], 0.0)
        _, _, m, info = task_step(d, info, tcp)
        idx.append(int(info["goal_index"]))
    assert idx == [1, 2, 3]
    assert float(m["goals_reached"]) == 3


def test_bi_push_training_starts_along_the_path_and_evaluation_at_its_first_x():
    env = envs.make("bi_push", image_size=8, start_goal_max=6)
    c = env.config
    obj = env.sample_objects(jax.random.PRNGKey(0))
    draw = jax.jit(jax.vmap(lambda k: env.reset_task(k, obj)))
    poses, target, info = draw(jax.random.split(jax.random.PRNGKey(1), 64))
    j = np.asarray(info["goal_index"])
    assert j.min() == 0 and j.max() == 6 and len(set(j.tolist())) == 7
    # The bar sits on the path 25 mm behind goal j (the next to reach), the sensors 32 mm behind its centre.
    x = np.asarray(poses[:, 0, 0])
    assert np.allclose(x, c.path_x_m[0] + 0.025 * j, atol=1e-6)
    y = np.asarray(bi_push.path_y(x, info["path_kind"], info["path_param"], c.sine_period_m))
    assert np.allclose(np.asarray(poses[:, 0, 1]), y, atol=1e-6)
    yaw = np.asarray(target[:, :, 3])
    back = np.asarray(poses[:, :, :2]) - np.asarray(target[:, :, :2])
    ahead = back[..., 0] * np.cos(yaw) + back[..., 1] * np.sin(yaw)
    assert np.allclose(ahead, 0.032, atol=1e-5)
    # The paper's protocol starts every test at x = -280 mm, the path types in turn.
    seen = []
    env.reset = lambda rng, **kw: seen.append(kw)
    env.eval_reset(jax.random.PRNGKey(2), 3)
    assert seen == [dict(path_index=1, start_goal=0)]
    with pytest.raises(ValueError, match="start_goal_max"):
        envs.make("bi_push", start_goal_max=12)


def test_bi_push_scripted_push_moves_bar_forward():
    env, reset, _ = compiled("bi_push")
    state = reset(jax.random.split(jax.random.PRNGKey(4), N))
    j = np.asarray(state.info["goal_index"])  # the goal it starts at (0 to start_goal_max)
    goal = jax.vmap(lambda i: env.goals(i)[0][i["goal_index"]])(state.info)
    p0 = np.asarray(jax.vmap(env.object_poses)(state.pipeline_state)[:, 0, :2])
    state = rollout("bi_push", [[1.0, 0.0, 1.0, 0.0]] * 20, state)
    p1 = np.asarray(jax.vmap(env.object_poses)(state.pipeline_state)[:, 0, :2])
    dx = p1[:, 0] - p0[:, 0]
    # 2 s at 10 mm/s is 20 mm of TCP travel; the skins take up a few mm of it before the bar slides.
    assert np.all(dx > 0.008) and np.all(dx < 0.021), dx
    # Nearer the next goal (25 mm ahead): the position reward -w1‖p_goal - p_obj‖ went up.
    d0, d1 = np.linalg.norm(goal - p0, axis=1), np.linalg.norm(goal - p1, axis=1)
    assert np.all(d1 < d0 - 0.005), (d0, d1)
    # Within the 25 mm tolerance of that goal, so the bar now heads for the one after.
    assert np.all(np.asarray(state.info["goal_index"]) == j + 1)
    goal2 = jax.vmap(lambda i: env.goals(i)[0][i["goal_index"]])(state.info)
    assert np.allclose(np.asarray(state.metrics["position"]), -np.linalg.norm(goal2 - p1, axis=1), atol=1e-4)


def test_bi_push_trajectory_error_is_the_mean_path_distance_and_progress_and_approach_the_gains():
    env, reset, _ = compiled("bi_push")
    state = reset(jax.random.split(jax.random.PRNGKey(5), N))
    assert np.all(np.asarray(state.info["error_steps"]) == 0)  # the start pose is no sample: no step yet
    errors = []
    for _ in range(8):
        before = np.asarray(jax.vmap(env.object_poses)(state.pipeline_state)[:, 0, :2])
        state = rollout("bi_push", [[1.0, 0.1, 1.0, -0.1]], state)
        after = np.asarray(jax.vmap(env.object_poses)(state.pipeline_state)[:, 0, :2])
        errors.append(np.asarray(state.metrics["path_error_mm"]))
        last = np.asarray(jax.vmap(lambda i: env.goals(i)[0][-1])(state.info))
        gain = np.linalg.norm(last - before, axis=1) - np.linalg.norm(last - after, axis=1)
        assert np.allclose(np.asarray(state.metrics["progress"]), gain, atol=1e-6)
        assert np.allclose(np.asarray(state.metrics["path_error"]), -errors[-1] / 1000.0, atol=1e-7)
        # The approach is the step's fall in path distance (from 0: the bar starts on the path).
        previous = errors[-2] if len(errors) > 1 else np.zeros_like(errors[-1])
        assert np.allclose(np.asarray(state.metrics["path_approach"]), (previous - errors[-1]) / 1000.0, atol=1e-7)
    assert np.allclose(np.asarray(state.metrics["trajectory_error_mm"]), np.mean(errors, axis=0), atol=1e-3)
    assert np.all(np.asarray(state.metrics["progress"]) > 0)  # pushed forward, towards the last goal


def test_bi_push_path_distance_is_to_the_curve_between_its_samples():
    from bitouch_mjx.envs.bi_push import distance_to_path, path_angle, path_y

    dist = jax.jit(distance_to_path, static_argnums=(3, 4))
    period, x_range = 0.05, (-0.28, 0.10)
    for kind, param in ((0, 0.2), (1, 0.02)):
        for x in (-0.2771, -0.1003, 0.0417):  # between the 1.5 mm samples
            th = float(path_angle(x, kind, param, period))
            on = np.array([x, float(path_y(x, kind, param, period))])
            normal = np.array([-np.sin(th), np.cos(th)])
            assert float(dist(jnp.asarray(on), kind, param, period, x_range)) < 2e-6
            # 10 mm off along the normal is 10 mm from the path (the sine's radius is ≥ period² / a = 125 mm)
            off = float(dist(jnp.asarray(on + 0.01 * normal), kind, param, period, x_range))
            assert off == pytest.approx(0.01, abs=1e-5)


def test_bi_push_evaluation_takes_the_two_path_types_in_turn():
    env, _, _ = compiled("bi_push")
    assert env.eval_episodes == 20  # the paper's 20 tests, 10 of each type
    assert envs.make("bi_push", image_size=8, eval_tests_per_path=3, path_types=("sinusoidal",)).eval_episodes == 3
    ev = jax.jit(jax.vmap(env.eval_reset))(jax.random.split(jax.random.PRNGKey(3), N), jnp.arange(N))
    kind, param = np.asarray(ev.info["path_kind"]), np.asarray(ev.info["path_param"])
    np.testing.assert_array_equal(kind, [0, 1, 0, 1])
    assert np.all(np.abs(param[kind == 0]) <= 0.28) and np.all(np.abs(param[kind == 1]) <= 0.020)
    p = np.asarray(jax.vmap(env.object_poses)(ev.pipeline_state))[:, 0, :2]  # on its path, at the start x
    y = np.where(kind == 0, param * p[:, 0], param * np.sin(p[:, 0] / env.config.sine_period_m))
    np.testing.assert_allclose(p[:, 1], y, atol=1e-6)
    for bad in (dict(eval_tests_per_path=0), dict(path_types=("circle",)), dict(path_types=())):
        with pytest.raises(ValueError, match="eval_tests_per_path|path_types"):
            envs.make("bi_push", image_size=8, **bad)


def test_bi_push_goal_in_the_tcp_frame_is_ahead_and_to_the_side_of_the_pair():
    env = envs.make("bi_push", image_size=8)  # goal_in_tcp_frame is the default
    c, yaw = env.config, np.deg2rad(30.0)
    # Both TCPs yawed 30°, their midpoint at (-0.30, 0.01) m (task frame); goal 1 of the line y = 0.1 x.
    tcp_task = jnp.array([[-0.30, 0.11, 0.03, yaw], [-0.30, -0.09, 0.03, yaw]])
    info = dict(path_kind=jnp.int32(0), path_param=jnp.float32(0.1), goal_index=jnp.int32(0),
                target=tcp_task + jnp.array([*env._origin, 0.0]))
    obs = np.asarray(env.goal_obs(info))
    gx = c.path_x_m[0] + c.goal_spacing_m  # -0.255 m
    d = np.array([gx + 0.30, 0.1 * gx - 0.01])
    ahead, side = np.cos(yaw) * d[0] + np.sin(yaw) * d[1], -np.sin(yaw) * d[0] + np.cos(yaw) * d[1]
    tangent = np.arctan(0.1)
    np.testing.assert_allclose(obs[:4], [gx, 0.1 * gx, np.cos(tangent), np.sin(tangent)], atol=1e-6)
    np.testing.assert_allclose(obs[4:], [ahead, side, np.cos(tangent - yaw), np.sin(tangent - yaw)], atol=1e-6)
    assert ahead > 0 and side < 0  # the goal is ahead of the pair and, the pair yawed left of it, to its right
    assert env.goal_obs(dict(info, goal_index=jnp.int32(3))).shape == (8,)
    assert envs.make("bi_push", image_size=8, goal_in_tcp_frame=False).goal_obs(info).shape == (4,)


def test_bi_gather_reset_takes_no_step_and_a_task_step_must_keep_the_info_keys():
    env, reset, step = compiled("bi_gather")
    state = reset(jax.random.split(jax.random.PRNGKey(12), N))
    assert np.all(np.asarray(state.info["t"]) == 0) and np.all(np.asarray(state.info["success_step"]) == -1)
    state = step(state, jnp.zeros((N, env.action_size)))
    assert np.all(np.asarray(state.info["t"]) == 1)  # the line is rebuilt at t = 75, 150, ... as the paper's h

    class AddsAKey(bi_push.BiPush):
        def task_step(self, data, info, tcp):
            terms, done, metrics, info = super().task_step(data, info, tcp)
            return terms, done, metrics, dict(info, extra=jnp.zeros(()))

    with pytest.raises(TypeError, match="task_step must keep reset_task's info keys"):
        jax.eval_shape(AddsAKey(bi_push.default_config()).reset, jax.random.PRNGKey(0))


def test_bi_reorient_scripted_rotation_reaches_subgoals_and_success():
    env, reset, _ = compiled("bi_reorient")
    c = env.config
    state = reset(jax.random.split(jax.random.PRNGKey(5), N))
    info = info_of(state, 0)
    goal = float(info["goal_angle"])
    assert np.deg2rad(30) - 1e-6 <= abs(goal) <= np.deg2rad(90) + 1e-6
    task_step = jax.jit(env.task_step)
    tcp = jnp.asarray(env.rest_tcp_task)
    subgoals = []
    for k in range(1, c.n_subgoals + 1):  # turn the object onto each subgoal in turn
        d = with_object_pose(env, state, 0, jnp.zeros(2), goal * k / c.n_subgoals)
        _, done, m, info = task_step(d, info, tcp)
        subgoals.append(int(info["subgoal"]))
    assert subgoals == list(range(2, c.n_subgoals + 1)) + [c.n_subgoals]
    assert float(m["success"]) == 0.0  # at the final angle, but not yet held
    for _ in range(c.hold_steps - 1):
        _, done, m, info = task_step(d, info, tcp)
    assert float(m["success"]) == 1.0 and bool(done)
    assert float(m["orientation_error_deg"]) < 1e-3 and float(m["translation_error_mm"]) < 1e-3


def test_bi_reorient_goal_angles_favour_large():
    env, reset, _ = compiled("bi_reorient")
    state = reset(jax.random.split(jax.random.PRNGKey(6), 256))
    ang = np.rad2deg(np.abs(np.asarray(state.info["goal_angle"])))
    assert ang.min() >= 30 - 1e-4 and ang.max() <= 90 + 1e-4
    assert (ang > 60).mean() > 0.6  # bias 2: P(angle > 60°) = 1 - 0.5² = 0.75
    assert 0.3 < (np.asarray(state.info["goal_angle"]) > 0).mean() < 0.7  # both directions


def test_bi_gather_gum_line_and_rebuild():
    env, reset, _ = compiled("bi_gather")
    c = env.config
    state = reset(jax.random.split(jax.random.PRNGKey(7), N))
    p_o = np.asarray(jax.vmap(env.object_poses)(state.pipeline_state))[:, :, :2]
    x, y = p_o[..., 0], p_o[..., 1]
    assert np.all((x[:, 0] <= -0.05 + 1e-6) & (x[:, 0] >= -0.2 - 1e-6) & (x[:, 1] >= 0.05 - 1e-6))
    assert np.all((y[:, 0] <= 1e-6) & (y[:, 0] >= -0.1 - 1e-6) & (y[:, 1] >= -1e-6) & (y[:, 1] <= 0.1 + 1e-6))
    gum = np.asarray(state.info["gum"])
    for k in range(N):  # through both cube centres, n points equally spaced between them
        a, b = p_o[k]
        assert np.allclose(np.cross(gum[k] - a, b - a), 0.0, atol=1e-8)
        assert np.allclose(np.linalg.norm(np.diff(gum[k], axis=0), axis=1), np.linalg.norm(b - a) / 11, atol=1e-6)
    # Rebuilt only at multiples of h: move the cubes and step task_step through t = h.
    info = info_of(state, 0)
    tcp = jnp.asarray(env.rest_tcp_task)
    d = with_object_pose(env, state, 0, jnp.array([-0.03, 0.02]), 0.0)
    task_step = jax.jit(env.task_step)
    info = dict(info, t=jnp.asarray(c.gum_interval - 2, jnp.int32))
    _, _, _, info1 = task_step(d, info, tcp)
    assert np.allclose(info1["gum"], info["gum"])  # t = h - 1: unchanged
    r1, _, m1, info2 = task_step(d, info1, tcp)
    new_a = np.array([-0.03, 0.02])
    assert np.allclose(np.cross(np.asarray(info2["gum"]) - new_a, p_o[0, 1] - new_a), 0.0, atol=1e-8)
    # Progress: the gap the cubes closed since the last step (reset's gap, then the moved cube's).
    gap0, gap1 = np.linalg.norm(p_o[0, 0] - p_o[0, 1]), np.linalg.norm(new_a - p_o[0, 1])
    assert float(info["gap_prev"]) == pytest.approx(gap0, abs=1e-6)
    r0, _, m0, _ = task_step(d, info, tcp)
    assert float(r0["progress"]) == pytest.approx(gap0 - gap1, abs=1e-5)
    assert float(m0["start_distance_mm"]) == pytest.approx(gap0 * 1000, abs=1e-3)
    assert float(m1["start_distance_mm"]) == pytest.approx(gap0 * 1000, abs=1e-3)  # the start's, kept
    assert float(r1["progress"]) == pytest.approx(0.0, abs=1e-6)  # nothing moved between the two steps


def test_bi_gather_tcp_line_source():
    env = envs.make("bi_gather", image_size=32, gum_line="tcps")
    state = jax.jit(env.reset)(jax.random.PRNGKey(8))
    tcp = np.asarray(env.measured_tcp(state.pipeline_state))[:, :2]
    gum = np.asarray(state.info["gum"])
    assert np.allclose(np.cross(gum - tcp[0], tcp[1] - tcp[0]), 0.0, atol=1e-6)
    # The one-run curriculum: an env's first gum_objects_episodes episodes rebuild the line through the
    # cubes, later ones (and evaluation, which has no episode counter) through the TCPs.
    env = envs.make("bi_gather", image_size=32, gum_line="tcps", gum_objects_episodes=1)
    task_step = jax.jit(env.task_step)
    p_o = np.asarray(env.object_poses(state.pipeline_state))[:, :2]
    tcp_rest = jnp.asarray(env.rest_tcp_task)  # the TCPs at rest, well off the cubes' line
    info = dict(state.info, t=jnp.asarray(env.config.gum_interval - 1, jnp.int32))
    n = env.config.gum_points
    for done, (a, b) in ((0, p_o), (1, np.asarray(tcp_rest)[:, :2]), (None, np.asarray(tcp_rest)[:, :2])):
        step_info = info if done is None else dict(info, episodes_done=jnp.asarray(done, jnp.int32))
        gum = np.asarray(task_step(state.pipeline_state, step_info, tcp_rest)[3]["gum"])
        assert np.allclose(np.cross(gum - a, b - a), 0.0, atol=1e-8), done
        assert np.allclose(gum[0], a + (b - a) / (n + 1), atol=1e-6), done


def test_bi_gather_perturbation_changes_velocity_by_impulse():
    from bitouch_mjx.models.sim import physics_steps

    env, reset, _ = compiled("bi_gather")
    state = reset(jax.random.split(jax.random.PRNGKey(9), N))
    info = info_of(state, 0)
    d = jax.tree.map(lambda x: x[0], state.pipeline_state)
    force = 5.0
    info = dict(info, t=jnp.asarray(0, jnp.int32), perturb_step=info["perturb_step"].at[0].set(0),
                perturb_count=jnp.asarray(1, jnp.int32), perturb_force=info["perturb_force"].at[0].set(force),
                perturb_dir=info["perturb_dir"].at[0].set(np.pi / 2),
                perturb_obj=info["perturb_obj"].at[0].set(1))
    d, info = env.perturb(d, info)
    model = env._model(info)
    d1 = jax.jit(physics_steps, static_argnums=3)(model, d, d.ctrl, env.perturb_substeps)
    dof = int(env._obj_dof[1])
    dv = float(d1.qvel[dof + 1] - d.qvel[dof + 1])
    expected = force * env.config.perturbation_duration_s / env.config.cube_mass_kg  # F Δt / m along +y
    assert dv == pytest.approx(expected, rel=0.10)
    assert float(info["perturbations"]) == 1.0


def test_bi_gather_evaluation_schedules_each_perturbation_count_in_turn():
    """The paper's Table III protocol: episode i gets count 1 + i mod 6; training keeps its drawn count, and
    only the first perturb_count of the drawn slots ever push."""
    env = envs.make("bi_gather", image_size=32)
    assert env.eval_episodes == 30  # 5 tests per count, 1 to 6
    keys = jax.random.split(jax.random.PRNGKey(3), 14)
    # one program: run eagerly, the two resets compiled ~700 small ops for 44 s
    plain, ev = jax.jit(lambda k: (jax.vmap(env.reset)(k), jax.vmap(env.eval_reset)(k, jnp.arange(14))))(keys)
    np.testing.assert_array_equal(np.asarray(ev.info["perturb_count"]), 1 + np.arange(14) % 6)
    for key in ("perturb_step", "perturb_force", "gap_start"):  # the same episodes otherwise
        np.testing.assert_array_equal(np.asarray(ev.info[key]), np.asarray(plain.info[key]))
    drawn = np.asarray(plain.info["perturb_count"])
    assert drawn.min() >= 0 and drawn.max() <= 6
    # Which slots push: step each scheduled time and count the pushes an episode gets.
    i = 4  # count 5 in evaluation
    info = jax.tree.map(lambda x: x[i], ev.info)
    d = jax.tree.map(lambda x: x[i], ev.pipeline_state)
    perturb = jax.jit(env.perturb)
    pushes = 0
    for t in sorted(set(np.asarray(info["perturb_step"]).tolist())):
        d2, info2 = perturb(d, dict(info, t=jnp.asarray(t, jnp.int32)))
        pushes += int(info2["perturbations"] - info["perturbations"])
        assert (np.abs(np.asarray(d2.xfrc_applied)).sum() > 0) == bool(info2["perturbations"] > info["perturbations"])
    assert pushes == 5  # the first five slots, and no other
    # Two slots on one step push their own cubes: 2 N along +x on cube 1, 3 N along +y on cube 2.
    two = dict(info, t=jnp.asarray(7, jnp.int32), perturb_step=info["perturb_step"].at[:2].set(7),
               perturb_force=info["perturb_force"].at[:2].set(jnp.array([2.0, 3.0])),
               perturb_dir=info["perturb_dir"].at[:2].set(jnp.array([0.0, np.pi / 2])),
               perturb_obj=info["perturb_obj"].at[:2].set(jnp.array([0, 1])))
    d2, info2 = perturb(d, two)
    xfrc = np.asarray(d2.xfrc_applied)
    np.testing.assert_allclose(xfrc[env._obj_bodies[0], :3], [2.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(xfrc[env._obj_bodies[1], :3], [0.0, 3.0, 0.0], atol=1e-6)
    assert float(info2["perturbations"] - info["perturbations"]) == 2.0
    for bad in ((3, 2), (1, 2, 3)):
        with pytest.raises(ValueError, match="eval_perturbation_count"):
            envs.make("bi_gather", eval_perturbation_count=bad)


def test_table_friction_randomisation_scales_a_sliding_cubes_deceleration():
    """A cube sliding on the table slows at μ·s·g: μ = 0.065 (object-table), s the episode's scale."""
    from bitouch_mjx.models.sim import physics_steps

    env, reset, _ = compiled("bi_gather")
    state = reset(jax.random.split(jax.random.PRNGKey(9), N))
    info = info_of(state, 0)
    assert info["dynamics"] == {}  # nothing randomised by default
    d = jax.tree.map(lambda x: x[0], state.pipeline_state)
    dof = int(env._obj_dof[0])  # cube 1 moves in +x, towards cube 2 and away from its own sensor
    substep = jax.jit(physics_steps, static_argnums=3)
    v0, n = 0.2, 20
    for scale in (1.0, 2.0):
        model = env._model(dict(info, dynamics={"table_friction": jnp.asarray(scale)}))
        # committed as the step's output will be (the model is), or the second call compiles again (18 s)
        x = jax.device_put(d.replace(qvel=d.qvel.at[dof].set(v0)), jax.devices()[0])
        for _ in range(n):
            x = substep(model, x, x.ctrl, 1)
        dv = v0 - float(x.qvel[dof])
        expected = 0.065 * scale * 9.81 * n * env.config.sim_dt_s  # 0.064 m/s at s = 1, 0.128 at s = 2
        assert dv == pytest.approx(expected, rel=0.05), scale


def test_randomised_dynamics_are_drawn_per_episode_and_leave_the_other_draws_alone():
    ranges = dict(tip_friction=(0.5, 1.5), table_friction=(1.0, 1.0), skin_stiffness=(0.8, 1.2),
                  object_mass=(0.5, 2.0))
    env = envs.make("bi_gather", tactile_enabled=False, randomise=ranges)
    plain = envs.make("bi_gather", tactile_enabled=False)
    keys = jax.random.split(jax.random.PRNGKey(3), 8)
    state, base = jax.jit(jax.vmap(env.reset))(keys), jax.jit(jax.vmap(plain.reset))(keys)
    dyn = state.info["dynamics"]
    assert sorted(dyn) == ["object_mass", "skin_stiffness", "tip_friction"]  # a (1, 1) range is not drawn
    # the critic sees the scales, in DYNAMICS_RANDOMISED's order, after the plain env's privileged vector
    priv, n = np.asarray(state.obs["privileged"]), plain.observation_size["privileged"][0]
    assert env.observation_size["privileged"] == (n + 3,)
    scales = np.stack([np.asarray(dyn[k]) for k in ("tip_friction", "skin_stiffness", "object_mass")], -1)
    assert np.allclose(priv[:, n:], scales) and np.allclose(priv[:, :n], base.obs["privileged"])
    for name in dyn:
        lo, hi = ranges[name]
        v = np.asarray(dyn[name])
        assert np.all((v >= lo) & (v <= hi)) and len(np.unique(v)) == 8, name
    mass = np.asarray(state.info["object"].mass)
    ratio = mass / np.asarray(base.info["object"].mass)
    assert np.all((ratio >= 0.5) & (ratio <= 2.0)) and len(np.unique(ratio[:, 0])) == 8
    assert np.allclose(ratio[:, 0], ratio[:, 1]) and np.allclose(ratio[:, 0], dyn["object_mass"])  # one per episode
    for key in ("perturb_step", "perturb_force", "gap_start"):  # the task's own draws are unchanged
        assert np.array_equal(np.asarray(state.info[key]), np.asarray(base.info[key])), key
    info0 = jax.tree.map(lambda x: x[0], state.info)
    model, m = env._model(info0), env.mj_model
    s_tip, s_skin = float(info0["dynamics"]["tip_friction"]), float(info0["dynamics"]["skin_stiffness"])
    friction = np.asarray(model.pair_friction)[:, 0]
    assert np.allclose(friction[env._tip_pairs], 0.65 * s_tip, rtol=1e-5)
    assert np.allclose(friction[env._table_pairs], 0.065, rtol=1e-5)
    others = np.setdiff1d(np.arange(m.npair), np.concatenate([env._tip_pairs, env._table_pairs]))
    assert len(others) == 1 and np.allclose(friction[others], m.pair_friction[others, 0])  # cube-cube
    k_skin = env.config.skin_stiffness_npm * s_skin  # bi_gather's skin: 45 N/m as built
    assert np.allclose(np.asarray(model.jnt_stiffness)[env._core_joints], k_skin, rtol=1e-5)
    cpu_model, _ = env.to_mujoco(jax.tree.map(lambda x: x[0], state))  # the CPU copy agrees
    assert np.allclose(cpu_model.pair_friction[env._tip_pairs, 0], 0.65 * s_tip, rtol=1e-5)
    with pytest.raises(ValueError, match="randomise.tip_friction"):
        envs.make("bi_gather", tactile_enabled=False, randomise=dict(ranges, tip_friction=(0.0, 1.0)))


def test_image_randomisation_reaches_the_tactile_observation():
    keys = jax.random.split(jax.random.PRNGKey(4), 4)
    noisy = envs.make("bi_reorient", image_size=16, randomise=dict(image_noise=0.05))
    plain = envs.make("bi_reorient", image_size=16)
    seen = np.asarray(jax.jit(jax.vmap(noisy.reset))(keys).obs[TACTILE_KEY])
    clean = np.asarray(jax.jit(jax.vmap(plain.reset))(keys).obs[TACTILE_KEY])
    # The sensors start clear of the object, so the clean images are 0, and images are clipped to [0, 1]:
    # noise N(0, σ²) shows as max(0, n), positive half the time, with mean σ/√(2π) = 0.0199.
    assert np.all(clean == 0.0)
    assert np.mean(seen > 0) == pytest.approx(0.5, abs=0.05)  # 2,048 pixels
    assert np.mean(seen) == pytest.approx(0.05 / np.sqrt(2 * np.pi), rel=0.1)
    with pytest.raises(ValueError, match="randomise.image_gain"):
        envs.make("bi_reorient", image_size=16, randomise=dict(image_gain=-0.1))


def test_bi_lift_yaw_ignores_a_half_turn_about_the_contact_line():
    def quat(axis, angle):
        return jnp.concatenate([jnp.array([np.cos(angle / 2)]), np.sin(angle / 2) * jnp.asarray(axis, jnp.float32)])

    def mul(a, b):  # Hamilton product: rotation b, then a
        w1, v1, w2, v2 = a[0], a[1:], b[0], b[1:]
        return jnp.concatenate([jnp.array([w1 * w2 - v1 @ v2]), w1 * v2 + w2 * v1 + jnp.cross(v1, v2)])

    deg = np.pi / 180
    yaw30 = quat([0, 0, 1], 30 * deg)
    assert float(bi_lift.long_axis_yaw(yaw30)) == pytest.approx(30 * deg, abs=1e-6)
    # A half-turn about the body's long (y) axis, then the 30° yaw: the long axis still points 30° round.
    assert float(bi_lift.long_axis_yaw(mul(yaw30, quat([0, 1, 0], np.pi)))) == pytest.approx(30 * deg, abs=1e-5)
    # A 40° tilt about the body's x axis leaves the long axis' heading alone too.
    assert float(bi_lift.long_axis_yaw(mul(yaw30, quat([1, 0, 0], 40 * deg)))) == pytest.approx(30 * deg, abs=1e-5)


def test_bi_lift_progress_is_the_height_gained_towards_the_top_goal():
    env, reset, _ = compiled("bi_lift")
    state = reset(jax.random.split(jax.random.PRNGKey(11), N))
    info = info_of(state, 0)
    d = jax.tree.map(lambda x: x[0], state.pipeline_state)
    z_adr = int(env._obj_qpos[0]) + 2
    tcp = jnp.asarray(env.rest_tcp_task)
    task_step = jax.jit(env.task_step)
    # The object rises 10 mm straight up, under the top goal: 10 mm closer to it; then 15 mm down.
    up = d.replace(qpos=d.qpos.at[z_adr].add(0.010))
    r1, _, _, info1 = task_step(up, info, tcp)
    assert float(r1["progress"]) == pytest.approx(0.010, abs=1e-5)
    r2, _, _, _ = task_step(d.replace(qpos=d.qpos.at[z_adr].add(-0.005)), info1, tcp)
    assert float(r2["progress"]) == pytest.approx(-0.015, abs=1e-5)
    # Thrown 0.15 m sideways from 10 mm up: dropped, and the 10 mm gained are handed back.
    x_adr = int(env._obj_qpos[0])
    r3, done, _, _ = task_step(up.replace(qpos=up.qpos.at[x_adr].add(0.15)), info1, tcp)
    assert float(done) == 1.0
    assert float(r3["progress"]) == pytest.approx(-0.010, abs=1e-5)


def test_bi_lift_ends_once_the_rising_sensors_have_left_the_object_behind():
    # The sensors rise at 5 mm/s whatever the policy does, so an object they lost (or never gripped) stays
    # on the table: 30 mm below their centres, where the tips are past its top face, the episode ends.
    env, reset, _ = compiled("bi_lift")
    state = reset(jax.random.split(jax.random.PRNGKey(11), N))
    info = info_of(state, 0)
    d = jax.tree.map(lambda x: x[0], state.pipeline_state)
    z_obj = float(env.object_poses(d)[0, 2])
    tcp = jnp.asarray(env.rest_tcp_task)
    task_step = jax.jit(env.task_step)
    for lag, ends in [(0.0, 0.0), (0.029, 0.0), (0.031, 1.0)]:
        _, done, _, _ = task_step(d, info, tcp.at[:, 2].set(z_obj + lag))
        assert float(done) == ends, lag


def test_bi_reorient_evaluates_on_uniform_goal_angles_and_trains_on_larger_ones(monkeypatch):
    # Paper: tests draw the goal from U(30°, 90°) (mean 60°); training draws larger angles more often:
    # with bias 2, p ∝ (angle - 30°), mean 30° + 60° · 2/3 = 70°.
    env, _, _ = compiled("bi_reorient")
    obj = env.sample_objects(jax.random.PRNGKey(0))
    draw = jax.jit(jax.vmap(lambda k, bias: env.reset_task(k, obj, angle_bias=bias)[2]["goal_angle"],
                            in_axes=(0, None)), static_argnums=1)
    keys = jax.random.split(jax.random.PRNGKey(1), 4000)
    for bias, mean in [(None, 70.0), (env.config.eval_large_angle_bias, 60.0)]:
        angles = np.degrees(np.abs(np.asarray(draw(keys, bias))))
        assert angles.min() >= 30.0 - 1e-4 and angles.max() <= 90.0 + 1e-4
        assert angles.mean() == pytest.approx(mean, abs=1.0), bias
    seen = []
    monkeypatch.setattr(env, "reset", lambda rng, **kw: seen.append(kw))
    env.eval_reset(jax.random.PRNGKey(0), 3)
    assert seen == [{"angle_bias": 1.0}]


def test_the_nan_guard_zeroes_what_is_not_finite_and_counts_the_step():
    obs = {TACTILE_KEY: jnp.array([[0.5, jnp.nan]]), "proprio": jnp.array([1.0, jnp.inf, -jnp.inf])}
    clean, reward, counted = zero_nonfinite(obs, jnp.asarray(3.0), False)
    np.testing.assert_array_equal(clean[TACTILE_KEY], [[0.5, 0.0]])  # the finite entries are kept
    np.testing.assert_array_equal(clean["proprio"], [1.0, 0.0, 0.0])
    assert float(reward) == 3.0 and float(counted) == 1.0
    _, reward, counted = zero_nonfinite({"proprio": jnp.ones(2)}, jnp.asarray(jnp.nan), False)
    assert float(reward) == 0.0 and float(counted) == 1.0  # a non-finite reward alone counts too
    finite = {"proprio": jnp.array([0.25, -4.0])}
    clean, reward, counted = zero_nonfinite(finite, jnp.asarray(-2.0), False)
    np.testing.assert_array_equal(clean["proprio"], finite["proprio"])
    assert float(reward) == -2.0 and float(counted) == 0.0
    # an unstable step (the physics state was sanitised): every observation and the reward are 0
    clean, reward, counted = zero_nonfinite(finite, jnp.asarray(-2.0), jnp.asarray(True))
    np.testing.assert_array_equal(clean["proprio"], [0.0, 0.0])
    assert float(reward) == 0.0 and float(counted) == 0.0


def test_bi_reorient_unstable_world_is_reset_and_counted():
    env, reset, step = compiled("bi_reorient")
    state = reset(jax.random.split(jax.random.PRNGKey(10), N))
    state = rollout("bi_reorient", [np.zeros(6)] * 2, state)
    before = {k: float(v[1]) for k, v in state.metrics.items() if k != "unstable"}
    bad = state.pipeline_state.replace(qvel=state.pipeline_state.qvel.at[1].set(jnp.nan))
    state = step(state.replace(pipeline_state=bad), jnp.zeros((N, 6)))
    assert finite(state.obs) and finite(state.reward) and finite(state.pipeline_state.qpos)
    assert np.asarray(state.metrics["unstable"]).tolist() == [0.0, 1.0, 0.0, 0.0]
    # its task metrics are the last measured ones, not those of the sanitised (zeroed) state
    assert {k: float(state.metrics[k][1]) for k in before} == before
    assert float(state.done[1]) == 1.0 and float(state.info["episode_metrics"]["unstable"][1]) == 1.0
    # World 1 starts afresh: its object is back at the centre, the other worlds carry on.
    obj = np.asarray(jax.vmap(env.object_poses)(state.pipeline_state))
    assert np.linalg.norm(obj[1, 0, :2]) < 1e-6
    state = step(state, jnp.zeros((N, 6)))
    assert np.asarray(state.metrics["unstable"]).sum() == 0 and finite(state.obs)


def test_bi_lift_sensors_start_within_the_indentation_range_of_the_end_faces():
    env, reset, _ = compiled("bi_lift")
    state = reset(jax.random.split(jax.random.PRNGKey(12), N))
    half_length = np.asarray(state.info["object"].size)[:, 0, 1]
    target_y = np.asarray(state.info["target"])[:, :, 1]  # task frame: the object's centre at y = 0
    assert np.all(target_y[:, 0] < 0) and np.allclose(target_y[:, 0], -target_y[:, 1], atol=1e-6)
    indentation = half_length - np.abs(target_y[:, 1])
    assert np.allclose(indentation, 0.005, atol=1e-6)  # the original's 5 mm in, every episode
    # The option: drawn per episode from a range that includes a gap.
    gap = envs.make("bi_lift", tactile_enabled=False, start_indentation_range_m=(-0.005, 0.005))
    obj = gap.sample_objects(jax.random.PRNGKey(0))
    targets = jax.jit(jax.vmap(lambda k: gap.reset_task(k, obj)[1]))(jax.random.split(jax.random.PRNGKey(1), 64))
    indentation = float(obj.size[0, 1]) - np.abs(np.asarray(targets[:, 1, 1]))
    assert indentation.min() >= -0.005 - 1e-6 and indentation.max() <= 0.005 + 1e-6
    assert np.ptp(indentation) > 0.008  # drawn per episode, not one fixed start


def test_the_cpu_copy_of_a_reset_state_has_the_episodes_object_and_no_mujoco_warning():
    env, reset, _ = compiled("bi_reorient")
    state = jax.tree.map(lambda x: x[0], reset(jax.random.split(jax.random.PRNGKey(5), N)))
    model, data = env.to_mujoco(state)  # what evaluate --video renders
    b, g = int(env._obj_bodies[0]), int(env._obj_geoms[0])
    size, mass = np.asarray(state.info["object"].size[0]), float(state.info["object"].mass[0])
    a, bb, c = 2 * size  # full edge lengths (m)
    assert model.geom_size[g] == pytest.approx(size)
    assert model.body_mass[b] == pytest.approx(mass)
    # solid box: I_xx = m (b² + c²) / 12, and so on (kg m²)
    assert model.body_inertia[b] == pytest.approx(mass / 12 * np.array([bb**2 + c**2, a**2 + c**2, a**2 + bb**2]),
                                                  rel=1e-5)
    # positions as the MJX state has them (m), and no warning (a reset state's mass matrix is zero in MJX)
    assert data.xpos[b] == pytest.approx(np.asarray(state.pipeline_state.xpos[b]), abs=1e-5)
    assert all(w.number == 0 for w in data.warning)


_BOX_ON_PLANE = """<mujoco><worldbody><geom type="plane" size="1 1 .1"/>
  <body pos="0 0 .1"><freejoint/><geom type="box" size=".05 .05 .05"/></body></worldbody></mujoco>"""


@pytest.mark.parametrize("impl", ["jax", "warp"])
def test_auto_reset_merge_takes_done_worlds_from_the_fresh_batch(impl):
    """The wrapper's merge_worlds (mjx's Data.where vmapped over worlds): for the JAX impl the leaf-wise
    where the wrapper always did; for Warp the same on every world's fields, and the contact buffer shared
    by all worlds (no world axis) is kept from the old batch instead of being broadcast."""
    import mujoco
    from mujoco import mjx

    from bitouch_mjx.envs.wrappers import merge_worlds

    if impl == "warp":
        pytest.importorskip("warp")
    m = mujoco.MjModel.from_xml_string(_BOX_ON_PLANE)
    mx = mjx.put_model(m, impl=impl)
    kw = dict(impl="warp", naconmax=16) if impl == "warp" else {}

    def world(z):
        d = mjx.make_data(m, **kw)
        return mjx.forward(mx, d.replace(qpos=d.qpos.at[2].set(z)))

    old = jax.jit(jax.vmap(world))(jnp.array([0.04, 0.3, 0.04, 0.3]))  # worlds 0, 2 in contact
    new = jax.jit(jax.vmap(world))(jnp.array([0.5, 0.6, 0.7, 0.8]))
    done = jnp.array([True, False, False, True])
    merged = jax.jit(merge_worlds)(done, new, old)
    for name in ("qpos", "xpos", "qacc"):
        want = np.where(np.asarray(done).reshape((4,) + (1,) * (getattr(old, name).ndim - 1)),
                        np.asarray(getattr(new, name)), np.asarray(getattr(old, name)))
        np.testing.assert_array_equal(np.asarray(getattr(merged, name)), want)
    if impl == "jax":
        leafwise = jax.tree_util.tree_map(
            lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (b.ndim - 1)), a, b), new, old)
        for a, b in zip(jax.tree_util.tree_leaves(merged), jax.tree_util.tree_leaves(leafwise)):
            assert a.shape == b.shape and a.dtype == b.dtype
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    else:
        assert merged._impl.contact__pos.shape == old._impl.contact__pos.shape == (16, 3)
        np.testing.assert_array_equal(np.asarray(merged._impl.contact__pos), np.asarray(old._impl.contact__pos))
        np.testing.assert_array_equal(np.asarray(merged._impl.nacon), np.asarray(old._impl.nacon))


def test_warp_env_silences_iteration_cap_warnings_but_not_buffer_overflows():
    pytest.importorskip("warp")
    from mujoco.mjx.third_party.mujoco_warp import OverflowType as O

    env = envs.make("bi_lift", impl="warp", warp_naconmax=64, tactile_enabled=False)
    mask = int(env.mjx_model.opt._impl.warn_overflow)
    assert not mask & int(O.ITERATIONS | O.LS_ITERATIONS)
    assert mask & int(O.NARROWPHASE) and mask & int(O.NEFC)  # contacts or constraint rows dropped: still said


def test_warp_env_built_without_a_contact_buffer_says_how_to_size_it_at_reset():
    pytest.importorskip("warp")
    env = envs.make("bi_lift", impl="warp", tactile_enabled=False)  # train/evaluate/bench size it
    with pytest.raises(ValueError, match="warp_contacts_per_world x its worlds"):
        env.reset(jax.random.PRNGKey(0))


def _move_object(env, d, xyz, yaw):
    adr = int(env._obj_qpos[0])
    q = d.qpos.at[adr:adr + 3].set(jnp.asarray(xyz) + jnp.asarray(env._origin))
    return d.replace(qpos=q.at[adr + 3:adr + 7].set(jnp.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])))


@pytest.mark.parametrize("task", [*envs.TASKS, "bi_gather_tcps"])
def test_the_robots_goal_tracker_advances_as_task_step_does(task):
    # deploy.goals mirrors each task's goal advance and its failure ends: fed the same object poses step by
    # step, its goal observation, success and failure must stay the env's, through every subgoal to success.
    from bitouch_mjx.deploy import goals

    if task == "bi_gather_tcps":  # the curriculum's second line: through the TCPs
        task, env = "bi_gather", envs.make("bi_gather", image_size=32, gum_line="tcps")
        state = jax.jit(env.reset)(jax.random.PRNGKey(8))
        info, d0 = dict(state.info), state.pipeline_state
    else:
        env, reset, _ = compiled(task)
        state = reset(jax.random.split(jax.random.PRNGKey(12), N))
        info, d0 = info_of(state, 0), jax.tree.map(lambda x: x[0], state.pipeline_state)
    c = env.config
    tcp = jnp.asarray(env.rest_tcp_task)
    start = np.asarray(env.object_poses(d0))
    task_step = jax.jit(env.task_step)
    z = float(start[0, 2])
    if task == "bi_reorient":
        g = float(info["goal_angle"])
        path = [((0, 0, z), g * k / c.n_subgoals) for k in range(1, c.n_subgoals + 1)]
        path += [((0, 0, z), g)] * (c.hold_steps - 1)
        off = ((0.1, 0.0, z), 0.0)  # drifted 100 mm from its start: the env ends the episode
    elif task == "bi_push":
        p, th = (np.asarray(a) for a in env.goals(info))
        first = int(info["goal_index"])
        path = [((*p[i], z), float(th[i])) for i in range(first, c.n_goals)]
        off = ((*(p[first] + [0.0, 0.15]), z), 0.0)  # 150 mm off the path
    elif task == "bi_lift":
        path = [((0, 0, z + c.goal_spacing_m * k + 0.004), 0.0) for k in range(c.n_goals)]
        off = ((0.0, 0.0, float(tcp[:, 2].mean()) - 0.05), 0.0)  # dropped: 50 mm below the sensors
    else:  # bi_gather: cube 1 moves, the line is rebuilt at step h, then the cubes meet
        info = dict(info, t=jnp.asarray(c.gum_interval - 3, jnp.int32))
        cube2 = start[1, :2]
        path = [((-0.05, -0.01, z), 0.1)] * 3 + [((*(cube2 - [0.08, 0.0]), z), 0.0)]
        off = ((-0.05, -0.01, -0.1), 0.0)  # fallen off the table
    if task in ("bi_reorient", "bi_push"):  # a few mm off the start or the path, by a different amount each
        # step, so that the drift and the mean path error below are not zero
        path = [((x + 0.001 * (i % 4), y + 0.0015 * (i % 3), zz), yaw) for i, ((x, y, zz), yaw) in enumerate(path)]
    success = {"bi_lift": "goal_reached"}.get(task, "success")

    def same_metrics(tracker, m, where):
        assert tracker.metrics and set(tracker.metrics) <= set(m), sorted(tracker.metrics)
        for key, value in tracker.metrics.items():
            assert value == pytest.approx(float(m[key]), abs=1e-3), (key, where)

    def tracker_at(steps):
        tracker = goals.from_episode(env, info, tcp, start)
        tracker.steps = steps
        return tracker

    # One step to an off pose: both end the episode as a failure
    d = _move_object(env, d0, *off)
    _, done, m, _ = task_step(d, info, tcp)
    tracker = tracker_at(int(info.get("t", 0)))
    tracker.update(tcp, np.asarray(env.object_poses(d)))
    assert bool(done) and not bool(m[success]) and tracker.failed and not tracker.success
    same_metrics(tracker, m, off)
    # The path to success
    tracker, seen, step_info = tracker_at(int(info.get("t", 0))), [], info
    for xyz, yaw in path + path[-1:]:  # and one step past success: the goal counters stop where the env's do
        d = _move_object(env, d0, xyz, yaw)
        _, done, m, step_info = task_step(d, step_info, tcp)
        tracker.update(tcp, np.asarray(env.object_poses(d)))
        want = np.asarray(env.goal_obs(dict(step_info, target=step_info["target"])))
        assert np.allclose(tracker.observation(step_info["target"]), want, atol=1e-6), (xyz, yaw)
        assert tracker.success == bool(m[success]), (xyz, yaw)
        assert tracker.failed == (bool(done) and not bool(m[success])), (xyz, yaw)
        same_metrics(tracker, m, (xyz, yaw))  # and the env's evaluation metrics on the same poses (mm, degrees)
        seen.append(tracker.success)
    assert seen[-2:] == [True, True] and not any(seen[:-2]), seen
    if task == "bi_gather":  # rebuilt at t = h through the moved cube, or through the TCPs
        a, b = ((-0.05, -0.01), cube2) if c.gum_line == "objects" else np.asarray(tcp)[:, :2]
        assert np.allclose(tracker.info["gum"][0], np.asarray(a) + (np.asarray(b) - a) / 11, atol=1e-6)
