"""A tiny training of real tasks runs end to end: train CLI → checkpoint → evaluate CLI, finite metrics.
bi_gather runs the paper's two-step curriculum in one run (object line, then the TCP line). bi_push's is the
training notebook's (tests/test_notebooks.py)."""
from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from bitouch_mjx import envs, evaluate, train
from bitouch_mjx.ppo import checkpoint, resolve
from tiny import NO_CALLBACK, TINY_SETTINGS, set_args

EPISODE = 20  # short episodes: the evaluation rollout is episode_length steps long


def tiny_train(logdir, task, *extra):
    """A tiny training without brax's host callback (tests/tiny.py: NO_CALLBACK), so that it is cached."""
    return train.main(["--task", task, "--num-envs", "8", "--num-timesteps", "2048", "--image-size", "8",
                       "--logdir", str(logdir), "--no-progress", "--set", f"episode_length={EPISODE}",
                       *set_args([*TINY_SETTINGS, NO_CALLBACK]), *extra])


def check_evaluation(logdir, task, tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert evaluate.main(["--checkpoint", str(logdir), "--episodes", "2", "--json", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert f"| {task} | 2 |" in stdout
    data = json.loads(out.read_text())
    names = envs.make(task, image_size=8).eval_metrics
    assert set(names) <= set(data["metrics"]), (names, list(data["metrics"]))
    for name, stats in data["metrics"].items():
        assert np.isfinite(stats["mean"]) and np.isfinite(stats["std"]), name
    assert data["metrics"]["unstable"]["mean"] == 0  # no world went non-finite or past max_qvel
    leaves = jax.tree.leaves(checkpoint.load(logdir).params)
    assert leaves and all(np.all(np.isfinite(np.asarray(x))) for x in leaves)  # what training left is finite
    assert all(0 < n <= EPISODE for n in data["episode_length"]["values"])
    return data


# bi_push's tiny training is the training notebook's test (tests/test_notebooks.py). bi_lift has none: its
# env is tests/test_envs.py's under the same training wrappers, and the train and evaluate path is the same for
# every task; its 110 s kept the cold suite near its 15-minute budget.
@pytest.mark.parametrize("task", ["bi_reorient"])
def test_tiny_training_checkpoints_and_evaluates(task, tmp_path, capsys):
    logdir = tmp_path / "run"
    assert tiny_train(logdir, task) == 0
    assert [int(p.name) for p in checkpoint.list_checkpoints(logdir)] == [1024, 2048]
    summary = json.loads((logdir / "train_summary.json").read_text())
    assert summary["env_steps"] == 2048 and summary["last_scalars"]["perf/env_steps_per_s"] > 0
    data = check_evaluation(logdir, task, tmp_path, capsys)
    assert data["step"] == 2048


def test_bi_gather_one_run_curriculum_with_randomisation_trains_and_evaluates(tmp_path, capsys):
    # The paper's two-step curriculum in one run (each env's first episode on the object line, then the TCP
    # line; one compile where a resumed second stage compiled everything again: a resume that changes an
    # env key is tests/test_ppo.py's), with domain randomisation, which the evaluation keeps.
    logdir = tmp_path / "run"
    assert tiny_train(logdir, "bi_gather", "--set", "gum_line=tcps", "--set", "gum_objects_episodes=1",
                      "--set", "randomise.table_friction=0.5,1.5", "--set", "randomise.image_noise=0.01") == 0
    ckpt = checkpoint.load(logdir)
    assert ckpt.step == 2048
    assert ckpt.config["ppo"]["log_training_metrics"] is False
    assert ckpt.config["env_overrides"]["gum_line"] == "tcps"
    assert ckpt.config["env_config"]["gum_line"] == "tcps" and ckpt.config["env_config"]["image_size"] == 8
    assert ckpt.config["env_config"]["gum_objects_episodes"] == 1
    assert ckpt.config["env_config"]["randomise"]["table_friction"] == [0.5, 1.5]
    assert ckpt.config["env_config"]["randomise"]["image_noise"] == 0.01
    data = check_evaluation(logdir, "bi_gather", tmp_path, capsys)
    assert data["step"] == 2048
    assert data["env_overrides"]["randomise"]["table_friction"] == [0.5, 1.5]
    # the paper's protocol: the two episodes are scheduled 1 and 2 perturbations, and grouped so
    assert data["metrics"]["scheduled_perturbations"]["values"] == [1.0, 2.0]
    assert sorted(data["groups"]["success_by_scheduled_perturbations"]) == ["1", "2"]
    # --nominal drops the run's randomisation and keeps its other overrides; --set still applies after it.
    # (Resolved without a rollout: one more bi_gather evaluation compiled for 77 s on a cold cache.)
    nominal = resolve.resolve(checkpoint=logdir, settings=[("randomise.object_mass", "0.9,1.1")], nominal=True,
                              env_only=True).env
    assert nominal.gum_line == "tcps" and nominal.image_size == 8
    assert list(nominal.randomise.object_mass) == [0.9, 1.1]
    assert list(nominal.randomise.table_friction) == [1.0, 1.0]
    assert nominal.randomise.image_noise == 0.0


def test_a_resumed_one_run_curriculum_counts_the_episodes_already_trained(tmp_path, monkeypatch):
    # A checkpoint of 8 envs at 2 × 8 × 20 steps: every env has finished two 20-step episodes of the three
    # it was to train on the object line, so one is left; an explicit --set still wins.
    from bitouch_mjx.ppo import config as ppo_config_lib, driver, resolve

    ckpt = tmp_path / "run" / "checkpoints" / f"{320:012d}"
    (ckpt / checkpoint.PARAMS_NAME).mkdir(parents=True)
    ppo = ppo_config_lib.ppo_config("bi_gather").to_dict()
    ppo.update(num_envs=8)
    overrides = {"gum_line": "tcps", "gum_objects_episodes": 3, "episode_length": EPISODE, "image_size": 8}
    run_config = {"task": "bi_gather", "step": 2 * 8 * EPISODE, "ppo": ppo, "env_overrides": overrides,
                  "env_config": {**envs.default_config("bi_gather").to_dict(), **overrides}, "network": ppo["network"],
                  "observation_size": {}, "action_size": 4, "normalize_observations": True}
    (ckpt / checkpoint.CONFIG_NAME).write_text(json.dumps(run_config, default=list))
    seen = []

    def fake_train(run, logdir, **kw):
        seen.append(run.env_overrides)
        raise resolve.ConfigError("stop here")

    monkeypatch.setattr(driver, "train", fake_train)
    assert train.main(["--task", "bi_gather", "--logdir", str(tmp_path / "run"), "--resume", "--no-progress"]) == 2
    assert seen[-1]["gum_objects_episodes"] == 1 and seen[-1]["gum_line"] == "tcps"
    assert train.main(["--task", "bi_gather", "--logdir", str(tmp_path / "run"), "--resume", "--no-progress",
                       "--set", "gum_objects_episodes=2"]) == 2
    assert seen[-1]["gum_objects_episodes"] == 2
    # A second resume: that run started at 320 with 3 object-line episodes left and trained one round
    # more, so 2 are left (not 3 less the 3 rounds since step 0). Older configs name their start only
    # through resumed_from.
    second = tmp_path / "run" / "checkpoints" / f"{480:012d}"
    (second / checkpoint.PARAMS_NAME).mkdir(parents=True)
    overrides["gum_objects_episodes"] = 3
    for start in (dict(start_step=320, resumed_from=str(ckpt)), dict(resumed_from=str(ckpt))):
        (second / checkpoint.CONFIG_NAME).write_text(json.dumps(
            dict(run_config, step=3 * 8 * EPISODE, env_overrides=overrides, **start), default=list))
        assert train.main(["--logdir", str(tmp_path / "run"), "--resume", "--no-progress"]) == 2
        assert seen[-1]["gum_objects_episodes"] == 2
