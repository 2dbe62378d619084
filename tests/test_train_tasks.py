"""A tiny training of each real task runs end to end: train CLI → checkpoint → evaluate CLI, finite metrics.
bi_gather runs the paper's two-step curriculum: object line, then resumed with the TCP line."""
from __future__ import annotations

import json

import numpy as np
import pytest

from bitouch_mjx import envs, evaluate, train
from bitouch_mjx.ppo import checkpoint
from tiny import set_args

EPISODE = 20  # short episodes: the evaluation rollout is episode_length steps long


def tiny_train(logdir, task, *extra):
    return train.main(["--task", task, "--num-envs", "8", "--num-timesteps", "2048", "--image-size", "8",
                       "--logdir", str(logdir), "--no-progress", "--set", f"episode_length={EPISODE}",
                       *set_args(), *extra])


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
    assert all(0 < n <= EPISODE for n in data["episode_length"]["values"])
    return data


@pytest.mark.parametrize("task", ["bi_push", "bi_reorient", "bi_lift"])
def test_tiny_training_checkpoints_and_evaluates(task, tmp_path, capsys):
    logdir = tmp_path / "run"
    assert tiny_train(logdir, task) == 0
    assert [int(p.name) for p in checkpoint.list_checkpoints(logdir)] == [1024, 2048]
    summary = json.loads((logdir / "train_summary.json").read_text())
    assert summary["env_steps"] == 2048 and summary["last_scalars"]["perf/env_steps_per_s"] > 0
    assert summary["last_scalars"].get("episode/nonfinite_obs", 0.0) == 0.0
    data = check_evaluation(logdir, task, tmp_path, capsys)
    assert data["step"] == 2048


def test_bi_gather_curriculum_object_line_then_tcp_line(tmp_path, capsys):
    logdir = tmp_path / "run"
    assert tiny_train(logdir, "bi_gather", "--set", "gum_line=objects") == 0
    assert train.main(["--logdir", str(logdir), "--task", "bi_gather", "--resume", "--num-timesteps", "1024",
                       "--no-progress", "--set", "gum_line=tcps", "--set", "num_evals=2"]) == 0
    ckpt = checkpoint.load(logdir)
    assert ckpt.step == 3072
    assert ckpt.config["env_overrides"]["gum_line"] == "tcps"
    assert ckpt.config["env_config"]["gum_line"] == "tcps" and ckpt.config["env_config"]["image_size"] == 8
    first = json.loads((logdir / "checkpoints" / f"{2048:012d}" / "config.json").read_text())
    assert first["env_config"]["gum_line"] == "objects"
    data = check_evaluation(logdir, "bi_gather", tmp_path, capsys)
    assert data["step"] == 3072
