"""The tasks behind Gymnasium's API (bitouch_mjx.gym): two tasks pass Gymnasium's own env checker and their
vector env's episodes are the jax env's for the same seeds; the others are made and their spaces checked. Each task compiles one small config once
(8-pixel images; 4-step episodes, so that truncations and auto-resets come within a few steps): the single
env, check_env's copies of it, the vector env and the jax env's reference rollout share its programs (a
fresh jax.jit of the same step would miss the persistent cache: the lowered module's private function
names depend on what the process traced before). The auto-reset of a batch where only some envs end is
checked on tests/fake_env.py's point masses, which compile in a second."""
import warnings

import gymnasium
import jax
import numpy as np
import pytest
from brax.envs.base import State
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import bitouch_mjx.gym as bgym
import fake_env
from bitouch_mjx import envs
from bitouch_mjx.gym import BiTouchGymEnv, BiTouchVectorEnv
from bitouch_mjx.observation import TACTILE_KEY


SMALL = dict(image_size=8, episode_length=4)
STEPS = 10  # two 4-step episodes and part of a third, unless the task ends one sooner


# Two tasks: the wrapper is the same for every task, and these two have the largest and smallest action
# (6 and 2) and are the cheapest to compile; each further task cost the cold suite 60-80 s.
GYM_TASKS = ("bi_reorient", "bi_lift")


@pytest.fixture(scope="module", params=GYM_TASKS)
def task(request):
    """Module-scoped, so that pytest runs each task's tests together."""
    return request.param


def make(task, **kwargs):
    return gymnasium.make(bgym.ENV_IDS[task], **SMALL, **kwargs)


def assert_obs_equal(gym_obs, jax_obs, i=0):
    assert set(gym_obs) == {TACTILE_KEY, "proprio"}
    for key, value in gym_obs.items():
        np.testing.assert_array_equal(value, np.asarray(jax_obs[key])[i], err_msg=key)


def test_check_env(task):
    env = make(task, render_mode="rgb_array")
    jax_env = env.unwrapped.jax_env
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # seeded resets, determinism, spaces, render, close; makes two more envs
    # proprio (and privileged) have no bounds; the checker warns of it and of nothing else.
    checker = [str(w.message) for w in caught if "WARN:" in str(w.message)]
    assert checker and [m for m in checker if "infinity" not in m] == []
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (jax_env.action_size,), np.float32)
    assert env.observation_space[TACTILE_KEY] == gymnasium.spaces.Box(0.0, 1.0, (2, 8, 8), np.float32)
    assert env.observation_space["proprio"].shape == jax_env.observation_size["proprio"]
    env.reset(seed=3)
    frame = env.render()
    # evaluate --video's frame: the 240 x 320 scene, the two tactile images (120 px each) stacked beside it.
    assert frame.shape == (240, 320 + 120, 3) and frame.dtype == np.uint8
    assert frame[:, :320].std() > 10  # a scene, not a blank


def test_vector_env_steps_the_jax_env(task):
    """Random actions through the vector env and through the jax env's own reset and step (vmapped, jitted:
    vec.batch), reset by hand where an episode ends: the same observations, rewards, metrics and ends, with
    truncation at episode_length and each new episode the one its info["seed"] starts."""
    vec = gymnasium.make_vec(bgym.ENV_IDS[task], num_envs=1, **SMALL)
    assert isinstance(vec, BiTouchVectorEnv) and vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    env = vec.jax_env
    reset, step = vec.batch.reset, vec.batch.step
    obs, info = vec.reset(seed=11)
    assert info["seed"].tolist() == [11]
    state = reset(jax.random.PRNGKey(11)[None])
    assert_obs_equal({k: v[0] for k, v in obs.items()}, state.obs)
    rng = np.random.default_rng(0)
    in_episode, ends = 0, 0
    for _ in range(STEPS):
        action = rng.uniform(-1.0, 1.0, (1, env.action_size)).astype(np.float32)
        obs, reward, terminated, truncated, info = vec.step(action)
        state = step(state, action)
        in_episode += 1
        done = bool(np.asarray(state.done)[0] > 0)
        assert reward[0] == np.asarray(state.reward)[0]
        for name, value in state.metrics.items():
            np.testing.assert_array_equal(info[name][0], np.asarray(value)[0], err_msg=name)
        assert terminated[0] == done
        assert truncated[0] == (in_episode == SMALL["episode_length"] and not done)
        if terminated[0] or truncated[0]:
            assert_obs_equal(info["final_obs"][0], state.obs)
            for name, value in state.metrics.items():
                np.testing.assert_array_equal(info["final_info"][name][0], np.asarray(value)[0], err_msg=name)
            state = reset(jax.random.PRNGKey(int(info["seed"][0]))[None])
            in_episode, ends = 0, ends + 1
        else:
            assert "final_obs" not in info
        assert_obs_equal({k: v[0] for k, v in obs.items()}, state.obs)
    assert ends >= 2


# --- the host-side bookkeeping, on a cheap stand-in env ------------------------------------------------

ENDING_TASK = "gym_ending_fake_touch"


class EndingFakeTouch(fake_env.FakeTouchEnv):
    """The point masses, and an episode that ends (terminates) on a step whose first action is above 0.5."""

    def step(self, state: State, action: jax.Array) -> State:
        state = super().step(state, action)
        return state.replace(done=(action[0] > 0.5).astype(np.float32))


envs.register(ENDING_TASK, EndingFakeTouch, fake_env.default_config)


def test_vector_env_resets_only_the_envs_that_ended():
    length = 3
    vec = BiTouchVectorEnv(ENDING_TASK, num_envs=3, episode_length=length)
    env = vec.jax_env
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    obs, info = vec.reset(seed=[5, 6, 7])
    state = reset(jax.vmap(jax.random.PRNGKey)(np.array([5, 6, 7], np.uint32)))
    end, go = [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]
    # env 0 terminates on step 1 and then runs to the limit (steps 2-4); env 1 terminates on step 3, the
    # limit (terminated, not truncated); env 2 is truncated on step 3.
    plan = [([end, go, go], [1, 0, 0], [0, 0, 0]), ([go, go, go], [0, 0, 0], [0, 0, 0]),
            ([go, end, go], [0, 1, 0], [0, 0, 1]), ([go, go, go], [0, 0, 0], [1, 0, 0])]
    seeds = np.array([5, 6, 7])
    for actions, want_terminated, want_truncated in plan:
        actions = np.array(actions, np.float32)
        obs, reward, terminated, truncated, info = vec.step(actions)
        state = step(state, actions)
        ended = np.array(want_terminated, bool) | np.array(want_truncated, bool)
        assert terminated.tolist() == want_terminated and truncated.tolist() == want_truncated
        np.testing.assert_array_equal(reward, state.reward)
        np.testing.assert_array_equal(info["final_error_mm"], state.metrics["final_error_mm"])
        if ended.any():
            assert info["_final_obs"].tolist() == ended.tolist() == info["_final_info"].tolist()
            for i in range(3):
                if ended[i]:
                    assert_obs_equal(info["final_obs"][i], state.obs, i)
                else:
                    assert info["final_obs"][i] is None
            assert info["final_info"]["seed"][ended].tolist() == seeds[ended].tolist()
            # The envs that ended start the episodes of their new seeds; the others keep theirs.
            assert info["seed"][~ended].tolist() == seeds[~ended].tolist()
            seeds = info["seed"].copy()
            fresh = reset(jax.vmap(jax.random.PRNGKey)(seeds.astype(np.uint32)))
            state = jax.tree_util.tree_map(
                lambda new, old: np.where(ended.reshape((3,) + (1,) * (np.ndim(old) - 1)), new, old), fresh, state)
        else:
            assert "final_obs" not in info
        for i in range(3):
            assert_obs_equal({k: v[i] for k, v in obs.items()}, state.obs, i)


def test_single_env_is_vector_env_zero_and_returns_the_last_observation():
    single = BiTouchGymEnv(ENDING_TASK, episode_length=2, tactile_dtype="uint8", privileged=True)
    vec = BiTouchVectorEnv(ENDING_TASK, num_envs=1, episode_length=2, tactile_dtype="uint8", privileged=True)
    assert single.observation_space[TACTILE_KEY] == gymnasium.spaces.Box(0, 255, (2, 16, 16), np.uint8)
    assert single.observation_space["privileged"].shape == (3,)
    obs, info = single.reset(seed=9)
    vobs, _ = vec.reset(seed=9)
    assert info == {"seed": 9}
    for key in (TACTILE_KEY, "proprio", "privileged"):
        np.testing.assert_array_equal(obs[key], vobs[key][0])
    float_obs = jax.vmap(single.jax_env.reset)(jax.random.PRNGKey(9)[None]).obs
    np.testing.assert_array_equal(obs[TACTILE_KEY], np.round(np.asarray(float_obs[TACTILE_KEY][0]) * 255).astype(np.uint8))
    action = np.array([0.0, 0.3, -0.2, 0.1], np.float32)
    obs, _, terminated, truncated, info = single.step(action)
    assert (terminated, truncated) == (False, False) and set(info) == {"reward_distance", "final_error_mm", "success"}
    vobs, *_ = vec.step(action[None])
    obs, _, terminated, truncated, _ = single.step(action)
    _, _, _, vtruncated, vinfo = vec.step(action[None])
    assert (terminated, truncated) == (False, True) and vtruncated.tolist() == [True]
    # The episode's last observation, not the next episode's first (the vector env returns that one).
    for key in (TACTILE_KEY, "proprio", "privileged"):
        np.testing.assert_array_equal(obs[key], vinfo["final_obs"][0][key])


def test_render_gives_one_frame_per_env_and_bad_options_are_errors():
    vec = BiTouchVectorEnv(ENDING_TASK, num_envs=3, render_mode="rgb_array")
    vec.reset(seed=0)
    frames = vec.render()
    # The stand-in's own render (48 x 48, scaled to 240) beside its two tactile images.
    assert len(frames) == 3 and all(f.shape == (240, 240 + 120, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[1])  # other seeds, other points
    with pytest.raises(ValueError, match="tactile_dtype"):
        BiTouchVectorEnv(ENDING_TASK, tactile_dtype="float16")
    with pytest.raises(ValueError, match="in mm"):
        BiTouchVectorEnv(ENDING_TASK, tactile_dtype="uint8", image_mode="indentation")
    with pytest.raises(ValueError, match="render_mode"):
        BiTouchVectorEnv(ENDING_TASK, render_mode="human")
    with pytest.raises(ValueError, match="options"):
        vec.reset(options={"reset_mask": [True, False, True]})
    with pytest.raises(ValueError, match="2 seeds for 3 envs"):
        vec.reset(seed=[1, 2])
    with pytest.raises(KeyError, match="no_such_key"):
        gymnasium.make(bgym.ENV_IDS["bi_lift"], no_such_key=1)


@pytest.mark.parametrize("name", sorted(set(envs.TASKS) - set(GYM_TASKS)))
def test_the_other_tasks_register_with_their_spaces(name):
    # Made, not stepped (no compile): each task's gym id, action box and observation keys and shapes.
    env = make(name)
    jax_env = env.unwrapped.jax_env
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (jax_env.action_size,), np.float32)
    assert env.observation_space[TACTILE_KEY] == gymnasium.spaces.Box(0.0, 1.0, (2, 8, 8), np.float32)
    assert env.observation_space["proprio"].shape == jax_env.observation_size["proprio"]
    env.close()
