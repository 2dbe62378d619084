"""The trained policies shipped in policies/ load by rebuilding their networks and act on observations of
the shapes their env produces."""
from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from bitouch_mjx.observation import TACTILE_KEY
from bitouch_mjx.ppo import checkpoint

POLICIES = Path(__file__).resolve().parent.parent / "policies"
SHIPPED = sorted(p for p in POLICIES.iterdir() if p.is_dir()) if POLICIES.is_dir() else []


def test_at_least_one_policy_ships():
    assert SHIPPED, f"no policies under {POLICIES}"


@pytest.mark.parametrize("policy_dir", SHIPPED, ids=lambda p: p.name)
def test_a_shipped_policy_loads_and_gives_bounded_actions(policy_dir):
    ckpt = checkpoint.load(policy_dir)
    assert ckpt.config["task"] == policy_dir.name
    policy = ckpt.make_policy(deterministic=True)
    # Observations about the training distribution: the normaliser's mean ± half a std, blank images.
    rng = np.random.default_rng(0)
    stats = ckpt.params[0]
    obs = {}
    for key, shape in ckpt.config["observation_size"].items():
        if key in stats.mean:
            mean, std = np.asarray(stats.mean[key]), np.asarray(stats.std[key])
            obs[key] = (mean + 0.5 * std * rng.standard_normal((3, *shape))).astype(np.float32)
        else:
            obs[key] = np.zeros((3, *shape), np.float32)
    action, _ = policy(obs, jax.random.PRNGKey(0))
    action = np.asarray(action)
    assert action.shape == (3, ckpt.config["action_size"])
    assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
    assert not np.allclose(action[0], action[1])  # the observation matters
    # Its recorded evaluation is the task's table row.
    result = json.loads((policy_dir / "eval.json").read_text())
    assert result["task"] == policy_dir.name and result["step"] == ckpt.step
    assert set(ckpt.config["eval_metrics"]) <= set(result["metrics"])
    assert TACTILE_KEY in ckpt.config["observation_size"]  # the key the env's observation has
