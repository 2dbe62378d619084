"""The exported numpy actor acts as the JAX policy does, runs without JAX, and the export CLI's bad input."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from brax.training.acme import running_statistics, specs

from bitouch_mjx import export_policy
from bitouch_mjx.deploy import export, numpy_policy
from bitouch_mjx.observation import TACTILE_KEY
from bitouch_mjx.ppo import checkpoint, networks
from tiny import TINY_NET

REPO = Path(__file__).resolve().parents[1]


def test_same_padding_convolution_matches_a_hand_computed_sum():
    # A 3 × 3 all-ones kernel on a 4 × 4 image of ones, stride 1: each output counts the pixels its window
    # covers inside the image (SAME pads 1 each side): 4 at a corner, 6 on an edge, 9 inside, plus the bias.
    x = np.ones((1, 4, 4, 1), np.float32)
    y = numpy_policy.conv2d_same(x, np.ones((3, 3, 1, 1), np.float32), np.array([0.5], np.float32), 1)[0, :, :, 0]
    np.testing.assert_array_equal(y, [[4.5, 6.5, 6.5, 4.5], [6.5, 9.5, 9.5, 6.5], [6.5, 9.5, 9.5, 6.5],
                                      [4.5, 6.5, 6.5, 4.5]])
    # Stride 2 on a 1 × 5 row with a 2 × 2 kernel: ⌈5/2⌉ = 3 outputs; SAME pads the one missing pixel (and
    # the missing row) on the high side, so the last output sees the last pixel alone.
    x = np.arange(5, dtype=np.float32).reshape(1, 1, 5, 1)
    y = numpy_policy.conv2d_same(x, np.ones((2, 2, 1, 1), np.float32), np.zeros(1, np.float32), 2)
    np.testing.assert_array_equal(y[0, 0, :, 0], [0 + 1, 2 + 3, 4])


def _run_config(obs_size, net, normalize=True):
    return json.loads(json.dumps(dict(task="bi_reorient", observation_size=obs_size,
                                      action_size=3, normalize_observations=normalize, step=7,
                                      network=networks.normalised_network_config(net),
                                      env_config={"image_size": obs_size.get(TACTILE_KEY, (0, 0))[-1]})))


def _saved_checkpoint(path, obs_size, net, normalize=True, seed=0):
    """A checkpoint of freshly initialised networks, with running statistics far from mean 0, std 1."""
    run_config = _run_config(obs_size, net, normalize)
    nets = checkpoint.build_networks(run_config)
    kp, kv, ks = jax.random.split(jax.random.PRNGKey(seed), 3)
    vectors = {k: s for k, s in obs_size.items() if k != TACTILE_KEY}
    stats = running_statistics.init_state({k: specs.Array(s, np.dtype("float32")) for k, s in vectors.items()})
    batch = {k: jax.random.normal(jax.random.fold_in(ks, i), (64, *s)) * 3.0 - 2.0
             for i, (k, s) in enumerate(vectors.items())}
    stats = running_statistics.update(stats, batch)
    return checkpoint.save(path, (stats, nets.policy_network.init(kp), nets.value_network.init(kv)), run_config)


NETS = {
    # kernels larger than their strides, and odd SAME padding (3 then 1 pixels: 12 → 6 → 2), which XLA
    # splits with the extra pixel on the high side
    "conv": (dict(TINY_NET, tactile_channels=(4, 3), tactile_kernel_sizes=(5, 4), tactile_strides=(2, 3)), 12),
    "patch": (dict(TINY_NET, tactile_encoder="patch", tactile_channels=(4, 3), tactile_kernel_sizes=(4, 2),
                    tactile_strides=(4, 2)), 10),
    "elu_normal": (dict(TINY_NET, activation="elu", distribution_type="normal"), 8),
    "gelu_scaled": (dict(TINY_NET, activation="gelu", tactile_scale=0.1), 8),
    "tanh": (dict(TINY_NET, activation="tanh"), 8),
    "relu": (dict(TINY_NET, activation="relu"), 8),
}


@pytest.mark.parametrize("name", sorted(NETS))
def test_the_numpy_actor_gives_the_jax_policys_deterministic_actions(name, tmp_path):
    net, side = NETS[name]
    obs_size = {TACTILE_KEY: (2, side, side), "proprio": (6,), "privileged": (3,)}
    ckpt_dir = _saved_checkpoint(tmp_path / "ckpt", obs_size, net)
    out, policy = export.export(ckpt_dir, tmp_path / "policy.npz")
    assert policy.task == "bi_reorient" and policy.config["step"] == 7
    assert not any(k.startswith(("value", "normalizer/mean/privileged")) for k in policy.params)  # actor only
    obs = export_policy.random_observations(policy, 16, seed=1)
    # far outside the training statistics too, where tanh saturates and a wrong normaliser shows
    obs["proprio"][:4] *= 10.0
    jax_policy = checkpoint.load(ckpt_dir).make_policy(deterministic=True)
    expected = np.asarray(jax_policy(obs, jax.random.PRNGKey(0))[0])
    actions = policy(obs)
    assert actions.shape == (16, 3)
    np.testing.assert_allclose(actions, expected, atol=2e-5, rtol=1e-4)
    assert np.std(expected) > 0.01  # the actions differ between observations: the comparison means something
    single = policy({k: v[3] for k, v in obs.items()})  # one observation, unbatched
    np.testing.assert_allclose(single, expected[3], atol=2e-5, rtol=1e-4)


def test_a_policy_without_tactile_or_normaliser_exports(tmp_path):
    obs_size = {"proprio": (6,), "privileged": (3,)}
    ckpt_dir = _saved_checkpoint(tmp_path / "ckpt", obs_size, TINY_NET, normalize=False)
    _, policy = export.export(ckpt_dir, tmp_path / "p.npz")
    assert policy.tactile_shape is None and "normalizer/mean/proprio" not in policy.params
    obs = {"proprio": np.random.default_rng(0).normal(size=(5, 6)).astype(np.float32)}
    expected = checkpoint.load(ckpt_dir).make_policy()(obs, jax.random.PRNGKey(0))[0]
    np.testing.assert_allclose(policy(obs), np.asarray(expected), atol=2e-5)


def test_wrong_observation_shapes_are_refused(tmp_path):
    ckpt_dir = _saved_checkpoint(tmp_path / "ckpt", {TACTILE_KEY: (2, 8, 8), "proprio": (6,), "privileged": (3,)},
                                 TINY_NET)
    _, policy = export.export(ckpt_dir, tmp_path / "p.npz")
    with pytest.raises(ValueError, match="proprio has 5 entries"):
        policy({"proprio": np.zeros(5), TACTILE_KEY: np.zeros((2, 8, 8))})
    with pytest.raises(ValueError, match=r"\(2, 8, 8\) each"):
        policy({"proprio": np.zeros(6), TACTILE_KEY: np.zeros((2, 16, 16))})


def test_the_numpy_policy_runs_without_jax_imported(tmp_path):
    """What the robot's PC needs: numpy and this one module."""
    _, policy = export.export(REPO / "policies" / "bi_lift", tmp_path / "bi_lift.npz")
    obs = export_policy.random_observations(policy, 1)
    np.savez(tmp_path / "obs.npz", **obs)
    expected = policy(obs)[0]
    code = textwrap.dedent(f"""
        import sys
        import numpy as np
        from bitouch_mjx.deploy.numpy_policy import NumpyPolicy
        policy = NumpyPolicy.load({str(tmp_path / 'bi_lift.npz')!r})
        obs = dict(np.load({str(tmp_path / 'obs.npz')!r}))
        print(policy({{k: v[0] for k, v in obs.items()}}).tolist())
        assert not [m for m in ("jax", "flax", "brax", "mujoco") if m in sys.modules], sorted(sys.modules)
    """)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert done.returncode == 0, done.stderr
    np.testing.assert_allclose(json.loads(done.stdout), expected, atol=1e-6)


def test_export_cli_checks_a_shipped_policy_and_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "reorient.npz"
    assert export_policy.main(["--checkpoint", str(REPO / "policies" / "bi_reorient"), "--out", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"{out}: bi_reorient at step ") and "differ by at most" in line
    diff = float(line.split("differ by at most ")[1].split(";")[0])
    assert diff <= export_policy.TOLERANCE
    before = out.read_bytes()
    cases = [
        (["--checkpoint", str(tmp_path / "missing"), "--out", str(tmp_path / "x.npz")], "no such checkpoint"),
        (["--checkpoint", str(REPO / "policies" / "bi_reorient"), "--out", str(out)], "exists; pass --force"),
        (["--checkpoint", str(REPO / "policies" / "bi_reorient"), "--out", str(tmp_path / "x.onnx")], "must end in .npz"),
        (["--out", str(tmp_path / "x.npz")], "required: --checkpoint"),
    ]
    for argv, message in cases:
        assert _exit_code(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    empty = tmp_path / "empty" / "checkpoints" / "000000000001"
    (empty / "params").mkdir(parents=True)
    (empty / "config.json").write_text((REPO / "policies" / "bi_reorient" / "config.json").read_text())
    assert _exit_code(["--checkpoint", str(empty), "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has an empty params/" in err, err
    shutil.rmtree(tmp_path / "empty")
    assert out.read_bytes() == before  # the refused overwrite left the file as it was
    assert not (tmp_path / "x.npz").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["reorient.npz"]


def _exit_code(argv) -> int:
    """The CLI's exit code, whether main returns it or argparse exits."""
    try:
        return export_policy.main(argv)
    except SystemExit as e:
        return e.code


def test_an_export_that_fails_its_check_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(export_policy, "TOLERANCE", -1.0)  # no difference passes
    out = tmp_path / "lift.npz"
    assert _exit_code(["--checkpoint", str(REPO / "policies" / "bi_lift"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "differs from the JAX policy" in err and "not written" in err, err
    assert list(tmp_path.iterdir()) == []
