"""The ONNX export (deploy.onnx_policy, export_policy --format onnx): onnxruntime on the exported graph acts
as the JAX policy does, to 1e-5, for each encoder, activation and head; the CLI checks it before writing."""
from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from bitouch_mjx import export_policy  # noqa: E402
from bitouch_mjx.deploy import export, onnx_policy  # noqa: E402
from bitouch_mjx.observation import PROPRIO_KEY, TACTILE_KEY  # noqa: E402
from bitouch_mjx.ppo import checkpoint  # noqa: E402
from test_deploy import NETS, _saved_checkpoint  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", sorted(NETS))
def test_the_onnx_actor_gives_the_jax_policys_deterministic_actions(name, tmp_path):
    net, side = NETS[name]
    obs_size = {TACTILE_KEY: (2, side, side), PROPRIO_KEY: (6,), "privileged": (3,)}
    ckpt_dir = _saved_checkpoint(tmp_path / "ckpt", obs_size, net)
    out, policy = export.export_onnx(ckpt_dir, tmp_path / "policy.onnx")
    assert out.is_file() and policy.task == "bi_reorient" and policy.config["step"] == 7
    assert policy.inputs == [PROPRIO_KEY, TACTILE_KEY]  # the graph's inputs are named as the env's observations
    obs = export_policy.random_observations(policy, 16, seed=1)  # around the normaliser read from the graph
    obs["proprio"][:4] *= 10.0
    jax_policy = checkpoint.load(ckpt_dir).make_policy(deterministic=True)
    expected = np.asarray(jax_policy(obs, jax.random.PRNGKey(0))[0])
    actions = policy(obs)
    assert actions.shape == (16, 3) and np.std(expected) > 0.01
    assert np.max(np.abs(actions - expected)) < 1e-5
    np.testing.assert_allclose(policy({k: v[3] for k, v in obs.items()}), expected[3], atol=1e-5)


def test_a_policy_without_tactile_or_normaliser_exports_to_onnx(tmp_path):
    ckpt_dir = _saved_checkpoint(tmp_path / "ckpt", {"proprio": (6,), "privileged": (3,)}, NETS["relu"][0],
                                 normalize=False)
    _, policy = export.export_onnx(ckpt_dir, tmp_path / "p.onnx")
    assert policy.inputs == ["proprio"] and policy.params == {}
    obs = {"proprio": np.random.default_rng(0).normal(size=(5, 6)).astype(np.float32)}
    expected = checkpoint.load(ckpt_dir).make_policy()(obs, jax.random.PRNGKey(0))[0]
    assert np.max(np.abs(policy(obs) - np.asarray(expected))) < 1e-5


def test_the_cli_exports_a_shipped_policy_to_onnx_checked_against_jax(tmp_path, capsys, monkeypatch):
    out = tmp_path / "reorient.onnx"
    argv = ["--checkpoint", str(REPO / "policies" / "bi_reorient"), "--format", "onnx", "--out", str(out)]
    assert export_policy.main(argv) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"{out}: bi_reorient at step ") and "onnx vs JAX actions differ by at most" in line
    assert float(line.split("differ by at most ")[1].split(";")[0]) < 1e-5
    loaded = onnx_policy.OnnxPolicy.load(out)
    assert loaded.config["env_config"]["image_size"] == 64 and loaded.tactile_shape == (2, 64, 64)
    # A graph whose image input has another name (e.g. exported when it was 'tactile') is refused, with the fix
    model = onnx.load(out)
    model.graph.input[1].name = "tactile"
    for node in model.graph.node:
        node.input[:] = ["tactile" if name == TACTILE_KEY else name for name in node.input]
    with pytest.raises(ValueError, match="export the policy again"):
        onnx_policy.OnnxPolicy(model.SerializeToString())
    for bad, message in [
        (["--format", "onnx", "--out", str(tmp_path / "x.npz")], "must end in .onnx for --format onnx"),
        (["--format", "tflite", "--out", str(tmp_path / "x.onnx")], "--format must be one of numpy, onnx"),
        (["--format", "onnx", "--out", str(out)], "exists; pass --force"),
    ]:
        assert export_policy.main(["--checkpoint", str(REPO / "policies" / "bi_reorient"), *bad]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    monkeypatch.setattr(export_policy, "TOLERANCE_ONNX", -1.0)  # a check that fails writes nothing
    assert export_policy.main([*argv[:-1], str(tmp_path / "y.onnx")]) == 2
    assert "differs from the JAX policy" in capsys.readouterr().err
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "onnxruntime" else real(n, *a))
    assert export_policy.main([*argv[:-1], str(tmp_path / "z.onnx")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs onnxruntime: pip install 'bitouch_mjx[onnx]'" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reorient.onnx"]
