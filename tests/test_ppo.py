"""PPO networks, checkpoints, driver and the train → evaluate path, on the cheap fake env (no MJX)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

import fake_env
from tiny import NO_CALLBACK, TINY_NET, TINY_SETTINGS, set_args, xla_flags
from bitouch_mjx import envs
from bitouch_mjx.observation import PRIVILEGED_KEY, PROPRIO_KEY, TACTILE_KEY
from bitouch_mjx.ppo import agent_env, checkpoint, compat, config, driver, networks, progress, resolve

TESTS_DIR = Path(__file__).resolve().parent
REPO = TESTS_DIR.parent
OBS_SIZE = {TACTILE_KEY: (2, 16, 16), PROPRIO_KEY: (6,), PRIVILEGED_KEY: (3,)}

fake_env.register()


def _obs(key, batch=5):
    k1, k2, k3 = jax.random.split(key, 3)
    return {
        TACTILE_KEY: jax.random.uniform(k1, (batch,) + OBS_SIZE[TACTILE_KEY]),
        PROPRIO_KEY: jax.random.normal(k2, (batch,) + OBS_SIZE[PROPRIO_KEY]),
        PRIVILEGED_KEY: jax.random.normal(k3, (batch,) + OBS_SIZE[PRIVILEGED_KEY]),
    }


@pytest.fixture(scope="module")
def tiny_nets():
    nets = networks.make_ppo_networks(OBS_SIZE, 4, **TINY_NET)
    kp, kv = jax.random.split(jax.random.PRNGKey(0))
    return nets, nets.policy_network.init(kp), nets.value_network.init(kv)


def test_policy_outputs_one_loc_and_scale_per_action_dimension(tiny_nets):
    nets, policy_params, value_params = tiny_nets
    obs = _obs(jax.random.PRNGKey(1))
    policy = jax.jit(lambda o: nets.policy_network.apply(None, policy_params, o))
    logits = policy(obs)
    assert logits.shape == (5, 2 * 4)  # tanh-normal: loc and pre-softplus scale per action
    assert jax.jit(lambda o: nets.value_network.apply(None, value_params, o))(obs).shape == (5,)
    single = jax.tree_util.tree_map(lambda x: x[0], obs)
    assert policy(single).shape == (8,)
    action = nets.parametric_action_distribution.mode(logits)
    assert action.shape == (5, 4) and bool(jnp.all(jnp.abs(action) <= 1.0))


def test_normal_distribution_policy_gives_mean_and_std():
    nets = networks.make_ppo_networks(OBS_SIZE, 4, distribution_type="normal", **TINY_NET)
    params = nets.policy_network.init(jax.random.PRNGKey(0))
    mean, std = jax.jit(lambda o: nets.policy_network.apply(None, params, o))(_obs(jax.random.PRNGKey(1)))
    assert mean.shape == std.shape == (5, 4)


def test_critic_sees_privileged_and_the_policy_does_not(tiny_nets):
    nets, policy_params, value_params = tiny_nets
    obs = _obs(jax.random.PRNGKey(2))
    other = dict(obs, privileged=obs["privileged"] + 3.0)
    value = jax.jit(lambda o: nets.value_network.apply(None, value_params, o))
    policy = jax.jit(lambda o: nets.policy_network.apply(None, policy_params, o))
    v0, v1 = value(obs), value(other)
    assert float(jnp.max(jnp.abs(v0 - v1))) > 1e-4
    p0, p1 = policy(obs), policy(other)
    np.testing.assert_array_equal(np.asarray(p0), np.asarray(p1))


def test_the_two_sensors_share_one_encoder():
    enc = networks.TactileEncoder((4,), (4,), (4,), 8)
    images = jax.random.uniform(jax.random.PRNGKey(3), (3, 2, 16, 16))
    params = jax.jit(enc.init)(jax.random.PRNGKey(0), images)
    apply = jax.jit(enc.apply)
    features = apply(params, images)
    swapped = apply(params, images[:, ::-1])
    assert features.shape == (3, 16)
    np.testing.assert_allclose(np.asarray(swapped), np.asarray(jnp.concatenate([features[:, 8:], features[:, :8]], -1)),
                               rtol=1e-6)


def test_a_patch_layer_is_a_convolution_whose_kernel_equals_its_stride():
    from flax import linen

    x = jax.random.uniform(jax.random.PRNGKey(7), (3, 16, 16, 2))
    kernel = jax.random.normal(jax.random.PRNGKey(8), (4, 4, 2, 5))
    conv = linen.Conv(5, (4, 4), strides=(4, 4), padding="VALID", use_bias=False)
    expected = conv.apply({"params": {"kernel": kernel}}, x)
    patches = networks.patchify(x, 4)  # (3, 4, 4, 4·4·2)
    np.testing.assert_allclose(np.asarray(patches @ kernel.reshape(-1, 5)), np.asarray(expected), rtol=1e-5,
                               atol=1e-5)


def test_tactile_is_left_out_of_the_running_statistics():
    from brax.training.agents.ppo import train as brax_ppo

    # What brax's PPO normalises: every observation key but the images'.
    assert set(brax_ppo._remove_pixels(_obs(jax.random.PRNGKey(0)))) == {PROPRIO_KEY, PRIVILEGED_KEY}


def test_checkpoint_round_trip_gives_identical_actions(tmp_path, tiny_nets):
    nets, policy_params, value_params = tiny_nets
    from brax.training.acme import running_statistics, specs

    stats = running_statistics.init_state({"privileged": specs.Array((3,), np.dtype("float32")),
                                           "proprio": specs.Array((6,), np.dtype("float32"))})
    batch = {"privileged": jax.random.normal(jax.random.PRNGKey(4), (64, 3)) * 2 + 1,
             "proprio": jax.random.normal(jax.random.PRNGKey(5), (64, 6)) * 3 - 2}
    stats = jax.jit(running_statistics.update)(stats, batch)
    run_config = dict(task=fake_env.FAKE_TASK, observation_size=OBS_SIZE,
                      action_size=4, normalize_observations=True,
                      network=networks.normalised_network_config(TINY_NET), step=123)
    run_config = json.loads(json.dumps(run_config))
    params = (stats, policy_params, value_params)
    checkpoint.save(tmp_path / "ckpt", params, run_config)
    policy, loaded_config = checkpoint.load_policy(tmp_path / "ckpt")
    assert loaded_config["step"] == 123

    from brax.training.agents.ppo import networks as ppo_networks

    nets_norm = checkpoint.build_networks(run_config)
    original = jax.jit(ppo_networks.make_inference_fn(nets_norm)(params, deterministic=True))
    obs = _obs(jax.random.PRNGKey(6), batch=16)
    a0, _ = original(obs, jax.random.PRNGKey(0))
    a1, _ = policy(obs, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(a0), np.asarray(a1))
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.save(tmp_path / "ckpt", params, run_config)  # never overwrites


def test_bad_sizes_and_divisibility_are_config_errors():
    cfg = config.ppo_config(fake_env.FAKE_TASK)
    cfg.num_envs = 0
    with pytest.raises(resolve.ConfigError, match="num-envs must be positive"):
        resolve.check_config(cfg)
    cfg = config.ppo_config(fake_env.FAKE_TASK)
    cfg.num_envs = 48  # 64 x 4 = 256 trajectories per update is not a multiple of 48
    with pytest.raises(resolve.ConfigError, match="multiple of num-envs"):
        resolve.check_config(cfg)
    with pytest.raises(resolve.ConfigError, match="unknown config key 'no_such_key'"):
        resolve.resolve(fake_env.FAKE_TASK, settings=[("no_such_key", 1)])


def test_a_saved_section_sets_only_its_keys_so_a_newer_scale_keeps_its_default():
    # A run saved before a scale existed overrides reward_config.scales without it: resuming it (and setting
    # that scale) must keep the section's other keys and give the unnamed ones their defaults.
    saved = {"reward_config": {"scales": {"progress": 50.0, "gather": 2.0}}}
    scales = resolve.resolve("bi_gather", env=saved).env.reward_config.scales
    assert scales["progress"] == 50.0 and scales["gather"] == 2.0
    assert scales["subgoal"] == 1.0 and scales["success"] == 0.0  # not named in the saved section: defaults
    run = resolve.resolve("bi_gather", env=saved, settings=[("reward_config.scales.success", "3")])
    assert run.env_overrides["reward_config"]["scales"]["success"] == 3.0
    assert run.env.reward_config.scales.progress == 50.0
    with pytest.raises(resolve.ConfigError, match="unknown env config key 'reward_config.scales.nope'"):
        resolve.resolve("bi_gather", env={"reward_config": {"scales": {"nope": 1.0}}})


def test_warp_contact_buffer_is_rescaled_to_the_evaluation_worlds():
    # 8 worlds sharing 64 contacts is 8 per world: 20 evaluation episodes need 160; 65 contacts round up to 9.
    train = {"impl": "warp", "warp_naconmax": 64, "image_size": 32}
    assert resolve.warp_contacts_for(train, 8, 20) == {"impl": "warp", "warp_naconmax": 160, "image_size": 32}
    assert resolve.warp_contacts_for(dict(train, warp_naconmax=65), 8, 2)["warp_naconmax"] == 18
    assert resolve.warp_contacts_for({"image_size": 32}, 8, 20) == {"image_size": 32}  # the JAX impl: unchanged
    assert train["warp_naconmax"] == 64  # the training run's overrides are not modified


def test_warp_contact_buffer_left_0_is_contacts_per_world_times_the_batch():
    # train_summary.json records the buffer a Warp run was built with (config.json keeps the 0 that sized it).
    warp_env = types.SimpleNamespace(config=ml_collections.ConfigDict(dict(impl="warp", warp_naconmax=320)))
    assert driver._warp_buffer(warp_env) == 320
    assert driver._warp_buffer(types.SimpleNamespace(config=ml_collections.ConfigDict(dict(impl="jax")))) is None
    # What train, evaluate and bench do with `--set impl=warp` alone: 16 per world by default, or as set.
    assert resolve.warp_contacts_for({"impl": "warp"}, 8, 20)["warp_naconmax"] == 16 * 20
    got = resolve.warp_contacts_for({"impl": "warp", "warp_contacts_per_world": 5, "warp_naconmax": 0}, 8, 3)
    assert got["warp_naconmax"] == 15
    # A non-positive count sizes no buffer, which the env refuses (one line and exit 2 in train: test_cli).
    assert resolve.warp_contacts_for({"impl": "warp", "warp_contacts_per_world": 0}, 8, 3)["warp_naconmax"] == 0
    # What notebooks and scripts rebuilding a checkpoint's env do: envs.make(..., worlds=N)
    assert envs.warp_sized({"impl": "warp", "warp_naconmax": 0}, 4)["warp_naconmax"] == 64
    assert envs.warp_sized({"impl": "warp", "warp_naconmax": 100}, 4)["warp_naconmax"] == 100  # explicit
    assert envs.warp_sized({"impl": "warp", "warp_naconmax": -1}, 4)["warp_naconmax"] == -1  # the env refuses it
    assert envs.warp_sized({"image_size": 32}, 4) == {"image_size": 32}


def test_every_tasks_full_preset_is_a_valid_brax_config():
    # Playground's ratio for every task, as docs/results.md states it: 320 env steps per gradient step, in
    # updates of 81,920 env steps (256 gradient steps); bi_gather's 2,048 envs take a quarter of that
    for task in ("bi_push", "bi_gather", "bi_lift", "bi_reorient"):
        cfg = config.ppo_config(task, preset="full")
        resolve.check_config(cfg)
        env_steps = cfg.batch_size * cfg.num_minibatches * cfg.unroll_length
        assert env_steps == 81_920 * cfg.num_envs // 8192, task
        assert env_steps == 320 * cfg.num_minibatches * cfg.num_updates_per_batch, task
        assert cfg.stagger_episodes, task  # every GPU result in docs/results.md is staggered
    gather = config.ppo_config("bi_gather", preset="full")
    assert gather.num_envs == 2048 and "gum_line" not in gather.env  # the curriculum is an env option
    env_cfg = resolve.resolve("bi_gather", "full", env_only=True).env
    assert env_cfg["gum_line"] == "objects" and env_cfg["image_size"] == 64  # the preset's section reaches the env
    assert not config.ppo_config("bi_push", preset="cpu").stagger_episodes


def test_compat_shim_replicates_onto_every_device():
    compat.apply()
    compat.apply()  # idempotent
    tree = {"a": np.arange(3.0), "b": np.uint32(7)}
    out = jax.device_put_replicated(tree, jax.local_devices())
    n = jax.local_device_count()
    assert out["a"].shape == (n, 3) and out["b"].shape == (n,) and out["b"].dtype == np.uint32


# --- end to end: train CLI → checkpoint → evaluate CLI (in process) ------------------------------------

@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    from bitouch_mjx import train

    logdir = tmp_path_factory.mktemp("run") / "fake"
    rc = train.main(["--task", fake_env.FAKE_TASK, "--num-envs", "8", "--num-timesteps", "4096",
                     "--image-size", "16", "--logdir", str(logdir), "--no-progress",
                     *sum((["--set", s] for s in TINY_SETTINGS), [])])
    assert rc == 0
    return logdir


def test_tiny_training_writes_config_checkpoints_and_tensorboard(trained_run):
    run_config = json.loads((trained_run / "config.json").read_text())
    assert run_config["task"] == fake_env.FAKE_TASK and run_config["ppo"]["num_envs"] == 8
    assert run_config["env_overrides"] == {"image_size": 16}
    ckpts = checkpoint.list_checkpoints(trained_run)
    assert [int(p.name) for p in ckpts] == [2048, 4096]
    assert list(trained_run.glob("events.out.tfevents.*"))
    summary = json.loads((trained_run / "train_summary.json").read_text())
    assert summary["env_steps"] == 4096 and summary["env_steps_per_s"] > 0
    assert summary["warp_naconmax"] is None  # not on Warp
    assert "perf/env_steps_per_s" in summary["last_scalars"]
    ckpt = checkpoint.load(trained_run)
    assert ckpt.step == 4096
    assert set(ckpt.params[0].mean) == {"proprio", "privileged"}  # images are never normalised
    # The actor ignores 'privileged', so the policy runs on an env whose privileged vector has grown
    # (randomised scales appended) and acts as it did.
    policy = jax.jit(ckpt.make_policy(deterministic=True))
    obs = {TACTILE_KEY: jnp.full((2, 16, 16), 0.3), PROPRIO_KEY: jnp.arange(6.0) / 6, PRIVILEGED_KEY: jnp.ones(3)}
    a0, _ = policy(obs, jax.random.PRNGKey(0))
    a1, _ = policy(dict(obs, privileged=jnp.ones(5)), jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(a0), np.asarray(a1))


def test_evaluate_loads_the_run_and_prints_finite_metrics(trained_run, tmp_path, capsys):
    from bitouch_mjx import evaluate

    out_json = tmp_path / "eval.json"
    video = tmp_path / "episode.gif"
    rc = evaluate.main(["--checkpoint", str(trained_run), "--episodes", "3", "--json", str(out_json),
                        "--video", str(video)])
    assert rc == 0
    stdout = capsys.readouterr().out
    assert "| fake_touch | 3 |" in stdout and "final_error_mm" in stdout and "±" in stdout
    data = json.loads(out_json.read_text())
    assert data["episodes"] == 3 and data["step"] == 4096
    assert set(data["metrics"]) == {"final_error_mm", "success"}
    assert all(np.isfinite(v["mean"]) and np.isfinite(v["std"]) for v in data["metrics"].values())
    assert video.stat().st_size > 0


def test_resume_continues_the_step_count_and_keeps_old_checkpoints(trained_run):
    from bitouch_mjx import train

    before = {p.name: (p / "config.json").read_text() for p in checkpoint.list_checkpoints(trained_run)}
    # an env key changed on resume (as a curriculum's second stage would) is the resumed run's, not the first's
    rc = train.main(["--task", fake_env.FAKE_TASK, "--logdir", str(trained_run), "--resume",
                     "--num-timesteps", "2048", "--no-progress", "--set", "num_evals=2", "--set", "success_radius=0.2"])
    assert rc == 0
    after = {p.name: p for p in checkpoint.list_checkpoints(trained_run)}
    assert set(before) < set(after) and max(int(n) for n in after) == 4096 + 2048
    assert all((after[n] / "config.json").read_text() == text for n, text in before.items())
    # config.json is the run as last started; the first start's is kept, named by where it handed over
    resumed = json.loads((trained_run / "config.json").read_text())
    assert resumed["resumed_from"] == str(trained_run / "checkpoints" / f"{4096:012d}")
    first = json.loads((trained_run / f"config.until-{4096:012d}.json").read_text())
    assert first["resumed_from"] is None and first["ppo"]["num_timesteps"] == 4096
    assert resumed["env_overrides"]["success_radius"] == 0.2 and resumed["env_config"]["success_radius"] == 0.2
    assert first["env_config"]["success_radius"] == 0.1 and "success_radius" not in first["env_overrides"]
    last = checkpoint.load(trained_run)
    assert last.step == 4096 + 2048 and last.config["env_config"]["success_radius"] == 0.2
    assert json.loads((after[f"{4096:012d}"] / "config.json").read_text())["env_config"]["success_radius"] == 0.1


# --- every local device: two CPU devices in a subprocess ------------------------------------------------

def _subprocess_env(device_count: int) -> dict[str, str]:
    env = dict(os.environ)
    env["XLA_FLAGS"] = xla_flags(device_count)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS_DIR), str(REPO), env.get("PYTHONPATH", "")])
    cache = jax.config.jax_compilation_cache_dir
    if cache:
        env["JAX_COMPILATION_CACHE_DIR"] = str(cache)
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
        env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    return env


def test_training_uses_both_of_two_cpu_devices(tmp_path):
    script = textwrap.dedent(f"""
        import contextlib, io, json, sys
        import jax
        import fake_env
        fake_env.register()
        from bitouch_mjx import train
        from bitouch_mjx.ppo import checkpoint
        settings = sum((["--set", s] for s in {[*TINY_SETTINGS, NO_CALLBACK]!r}), [])
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            bad = train.main(["--task", "fake_touch", "--num-envs", "7", "--logdir", {str(tmp_path / 'bad')!r},
                              "--no-progress", *settings])
        ok = train.main(["--task", "fake_touch", "--num-envs", "8", "--num-timesteps", "2048", "--image-size", "16",
                         "--logdir", {str(tmp_path / 'run')!r}, "--no-progress", *settings])
        ckpt = checkpoint.load({str(tmp_path / 'run')!r})
        print("RESULT " + json.dumps(dict(devices=jax.local_device_count(), bad=bad, bad_err=err.getvalue(), ok=ok,
                                          step=ckpt.step, used=ckpt.config["devices"])))
    """)
    proc = subprocess.run([sys.executable, "-c", script], env=_subprocess_env(2), cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("RESULT "))[7:])
    assert result["devices"] == 2 and result["used"] == 2
    assert result["bad"] == 2
    assert len(result["bad_err"].strip().splitlines()) == 1 and "divisible by the 2 local devices" in result["bad_err"]
    assert not (tmp_path / "bad").exists()
    assert result["ok"] == 0 and result["step"] == 2048


def test_a_finished_episode_restarts_on_a_freshly_sampled_one():
    env = fake_env.FakeTouchEnv(image_size=8)
    wrapped = agent_env.make_wrap_env_fn(("final_error_mm", "success"))(env, episode_length=3)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    first_goal = np.asarray(state.info["goal"])
    step = jax.jit(wrapped.step)
    for _ in range(3):
        state = step(state, jnp.zeros((4, 4)))
    assert np.all(np.asarray(state.done) == 1)  # the step that ends an episode returns the next one's start
    assert not np.any(np.isclose(np.asarray(state.info["goal"]), first_goal))
    state = step(state, jnp.zeros((4, 4)))
    assert np.all(np.asarray(state.info["steps"]) == 1)
    assert set(state.obs) == set(env.observation_size)  # the env's own keys, through every wrapper


def test_staggered_first_episodes_end_at_random_steps_then_run_full_length():
    env = fake_env.FakeTouchEnv(image_size=8)
    n, length = 16, 5
    wrapped = agent_env.make_wrap_env_fn(("final_error_mm", "success"), stagger_episodes=True)(env, episode_length=length)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), n))
    offset = np.asarray(state.info["steps"])
    assert np.all((offset >= 0) & (offset < length)) and len(np.unique(offset)) > 1
    step = jax.jit(wrapped.step)
    first_done = np.full(n, -1)
    for t in range(1, 2 * length + 1):
        state = step(state, jnp.zeros((n, 4)))
        done = np.asarray(state.done) == 1
        assert np.all(np.asarray(state.info["truncation"])[done] == 1)  # a time limit, not a failure
        first_done[(first_done < 0) & done] = t
        second = done & (first_done > 0) & (first_done < t)
        assert np.all(t - first_done[second] == length)  # every later episode runs the full length
    assert np.array_equal(first_done, length - offset)
    unstaggered = agent_env.make_wrap_env_fn(("success",))(env, episode_length=length)
    assert np.all(np.asarray(jax.jit(unstaggered.reset)(jax.random.split(jax.random.PRNGKey(0), n)).info["steps"]) == 0)


def test_evaluate_applies_env_settings_on_top_of_the_runs(trained_run, capsys, monkeypatch):
    from bitouch_mjx import evaluate

    asked, once = [], resolve.resolve  # --nominal reaches it (test_train_tasks: what it then does)
    monkeypatch.setattr(resolve, "resolve", lambda *a, **kw: asked.append(kw["nominal"]) or once(*a, **kw))
    rc = evaluate.main(["--checkpoint", str(trained_run), "--episodes", "2", "--set", "episode_length=5",
                        "--set", "reward_config.scales.distance=0", "--nominal"])
    assert rc == 0 and asked == [True]  # resolved once
    out = capsys.readouterr().out
    data = json.loads(out[out.index("{"):])
    assert data["episode_length"]["values"] == [5, 5]  # --set episode_length reached the env
    assert data["episode_reward"]["values"] == [0.0, 0.0]  # distance weight 0: no reward at all
    assert evaluate.main(["--checkpoint", str(trained_run), "--set", "no_such_key=1"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "unknown env config key" in err


def test_desired_kl_adapts_the_learning_rate(trained_run, tmp_path):
    from bitouch_mjx import train

    fixed = json.loads((trained_run / "train_summary.json").read_text())["last_scalars"]
    assert fixed["loss/learning_rate"] == pytest.approx(3e-4)
    # Any update moves the policy by far more than a KL of 1e-9, so each of the 2 x 4 SGD steps per update
    # divides the rate by 1.5 (down to brax's floor of 1e-5).
    logdir = tmp_path / "kl"
    assert train.main(["--task", fake_env.FAKE_TASK, "--num-envs", "8", "--num-timesteps", "2048",
                       "--image-size", "16", "--logdir", str(logdir), "--no-progress",
                       *set_args([*TINY_SETTINGS, "num_evals=2", "desired_kl=1e-9"])]) == 0
    adaptive = json.loads((logdir / "train_summary.json").read_text())["last_scalars"]
    assert 1e-5 <= adaptive["loss/learning_rate"] < 3e-4 / 1.5


def train_one_epoch(logdir) -> int:
    """A fake-env training that --max-minutes stops after its first epoch. num_evals=3: epochs end at 2048
    and 4096 steps; a tiny budget is past by the first one."""
    from bitouch_mjx import train

    return train.main(["--task", fake_env.FAKE_TASK, "--num-envs", "8", "--num-timesteps", "4096",
                       "--image-size", "16", "--logdir", str(logdir), "--no-progress", "--max-minutes", "1e-6",
                       *set_args([*TINY_SETTINGS, NO_CALLBACK])])


def test_max_minutes_stops_after_the_first_epoch_past_it_and_keeps_its_checkpoint(tmp_path, capsys):
    logdir = tmp_path / "timed"
    assert train_one_epoch(logdir) == 0
    assert "stopped by --max-minutes" in capsys.readouterr().out
    assert [int(p.name) for p in checkpoint.list_checkpoints(logdir)] == [2048]
    summary = json.loads((logdir / "train_summary.json").read_text())
    assert summary["stopped_by_time_limit"] is True and summary["env_steps"] == 2048
    lines = [json.loads(line) for line in (logdir / "metrics.jsonl").read_text().splitlines()]
    assert any(line["step"] == 2048 and "perf/env_steps_per_s" in line for line in lines)


def test_brax_builds_its_unused_evaluator_on_one_world_of_the_null_env(tmp_path, monkeypatch):
    # brax's PPO builds an Evaluator, which compiles and runs a reset of num_eval_envs worlds of eval_env,
    # even with run_evals=False. On the task's env that was a 128-world reset (8-27 s of compile on the CPU).
    from brax.training import acting

    built = []

    class Recording(acting.Evaluator):
        def __init__(self, eval_env, *args, num_eval_envs, **kwargs):
            built.append((eval_env, num_eval_envs))
            super().__init__(eval_env, *args, num_eval_envs=num_eval_envs, **kwargs)

    monkeypatch.setattr(acting, "Evaluator", Recording)
    assert train_one_epoch(tmp_path / "run") == 0  # the max_minutes test's run: its compiled programs
    (env, worlds), = built
    while hasattr(env, "env"):  # brax's and our wrappers around it
        env = env.env
    assert isinstance(env, agent_env.UnusedEvalEnv) and worlds == 1


def test_max_minutes_stops_before_an_epoch_that_would_end_past_it(monkeypatch):
    clock = {"now": 1000.0}
    monkeypatch.setattr(progress.time, "time", lambda: clock["now"])
    reporter = progress.ProgressReporter(total_steps=10_000, step_offset=0, logdir=None, headline=None,
                                         env_metrics=(), final_metrics=(), show_progress=False, user_fn=None,
                                         time_limit_s=100.0)
    epoch = {"training/policy_loss": 0.0}
    clock["now"] += 70.0  # first epoch, compilation included: 70 s; 30 s left, no guide to the next one
    reporter(1000, epoch)
    clock["now"] += 20.0  # second epoch: 20 s; at 90 s another 20 s would end at 110 s
    with pytest.raises(progress.TimeLimitReached):
        reporter(2000, epoch)
    clock["now"] += 20.0
    reporter.start_time = clock["now"] - 75.0  # at 75 s after another 20 s epoch: 95 s still fits
    reporter(3000, epoch)
    assert reporter.last_epoch_s == 20.0


def test_max_minutes_must_be_positive():
    from bitouch_mjx import train

    with pytest.raises(SystemExit) as e:
        train.main(["--task", fake_env.FAKE_TASK, "--max-minutes", "0"])
    assert e.value.code == 2


def test_group_table_gives_successes_per_perturbation_count():
    from bitouch_mjx.ppo import evaluation

    counts = np.array([1, 2, 3, 1, 2, 3, 1], np.float32)
    success = np.array([1, 1, 0, 1, 0, 0, 0], np.float32)
    steps = np.array([10, 20, 0, 30, 0, 0, 0], np.float32)
    res = evaluation.EpisodeResults(metrics=dict(success=success, scheduled_perturbations=counts, steps=steps),
                                    episode_reward=np.zeros(7), episode_length=np.full(7, 300))
    g = evaluation.grouped(res, "scheduled_perturbations", "success")
    assert list(g) == ["1", "2", "3"] and [v["n"] for v in g.values()] == [3, 2, 2]
    assert g["1"]["mean"] == pytest.approx(2 / 3) and g["3"]["mean"] == 0.0
    table = evaluation.group_table("bi_gather", res, "scheduled_perturbations", "success")
    assert table.splitlines()[-1] == "| 7 episodes | 2/3 | 1/2 | 0/2 |"
    assert "(n=3)" in evaluation.group_table("t", res, "scheduled_perturbations", "steps")  # not 0/1: mean ± std
    data = evaluation.results_json("bi_gather", res, groups=("scheduled_perturbations", "success"))
    assert data["groups"]["success_by_scheduled_perturbations"]["2"] == dict(mean=0.5, std=0.5, n=2)


def test_evaluate_notes_a_training_key_that_the_eval_protocol_replaces():
    from bitouch_mjx import evaluate
    from bitouch_mjx.envs import bi_gather

    env = types.SimpleNamespace(config=bi_gather.default_config(), eval_replaces=bi_gather.BiGather.eval_replaces)
    notes = evaluate.replaced_key_notes(env, {"perturbation_count", "randomise"})
    assert notes == ["perturbation_count is training's; evaluation uses eval_perturbation_count=(1, 6) "
                     "(--set eval_perturbation_count=...)"]
    assert evaluate.replaced_key_notes(env, {"perturbation_count", "eval_perturbation_count"}) == []
    # A task whose protocol replaces nothing (the contract's default, here the fake env's).
    assert evaluate.replaced_key_notes(fake_env.FakeTouchEnv(), {"perturbation_count"}) == []


class _BlowsUpAtTheWall(fake_env.FakeTouchEnv):
    """The base envs' contract on an unstable step: done, `unstable` 1, task metrics kept at the last step's.
    Here it happens when point 0 reaches the right wall in an episode whose goal is in the right half."""

    def reset(self, rng):
        state = super().reset(rng)
        return state.replace(metrics={**state.metrics, "unstable": jnp.zeros(())})

    def step(self, state, action):
        nstate = super().step(state, action)
        unstable = (nstate.info["pos"][0, 0] >= 1.0) & (nstate.info["goal"][0] > 0.5)
        metrics = {k: jnp.where(unstable, state.metrics[k], v) for k, v in nstate.metrics.items()}
        return nstate.replace(done=unstable.astype(jnp.float32),
                              metrics={**metrics, "unstable": unstable.astype(jnp.float32)})


def test_evaluation_reports_the_episodes_an_unstable_step_ended():
    from bitouch_mjx.ppo import evaluation

    env = _BlowsUpAtTheWall(episode_length=12)
    runner = evaluation.EpisodeRunner(env, num_episodes=8, episode_length=12, metric_names=env.eval_metrics)
    results = runner.run(lambda obs, key: (jnp.ones((obs["proprio"].shape[0], 4)), {}), seed=3)  # all to +x
    goals = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), 8)).info["goal"][:, 0]
    cut = np.asarray(goals > 0.5)
    assert 0 < cut.sum() < 8  # both kinds among the 8 episodes
    assert results.metrics["unstable"].tolist() == cut.astype(float).tolist()  # kept beside the table's metrics
    assert np.all(results.episode_length[cut] < 12) and np.all(results.episode_length[~cut] == 12)
    assert results.unstable_note().startswith(f"{cut.sum()} of 8 episodes ended early on an unstable")
    assert "unstable" not in evaluation.markdown_table("t", results, env.eval_metrics)
    stable = evaluation.EpisodeRunner(fake_env.FakeTouchEnv(), 2, 5).run(lambda o, k: (jnp.zeros((2, 4)), {}))
    assert "unstable" not in stable.metrics and stable.unstable_note() is None
