"""Each task's default configuration is the paper's task (Sec. III-C and IV-A; the original code's where the
paper is silent, docs/reference.md §4): its action, episode length, start ranges, ε, GUM and perturbations.
Config-level checks: envs are built (no MJX compile), resets are drawn without physics."""
import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bitouch_mjx import envs
from bitouch_mjx.observation import TACTILE_KEY
from bitouch_mjx.ppo import checkpoint, config

DEG = np.pi / 180.0
POLICIES = Path(__file__).resolve().parent.parent / "policies"


@functools.lru_cache(maxsize=None)
def _make(task, items):
    return envs.make(task, tactile_enabled=False, **dict(items))


def make(task, **overrides):
    """The task's env without images, built once per set of overrides (a model build, no compile)."""
    return _make(task, tuple(sorted(overrides.items())))


# --- actions (Sec. III-C: "bi-reorienting 6-D: x, y, Rz; bi-pushing x, Rz; bi-gathering y, Rz") ---------
@pytest.mark.parametrize("task, axes, speed_mps, yaw_dps", [
    ("bi_push", ("x", "rz"), 0.010, 5.0),  # original: 10 mm/s, 5°/s
    ("bi_reorient", ("x", "y", "rz"), 0.005, 10.0),
    ("bi_gather", ("y", "rz"), 0.005, 10.0),
    ("bi_lift", ("x",), 0.005, 10.0),
])
def test_each_tasks_action_is_the_papers(task, axes, speed_mps, yaw_dps):
    env = make(task)
    assert env.controller.cfg.action_axes == axes
    assert env.action_size == 2 * len(axes)
    assert env.controller.cfg.max_speed_mps == pytest.approx(speed_mps)
    assert np.rad2deg(env.controller.cfg.max_yaw_rate_radps) == pytest.approx(yaw_dps)


def _one_step(env, action):
    """Each TCP's (forward, sideways) move in mm, in its own frame, for one control step from rest."""
    start = jnp.asarray(env.rest_tcp)
    moved = np.asarray(env.controller.integrate(start, jnp.asarray(action, jnp.float32)), np.float64)
    d, yaw = moved[:, :2] - np.asarray(start)[:, :2], np.asarray(start)[:, 3]
    forward = d[:, 0] * np.cos(yaw) + d[:, 1] * np.sin(yaw)
    side = -d[:, 0] * np.sin(yaw) + d[:, 1] * np.cos(yaw)
    return forward * 1000, side * 1000, np.rad2deg(moved[:, 3] - np.asarray(start)[:, 3])


def test_bi_gather_sensors_advance_at_4mm_per_s_by_themselves_and_the_action_steers():
    env = make("bi_gather")
    # Zero action: 0.8 x 5 mm/s for 0.1 s along each sensor's axis, nothing sideways, no turn.
    forward, side, turn = _one_step(env, np.zeros((2, 2)))
    assert np.allclose(forward, 0.4, atol=1e-4) and np.allclose(side, 0.0, atol=1e-4) and np.allclose(turn, 0.0)
    # Full sideways and turn: 0.5 mm to the side (TCP-frame y), 1° of turn, the forward speed unchanged.
    forward, side, turn = _one_step(env, np.array([[1.0, 1.0], [-1.0, -1.0]]))
    assert np.allclose(forward, 0.4, atol=1e-4)
    assert np.allclose(side, [0.5, -0.5], atol=1e-4) and np.allclose(turn, [1.0, -1.0], atol=1e-4)
    # The forward-speed option: the action is the forward speed itself (no automatic speed).
    env = make("bi_gather", action="forward")
    assert env.controller.cfg.action_axes == ("x", "rz")
    forward, side, _ = _one_step(env, np.zeros((2, 2)))
    assert np.allclose(forward, 0.0, atol=1e-6)
    forward, _, _ = _one_step(env, np.array([[1.0, 0.0], [0.5, 0.0]]))
    assert np.allclose(forward, [0.5, 0.25], atol=1e-4)
    with pytest.raises(ValueError, match="action must be one of"):
        make("bi_gather", action="sideways")


def test_bi_push_forward_speed_is_the_action_and_the_originals_drive_an_option():
    forward, _, _ = _one_step(make("bi_push"), np.array([[-1.0, 0.0], [0.5, 0.0]]))
    assert np.allclose(forward, [-1.0, 0.5], atol=1e-4)  # 10 mm/s x 0.1 s x action
    # The original never stops or reverses: clip(0.3 + a) of the maximum, 2-10 mm/s.
    forward, _, _ = _one_step(make("bi_push", forward_offset=0.3, forward_range=(0.2, 1.0)),
                              np.array([[-1.0, 0.0], [0.2, 0.0]]))
    assert np.allclose(forward, [0.2, 0.5], atol=1e-4)


# --- episodes -------------------------------------------------------------------------------------
def test_episode_lengths_are_the_originals_300_steps_where_the_papers_ranges_allow():
    for task in ("bi_push", "bi_gather"):
        assert envs.default_config(task).episode_length == 300, task
    # bi_reorient: a 200 mm object turned 90° swings each TCP along a quarter circle of radius 100 mm at the
    # 5 mm/s of its sideways axis, then holds 10 steps: more than 300 steps, within the 400 kept.
    c = envs.default_config("bi_reorient")
    steps = np.pi / 2 * max(c.object_length_m) / 2 / (c.max_speed_mps * c.ctrl_dt_s) + c.hold_steps
    assert 300 < steps < c.episode_length == 400
    # bi_lift: the top goal is (11 - 1) x 18 mm up at a constant 5 mm/s.
    c = envs.default_config("bi_lift")
    steps = (c.n_goals - 1) * c.goal_spacing_m / (c.lift_speed_mps * c.ctrl_dt_s)
    assert 300 < steps < c.episode_length == 400
    for task in envs.TASKS:
        assert envs.default_config(task).ctrl_dt_s == 0.1  # 10 Hz, as the original


# --- start states and the paper's ranges ------------------------------------------------------------
def _draws(env, n=64, **kw):
    obj = env.sample_objects(jax.random.PRNGKey(0))
    return jax.jit(jax.vmap(lambda k: env.reset_task(k, obj, **kw)))(jax.random.split(jax.random.PRNGKey(1), n))


def test_bi_push_bar_starts_at_yaw_0_at_the_paths_first_x_with_the_sensors_square_behind_it():
    env = make("bi_push")
    c = env.config
    assert (c.path_x_m, c.linear_slope, c.sine_amplitude_m, c.sine_period_m) == ((-0.28, 0.05), (-0.28, 0.28),
                                                                                  (-0.02, 0.02), 0.05)
    assert (c.n_goals, c.goal_spacing_m, c.goal_tolerance_m, c.eval_tests_per_path) == (12, 0.025, 0.025, 10)
    assert c.start_goal_max == 0 and c.start_yaw == "zero"
    poses, target, info = _draws(env)
    assert np.allclose(np.asarray(poses[:, 0, 3]), 1.0) and np.allclose(np.asarray(poses[:, 0, 6]), 0.0)  # yaw 0
    assert np.allclose(np.asarray(poses[:, 0, 0]), -0.28) and np.all(np.asarray(info["goal_index"]) == 0)
    assert np.allclose(np.asarray(target[:, :, 3]), 0.0)
    gap = np.asarray(target[:, 1, 1] - target[:, 0, 1])
    assert np.allclose(gap, 2 * c.start_tcp_offset_m, atol=1e-6)
    assert np.allclose(np.asarray(poses[:, 0, 0] - target[:, :, 0].T), 0.032, atol=1e-6)  # 2 mm behind the face
    # The former start, along the path's tangent, is an option.
    poses, target, _ = _draws(make("bi_push", start_yaw="path"))
    kink = np.asarray(target[:, 0, 3])
    assert np.abs(kink).max() > 5 * DEG and np.abs(kink).max() < 23 * DEG


def test_bi_gather_cubes_start_in_the_papers_ranges_and_the_episode_ends_at_90mm():
    env = make("bi_gather")
    c = env.config
    assert (c.x_range_m, c.y_range_m, c.success_distance_m) == ((0.05, 0.20), (0.0, 0.10), 0.09)
    assert c.cube_size_m == (0.06, 0.06, 0.10) and c.cube_mass_kg == 0.4
    poses, target, info = _draws(env, n=256)
    p = np.asarray(poses[:, :, :2])
    x, y = p[..., 0], p[..., 1]
    assert np.all((-0.2 <= x[:, 0]) & (x[:, 0] <= -0.05)) and np.all((0.05 <= x[:, 1]) & (x[:, 1] <= 0.2))
    assert np.all((-0.1 <= y[:, 0]) & (y[:, 0] <= 0.0)) and np.all((0.0 <= y[:, 1]) & (y[:, 1] <= 0.1))
    assert np.ptp(x[:, 0]) > 0.14 and np.ptp(y[:, 1]) > 0.09  # the whole ranges are drawn
    # Each sensor just behind its cube's outer face, pointing at the other cube.
    assert np.allclose(np.asarray(target[:, :, 1]), y, atol=1e-6)
    assert np.allclose(np.asarray(target[:, :, 0]) - x, [-0.033, 0.033], atol=1e-6)


def test_bi_gather_gum_and_perturbations_are_the_papers():
    env = make("bi_gather")
    c = env.config
    assert c.use_gum and c.gum_points == 10 and c.gum_interval == 75 and c.gum_line == "objects"
    assert c.perturbation_force_n == (1.0, 5.0)  # U(1, 5) N on an object's centre
    assert c.eval_perturbation_count == (1, 6) and c.eval_tests_per_count == 5  # Table III: 5 tests per count
    assert env.eval_episodes == 30
    _, _, info = _draws(env, n=256)
    force, steps = np.asarray(info["perturb_force"]), np.asarray(info["perturb_step"])
    assert force.min() >= 1.0 and force.max() <= 5.0 and np.ptp(force) > 3.5
    assert steps.min() >= 1 and steps.max() < c.episode_length and len(np.unique(steps)) > 100  # random steps


def test_bi_reorient_draws_the_papers_objects_and_goal_angles():
    env = make("bi_reorient")
    c = env.config
    assert c.object_length_m == (0.05, 0.20) and c.goal_angle_deg == (30.0, 90.0)
    assert (c.n_subgoals, c.hold_steps, c.eval_large_angle_bias) == (10, 10, 1.0)  # tests draw U(30°, 90°)
    lengths = np.array([float(env.sample_objects(k).size[0, 1]) * 2 for k in jax.random.split(jax.random.PRNGKey(2), 64)])
    assert lengths.min() >= 0.05 and lengths.max() <= 0.20 and np.ptp(lengths) > 0.12
    _, target, info = _draws(env, angle_bias=1.0)
    angle = np.abs(np.rad2deg(np.asarray(info["goal_angle"])))
    assert angle.min() >= 30.0 and angle.max() <= 90.0 and np.ptp(angle) > 45.0


def test_bi_lift_sensors_start_5mm_into_the_object_as_the_original():
    env = make("bi_lift")
    assert env.config.start_indentation_range_m == (0.005, 0.005)
    assert (env.config.n_goals, env.config.goal_spacing_m, env.config.lift_speed_mps) == (11, 0.018, 0.005)
    obj = env.sample_objects(jax.random.PRNGKey(0))
    _, target, _ = env.reset_task(jax.random.PRNGKey(1), obj)
    assert np.allclose(np.abs(np.asarray(target[:, 1])), float(obj.size[0, 1]) - 0.005, atol=1e-6)


# --- rewards: the paper's terms, plus the progress shaping that the 'paper' preset turns off -----------
PAPER_SCALES = {
    "bi_push": dict(position=2.0, orientation=1.0, tip_alignment=1.0),  # original (w1, w2, w3)
    "bi_reorient": dict(position=2.0, orientation=1.0, tip_alignment=2.0, contact_point=3.0, over_squeeze=1.0),
    "bi_gather": dict(gather=1.0, tip_alignment=1.0, contact_point=1.0, subgoal=1.0, line_alignment=1.0),
    "bi_lift": dict(height=1.0, tip_alignment=1.0, contact_point=1.0),  # original: all weights 1
}
PROGRESS = {"bi_push": 100.0, "bi_reorient": 3.0, "bi_gather": 100.0, "bi_lift": 100.0}


@pytest.mark.parametrize("task", envs.TASKS)
def test_the_default_reward_is_the_papers_terms_plus_progress_shaping(task):
    scales = envs.default_config(task).reward_config.scales.to_dict()
    assert {k: v for k, v in scales.items() if v != 0.0} == dict(PAPER_SCALES[task], progress=PROGRESS[task])
    assert set(scales) - set(PAPER_SCALES[task]) - {"progress"}, "other shaping terms stay as named options"


@pytest.mark.parametrize("task", envs.TASKS)
def test_the_paper_preset_trains_on_the_papers_reward_terms_alone(task):
    from bitouch_mjx.ppo import resolve

    scales = resolve.resolve(task, "paper").env.reward_config.scales.to_dict()
    assert {k: v for k, v in scales.items() if v != 0.0} == PAPER_SCALES[task]


# --- presets never change the task; the paper preset is the paper's setup ---------------------------
TASK_FREE_KEYS = {"image_size", "privileged_critic", "goal_in_tcp_frame",  # observation, not task
                  "reward_config"}  # training reward, not the task's ends or metrics


@pytest.mark.parametrize("preset", config.PRESETS)
def test_a_preset_sets_no_task_key(preset):
    for task in envs.TASKS:
        env_section = set(config.ppo_config(task, preset).env.to_dict())
        assert env_section <= TASK_FREE_KEYS, (preset, task, env_section - TASK_FREE_KEYS)


def test_the_paper_preset_has_128px_images_and_a_critic_that_sees_what_the_policy_sees():
    for task in envs.TASKS:
        cfg = config.ppo_config(task, "paper")
        assert cfg.env.image_size == 128 and cfg.env.privileged_critic is False, task
        assert cfg.batch_size * cfg.num_minibatches % cfg.num_envs == 0, task  # brax's rule
    assert config.ppo_config("bi_push", "paper").env.goal_in_tcp_frame is False
    env = make("bi_gather", privileged_critic=False)
    obs = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs
    assert set(obs) == {TACTILE_KEY, "proprio"}


# --- shipped policies keep the task they were trained on ---------------------------------------------
# bi_gather's shipped policy trained with today's defaults; the others before them.
FORMER = {
    "bi_gather": {},
    "bi_push": {"episode_length": 400, "start_yaw": "path", "start_goal_max": 6,
                "reward_config": {"scales": {"path_approach": 300.0}}},
    "bi_lift": {"start_indentation_range_m": [-0.005, 0.005]},
}


@pytest.mark.parametrize("task", sorted(FORMER))
def test_a_shipped_policy_is_evaluated_on_the_task_it_was_trained_on(task):
    run = json.loads((POLICIES / task / "config.json").read_text())
    overrides = checkpoint.run_env_overrides(run)
    for key, value in FORMER[task].items():
        assert overrides[key] == value, key
    for key, value in envs.renamed(run["env_overrides"]).items():  # its own overrides, under today's names
        assert overrides[key] == value
    # A run saved with today's defaults gets nothing added.
    def added(run_config):
        return {k: v for k, v in checkpoint.run_env_overrides(run_config).items() if k not in checkpoint.OBSERVATION_KEYS}

    fresh = dict(run, env_overrides={}, env_config=envs.default_config(task).to_dict())
    assert added(fresh) == {}
    # A saved config that lacks a key (bi_gather's `action`) gets the value it trained with.
    lacking = dict(fresh, env_config={k: v for k, v in fresh["env_config"].items() if k != "action"})
    assert added(lacking) == ({"action": "forward"} if task == "bi_gather" else {})
    if not FORMER[task]:  # trained with today's defaults: nothing is added to its own overrides
        assert set(overrides) - set(checkpoint.OBSERVATION_KEYS) == set(envs.renamed(run["env_overrides"]))
