"""The command-line tools reject bad input with exit code 2 and one line on stderr, and write nothing."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fake_env
from bitouch_mjx import bench, evaluate, train

REPO = Path(__file__).resolve().parent.parent
fake_env.register()


def _run_in_process(main, argv, capsys) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own errors
        code = e.code
    return code, capsys.readouterr().err


def _repo_env(drop: tuple[str, ...] = (), **extra: str) -> dict[str, str]:
    """This process's environment for a child Python that imports the repository's package."""
    env = {k: v for k, v in os.environ.items() if k not in drop}
    return dict(env, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]), **extra)


def _assert_one_line(err: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and "error:" in lines[0]


@pytest.mark.parametrize("argv", [
    ["--task", "no_such_task"],
    ["--num-envs", "0"],
    ["--num-envs", "-8"],
    ["--num-envs", "eight"],
    ["--num-timesteps", "0"],
    ["--image-size", "0"],
    ["--preset", "gpu"],
    ["--set", "no_such_key=1"],
    ["--set", "num_envs=abc"],
    ["--set", "missing_equals_sign"],
    ["--set", "speed_per_step=fast"],  # an env key with a value of the wrong type
    ["--set", "batch_size=7"],  # 7 x 4 minibatches is not a multiple of 32 envs
    ["--set", "desired_kl=-0.01"],
    ["--resume"],  # resume needs the run: --logdir or a DIR
    ["--num-envs", "1e400"],  # overflows int(float(...))
    ["--set", "num_envs=inf"],
    ["--set", "num_envs=1e400"],
], ids=lambda a: " ".join(a))
def test_train_rejects_bad_input_with_one_line_and_exit_2(argv, capsys, tmp_path):
    code, err = _run_in_process(train.main, ["--task", fake_env.FAKE_TASK, "--logdir", str(tmp_path / "run"),
                                             *argv], capsys)
    assert code == 2
    _assert_one_line(err)
    assert not (tmp_path / "run").exists()  # nothing written


@pytest.mark.parametrize("setting,message", [
    ("arm_drive=mocap", "unknown arm_drive 'mocap'"),
    ("table_contact=mesh", "unknown table_contact 'mesh'"),
    ("object_contact_steps=0", "object_contact_steps must be > 0"),
    ("impl=mjc", "unknown impl 'mjc'"),
    ("warp_contacts_per_world=0", "warp_contacts_per_world positive"),
    ("randomise.tip_friction=1.2,0.8", "randomise.tip_friction must be (low, high) with 0 < low <= high"),
    ("randomise.image_noise=-0.1", "randomise.image_noise must not be negative"),
])
def test_train_rejects_an_unknown_drive_or_physics_impl_before_writing(setting, message, capsys, tmp_path):
    """A real task: the env's ValueError (raised before anything compiles) is one line, exit 2."""
    code, err = _run_in_process(train.main, ["--task", "bi_lift", "--logdir", str(tmp_path / "run"),
                                             "--set", setting], capsys)
    assert code == 2 and message in err
    _assert_one_line(err)
    assert not (tmp_path / "run").exists()


def test_train_on_warp_with_no_contacts_per_world_is_one_line(capsys, tmp_path):
    code, err = _run_in_process(train.main, ["--task", "bi_lift", "--logdir", str(tmp_path / "run"), "--set",
                                             "impl=warp", "--set", "warp_contacts_per_world=0"], capsys)
    assert code == 2 and "warp_contacts_per_world positive" in err
    _assert_one_line(err)
    assert not (tmp_path / "run").exists()


def test_train_on_warp_without_warp_lang_says_how_to_install_it(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "warp", None)  # `import warp` now raises ImportError
    code, err = _run_in_process(train.main, ["--task", "bi_lift", "--logdir", str(tmp_path / "run"),
                                             "--set", "impl=warp"], capsys)
    assert code == 2 and "impl=warp needs warp-lang: pip install" in err
    _assert_one_line(err)
    assert not (tmp_path / "run").exists()


def test_train_refuses_a_logdir_with_checkpoints_and_leaves_it_as_it_was(tmp_path, capsys):
    run = tmp_path / "run"
    ckpt = run / "checkpoints" / "000000001000"
    (ckpt / "params").mkdir(parents=True)
    (ckpt / "config.json").write_text("{}")
    (run / "notes.txt").write_text("keep me")
    before = sorted((p.relative_to(run), p.stat().st_mtime_ns) for p in run.rglob("*"))
    code, err = _run_in_process(train.main, ["--task", fake_env.FAKE_TASK, "--logdir", str(run)], capsys)
    assert code == 2 and "already holds checkpoints" in err
    _assert_one_line(err)
    code, err = _run_in_process(train.main, ["--task", fake_env.FAKE_TASK, "--logdir", str(run),
                                             "--num-envs", "0"], capsys)
    assert code == 2
    assert sorted((p.relative_to(run), p.stat().st_mtime_ns) for p in run.rglob("*")) == before


def _fake_checkpoint(path: Path, step: int) -> Path:
    """A checkpoint directory with a real run config (bi_push's shipped one) and empty params."""
    config = json.loads((REPO / "policies" / "bi_push" / "config.json").read_text())
    (path / "params").mkdir(parents=True)
    (path / "config.json").write_text(json.dumps(dict(config, step=step)))
    return path


def _tree(root: Path) -> list:
    return sorted((p.relative_to(root), p.stat().st_mtime_ns) for p in root.rglob("*"))


def test_train_refuses_a_checkpoint_as_logdir_and_a_fork_into_its_own_run(tmp_path, capsys):
    lone = _fake_checkpoint(tmp_path / "policy", 5000)
    run = tmp_path / "run"
    early = _fake_checkpoint(run / "checkpoints" / f"{1000:012d}", 1000)
    _fake_checkpoint(run / "checkpoints" / f"{2000:012d}", 2000)
    before = _tree(tmp_path)
    for argv, message in [(["--logdir", str(lone)], "is a checkpoint"),
                          (["--resume", str(lone), "--logdir", str(lone)], "is a checkpoint"),
                          (["--resume", str(early)], f"past step 1000 (latest {2000:012d})")]:
        code, err = _run_in_process(train.main, ["--task", "bi_push", *argv, "--no-progress"], capsys)
        assert code == 2 and message in err, err
        _assert_one_line(err)
    assert _tree(tmp_path) == before


def test_train_resumes_a_lone_checkpoint_into_a_new_run_dir_with_its_task(tmp_path, capsys, monkeypatch):
    from bitouch_mjx.ppo import driver, resolve

    lone = _fake_checkpoint(tmp_path / "policy", 5000)
    seen = []

    def fake_train(run, logdir, **kw):
        seen.append((run.task, Path(logdir), run.checkpoint))
        raise resolve.ConfigError("stop here")

    monkeypatch.setattr(driver, "train", fake_train)
    monkeypatch.chdir(tmp_path)
    code, err = _run_in_process(train.main, ["--resume", str(lone), "--no-progress"], capsys)
    assert code == 2 and "stop here" in err
    (task, logdir, restore_from), = seen
    assert task == "bi_push" and Path(restore_from) == lone
    assert logdir.parent == Path("runs") and logdir.name.startswith("bi_push-")


@pytest.mark.parametrize("extra", [0, 1], ids=["whole-epochs", "one-step-over"])
def test_train_says_how_many_steps_brax_will_run_when_it_rounds_up(extra, tmp_path, capsys, monkeypatch):
    from bitouch_mjx.ppo import config, driver, resolve

    def fake_train(*args, **kw):
        raise resolve.ConfigError("stop here")

    cfg = config.ppo_config(fake_env.FAKE_TASK)
    epochs = cfg.num_evals - 1
    epoch = cfg.batch_size * cfg.unroll_length * cfg.num_minibatches * epochs  # one training step per epoch
    monkeypatch.setattr(driver, "train", fake_train)
    code = train.main(["--task", fake_env.FAKE_TASK, "--logdir", str(tmp_path / "run"),
                       "--num-timesteps", str(epoch + extra), "--no-progress"])
    header = capsys.readouterr().out.splitlines()[0]
    assert code == 2 and f"{epoch + extra:,} steps" in header
    if extra:
        assert f"brax runs {2 * epoch:,}: whole training steps in each epoch" in header, header
    else:
        assert "brax runs" not in header, header


def test_an_older_run_keeps_the_observation_it_was_trained_with_after_the_default_changed(tmp_path, capsys,
                                                                                            monkeypatch):
    from bitouch_mjx.ppo import driver, resolve

    # A bi_push run from before the goal in the TCP pair's frame became the default: its overrides do not
    # name the key, its saved env config says it was off. Evaluation and a resumed run keep it off.
    lone = _fake_checkpoint(tmp_path / "policy", 5000)
    config = json.loads((lone / "config.json").read_text())
    config["env_overrides"].pop("goal_in_tcp_frame", None)
    config["env_config"]["goal_in_tcp_frame"] = False
    (lone / "config.json").write_text(json.dumps(config))
    assert resolve.resolve(checkpoint=lone, env_only=True).env.goal_in_tcp_frame is False  # as evaluate
    assert resolve.resolve(checkpoint=lone, settings=[("goal_in_tcp_frame", "true")], env_only=True).env.goal_in_tcp_frame
    seen = []

    def fake_train(run, logdir, **kw):
        seen.append(run.env_overrides)
        raise resolve.ConfigError("stop here")

    monkeypatch.setattr(driver, "train", fake_train)
    code, _ = _run_in_process(train.main, ["--resume", str(lone), "--logdir", str(tmp_path / "run"),
                                           "--no-progress"], capsys)
    assert code == 2 and seen[-1]["goal_in_tcp_frame"] is False


@pytest.mark.parametrize("text", ["{", '{"task": "bi_push"}'], ids=["not-json", "no-run-keys"])
def test_a_broken_checkpoint_config_is_one_line_for_train_and_evaluate(text, tmp_path, capsys):
    ckpt = tmp_path / "ckpt"
    (ckpt / "params").mkdir(parents=True)
    (ckpt / "config.json").write_text(text)
    for main, argv in [(train.main, ["--resume", str(ckpt), "--logdir", str(tmp_path / "run")]),
                       (evaluate.main, ["--checkpoint", str(ckpt)])]:
        code, err = _run_in_process(main, argv, capsys)
        assert code == 2 and str(ckpt / "config.json") in err, err
        _assert_one_line(err)
    assert not (tmp_path / "run").exists()


def test_train_out_of_device_memory_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    from bitouch_mjx.ppo import driver, resolve

    def oom(*args, **kwargs):
        raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to allocate 93.21GiB")

    monkeypatch.setattr(driver, "train", oom)
    code, err = _run_in_process(train.main, ["--task", fake_env.FAKE_TASK, "--logdir", str(tmp_path / "run"),
                                             "--image-size", "16"], capsys)
    assert code == 2
    _assert_one_line(err)
    assert "out of device memory" in err and "16²" in err


@pytest.mark.parametrize("make_argv", [
    lambda d: ["--checkpoint", str(d / "missing")],
    lambda d: ["--checkpoint", str(d)],  # exists, holds no checkpoint
    lambda d: ["--checkpoint", str(d), "--episodes", "0"],
    lambda d: [],  # --checkpoint is required
], ids=["missing", "not-a-checkpoint", "zero-episodes", "no-checkpoint-flag"])
def test_evaluate_rejects_bad_input_with_one_line_and_exit_2(make_argv, capsys, tmp_path):
    code, err = _run_in_process(evaluate.main, make_argv(tmp_path), capsys)
    assert code == 2
    _assert_one_line(err)


@pytest.mark.parametrize("argv", [
    ["--tasks", "no_such_task", "--no-train"],
    ["--tasks", "bi_reorient", "--no-train", "--set", "no_such_key=1"],
    ["--tasks", "bi_reorient", "--no-train", "--set", "sim_dt_s=fast"],
], ids=["unknown-task", "unknown-env-key", "bad-value"])
def test_bench_rejects_bad_input_with_one_line_and_exit_2(argv, capsys, tmp_path):
    out = tmp_path / "bench.json"
    code, err = _run_in_process(bench.main, [*argv, "--json", str(out)], capsys)
    assert code == 2
    _assert_one_line(err)
    assert not out.exists()


def test_bench_applies_env_settings(capsys, tmp_path):
    out = tmp_path / "bench.json"
    argv = ["--tasks", fake_env.FAKE_TASK, "--num-envs", "4", "--steps", "3", "--repeats", "1", "--images", "on",
            "--no-train", "--set", "speed_per_step=0.05", "--json", str(out)]
    code, _ = _run_in_process(bench.main, argv, capsys)
    assert code == 0
    report = json.loads(out.read_text())
    (row,) = report["env"]
    # a figure is only comparable with the stack that produced it
    assert {"jax", "mujoco", "mujoco-mjx", "brax"} <= set(report["versions"])
    assert row["ok"] and row["num_envs"] == 4 and row["env_steps_per_s"] > 0
    assert row["overrides"]["speed_per_step"] == 0.05 and row["unstable_worlds"] == 0


def test_bench_times_the_training_and_the_learner_alone(capsys, tmp_path):
    out = tmp_path / "bench.json"
    argv = ["--tasks", fake_env.FAKE_TASK, "--num-envs", "4", "--steps", "2", "--repeats", "1", "--images", "on",
            "--train-num-envs", "4", "--json", str(out)]
    code, _ = _run_in_process(bench.main, argv, capsys)
    assert code == 0
    rows = json.loads(out.read_text())["train"]
    assert [r["physics"] for r in rows] == ["task", "none"]
    assert all(r["ok"] and r["env_steps"] > 0 and r["env_steps_per_s_overall"] > 0 for r in rows), rows
    # The stand-in steps nothing: no reward, where the task's is minus the points' distance from the goal.
    task, alone = (r["last_episode_metrics"]["episode/sum_reward"] for r in rows)
    assert alone == 0.0 and task < 0.0


@pytest.mark.parametrize("argv", [
    ["-m", "bitouch_mjx.train", "--task", "no_such_task"],
    ["-m", "bitouch_mjx.evaluate", "--checkpoint", "/no/such/dir"],
], ids=["train", "evaluate"])
def test_the_real_processes_exit_2_with_one_line_and_no_traceback(argv):
    env = _repo_env()
    proc = subprocess.run([sys.executable, *argv], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    _assert_one_line(proc.stderr)


def test_a_nested_env_key_reaches_make_as_its_whole_section():
    from bitouch_mjx.ppo import resolve

    run = resolve.resolve(fake_env.FAKE_TASK, settings=[("reward_config.scales.distance", "2.5"),
                                                        ("learning_rate", "1e-3")])
    assert run.ppo.learning_rate == 1e-3
    assert run.env_overrides["reward_config"] == {"scales": {"distance": 2.5}}
    assert fake_env.FakeTouchEnv(**run.env_overrides).config.reward_config.scales.distance == 2.5


def test_a_renamed_env_key_is_one_line_naming_the_new_one_and_old_runs_read_with_the_new_names(capsys, tmp_path):
    from bitouch_mjx import envs

    code, err = _run_in_process(train.main, ["--task", "bi_push", "--logdir", str(tmp_path / "run"),
                                             "--set", "sim_dt=0.01"], capsys)
    _assert_one_line(err)
    assert code == 2 and "'sim_dt' is now 'sim_dt_s'" in err and not (tmp_path / "run").exists()
    old = {"sim_dt": 0.0142857, "ctrl_dt": 0.1, "max_yaw_rate_dps": 180.0, "image_size": 32}
    assert envs.renamed(old) == {"sim_dt_s": 0.0142857, "ctrl_dt_s": 0.1, "max_yaw_rate_radps": np.pi,
                                 "image_size": 32}


@pytest.mark.parametrize("user_setting, expected", [(None, "{xdg}/bitouch_mjx/jax"), ("{tmp}/mine", "{tmp}/mine"),
                                                    ("", "None")])
def test_the_clis_compilation_cache_defaults_to_the_users_cache_dir_and_respects_jax_s_variable(
        tmp_path, user_setting, expected):
    env = _repo_env(drop=("JAX_COMPILATION_CACHE_DIR",), XDG_CACHE_HOME=str(tmp_path / "xdg"))
    if user_setting is not None:
        env["JAX_COMPILATION_CACHE_DIR"] = user_setting.format(tmp=tmp_path)
    code = "from bitouch_mjx.ppo import cli; print(cli.use_compilation_cache())"
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == expected.format(xdg=tmp_path / "xdg", tmp=tmp_path)


@pytest.mark.parametrize("jax_first", [False, True], ids=["package-first", "jax-first"])
def test_the_cpu_scheduler_flag_is_set_at_import_or_its_absence_is_reported(jax_first):
    # the flag avoids a hang of XLA's CPU backend; it only works if set before the backend starts
    code = ("import jax; jax.devices(); import bitouch_mjx" if jax_first else "import bitouch_mjx, jax; jax.devices()")
    env = _repo_env(drop=("XLA_FLAGS",), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert ("import bitouch_mjx first" in proc.stderr) == jax_first, proc.stderr


# --- output paths, damaged checkpoints, --set help and hints: all before any compile -------------------

SHIPPED = REPO / "policies" / "bi_lift"


def _bad_out_paths(tmp_path: Path, suffix: str) -> dict[str, Path]:
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    (tmp_path / "a_dir").mkdir()
    return {"missing-dir": tmp_path / "no" / "such" / f"x{suffix}", "under-a-file": a_file / f"x{suffix}",
            "a-folder": tmp_path / "a_dir", "unknown-extension": tmp_path / "x.txt"}


@pytest.mark.parametrize("case", ["missing-dir", "under-a-file", "a-folder", "unknown-extension"])
def test_render_refuses_an_unwritable_out_before_rendering(case, tmp_path, capsys, monkeypatch):
    from bitouch_mjx import render

    monkeypatch.setattr(render, "render_task", lambda *a, **k: pytest.fail("rendered before checking --out"))
    out = _bad_out_paths(tmp_path, ".png")[case]
    code, err = _run_in_process(render.main, ["--task", "bi_lift", "--out", str(out)], capsys)
    assert code == 2
    _assert_one_line(err)
    assert "--out" in err and not (tmp_path / "no").exists()


@pytest.mark.parametrize("case", ["under-a-file", "a-folder", "unknown-extension"])
def test_evaluate_refuses_an_unwritable_video_before_loading_anything(case, tmp_path, capsys, monkeypatch):
    from bitouch_mjx.ppo import checkpoint

    monkeypatch.setattr(checkpoint, "load", lambda *a, **k: pytest.fail("loaded before checking --video"))
    video = _bad_out_paths(tmp_path, ".mp4")[case]
    code, err = _run_in_process(evaluate.main, ["--checkpoint", str(SHIPPED), "--video", str(video)], capsys)
    assert code == 2
    _assert_one_line(err)
    assert "--video" in err


def _damaged_copy(tmp_path: Path, how: str) -> Path:
    import shutil

    ckpt = tmp_path / "ckpt"
    shutil.copytree(SHIPPED, ckpt)
    params = ckpt / "params"
    if how == "empty":
        shutil.rmtree(params)
        params.mkdir()
    else:  # every array file cut to 100 bytes, as an interrupted copy leaves them
        for f in params.rglob("*"):
            if f.is_file() and f.parent.name == "d" and f.stat().st_size > 100:
                f.write_bytes(f.read_bytes()[:100])
    return ckpt


def test_a_checkpoint_with_an_empty_params_dir_is_one_line_and_exit_2(tmp_path, capsys):
    from bitouch_mjx import export_policy

    ckpt = _damaged_copy(tmp_path, "empty")
    for main, extra in [(evaluate.main, []), (export_policy.main, ["--out", str(tmp_path / "p.npz")])]:
        code, err = _run_in_process(main, ["--checkpoint", str(ckpt), *extra], capsys)
        assert code == 2 and "empty params/" in err, err
        _assert_one_line(err)
    assert not (tmp_path / "p.npz").exists()


def test_a_checkpoint_with_truncated_params_is_one_line_and_exit_2(tmp_path):
    # a real process: the reads Orbax abandons could still print tracebacks at exit
    ckpt = _damaged_copy(tmp_path, "truncated")
    proc = subprocess.run([sys.executable, "-m", "bitouch_mjx.evaluate", "--checkpoint", str(ckpt)], cwd=REPO,
                          env=_repo_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    _assert_one_line(proc.stderr)
    assert "cannot read the parameters" in proc.stderr


def test_set_with_a_misspelt_key_suggests_the_nearest(capsys, tmp_path):
    code, err = _run_in_process(train.main, ["--task", fake_env.FAKE_TASK, "--logdir", str(tmp_path / "run"),
                                             "--set", "lerning_rate=1e-3"], capsys)
    assert code == 2 and "did you mean learning_rate?" in err
    _assert_one_line(err)
    code, err = _run_in_process(evaluate.main, ["--checkpoint", str(SHIPPED), "--set", "randomise.tip_fricton=1,1"],
                                capsys)
    assert code == 2 and "did you mean randomise.tip_friction" in err
    _assert_one_line(err)
    assert not (tmp_path / "run").exists()


def test_set_help_lists_the_keys_and_exits_0(capsys, tmp_path):
    from bitouch_mjx.ppo import cli, config

    code = train.main(["--task", fake_env.FAKE_TASK, "--logdir", str(tmp_path / "run"), "--set", "help"])
    out = capsys.readouterr().out
    assert code == 0 and not (tmp_path / "run").exists()
    keys = {line.split("=")[0].strip() for line in out.splitlines() if line.startswith("  ")}
    assert "learning_rate" in keys and "network.tactile_feature_size" in keys  # PPO keys, nested dotted
    assert set(cli.config_keys(fake_env.default_config())) <= keys  # and every env key
    assert not any(k == "env" or k.startswith("env.") for k in keys)  # the preset's env section is by env name
    assert f"  learning_rate = {config.ppo_config(fake_env.FAKE_TASK).learning_rate!r}" in out
    assert evaluate.main(["--checkpoint", str(SHIPPED), "--set", "help"]) == 0
    out = capsys.readouterr().out
    assert "  randomise.tip_friction = " in out and "learning_rate" not in out  # evaluate sets env keys only


def test_train_ends_with_what_the_run_reached_beside_the_shipped_policy():
    shipped = json.loads((REPO / "policies" / "bi_reorient" / "eval.json").read_text())["metrics"]
    lines = train.achievement_lines("bi_reorient", {"episode/success": 0.25, "episode/translation_error_mm": 2.5,
                                                    "episode/orientation_error_deg": 61.0, "loss/x": 1.0}, 81_920)
    assert len(lines) == 2
    assert lines[0].startswith("reached: ") and "success 0.25" in lines[0] and "61.00" in lines[0]
    assert "last training episodes" in lines[0] and "81,920 env steps" in lines[0]
    assert "policies/bi_reorient" in lines[1] and f"success {shipped['success']['mean']:.2f}" in lines[1]
    assert f"orientation_error_deg {shipped['orientation_error_deg']['mean']:.2f}" in lines[1]
    # a checkpoint evaluation, where one ran, is what the run reached
    lines = train.achievement_lines("bi_reorient", {"episode/success": 0.25, "eval/success": 0.5}, 81_920)
    assert "success 0.50" in lines[0] and "last evaluation" in lines[0]
    # a task with no shipped policy and no evaluation says nothing rather than guess
    assert train.achievement_lines(fake_env.FAKE_TASK, {"episode/final_error_mm": 3.0}, 100) == []


def test_an_mp4_written_after_jax_started_its_threads_gives_no_fork_warning(tmp_path):
    code = ("import jax, jax.numpy as jnp, numpy as np; jnp.zeros(3).block_until_ready(); "
            "from bitouch_mjx.ppo import evaluation; "
            f"evaluation.write_video({str(tmp_path / 'x.mp4')!r}, [np.zeros((16, 16, 3), np.uint8)] * 3, fps=10)")
    env = _repo_env(drop=("IMAGEIO_FFMPEG_NO_PREVENT_SIGINT",), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-W", "always", "-c", code], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "x.mp4").stat().st_size > 0
    assert "os.fork()" not in proc.stderr, proc.stderr
