"""The pix2pix real-to-sim translator: the paper's shapes, a small one that learns a mapping, save/load."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bitouch_mjx import train_gan
from bitouch_mjx.deploy import gan

SMALL = gan.GanConfig(image_size=32, downsamplings=3, base_channels=4, learning_rate=2e-3)  # 4, 8, 16 channels


def test_the_papers_networks_at_128_px():
    c = gan.GanConfig()
    x = jax.ShapeDtypeStruct((2, 128, 128), jnp.float32)
    gp = jax.eval_shape(gan.Generator(c).init, jax.random.PRNGKey(0), x)
    assert jax.eval_shape(gan.Generator(c).apply, gp, x).shape == (2, 128, 128)
    # seven halvings reach 1 × 1 with 512 channels
    assert gp["params"]["down_6"]["kernel"].shape == (4, 4, 512, 512)
    assert [gp["params"][f"down_{i}"]["kernel"].shape[-1] for i in range(7)] == [64, 128, 256, 512, 512, 512, 512]
    # PatchGAN: 128 → 64 → 32 → 16 (stride 2), → 15 (stride 1, 4 × 4, pad 1), → 14 (the score conv)
    dp = jax.eval_shape(gan.Discriminator(c).init, jax.random.PRNGKey(0), x, x)
    assert jax.eval_shape(gan.Discriminator(c).apply, dp, x, x).shape == (2, 14, 14)
    assert c.score_grid() == 14
    with pytest.raises(ValueError, match="do not divide"):
        gan.GanConfig(downsamplings=8)  # 128 px halves only seven times
    # 16 → 8 → 4 → 2 → 1 → 0: no scores, so the adversarial loss would be NaN and silently drop out
    with pytest.raises(ValueError, match="score grid is empty at 16 px"):
        gan.GanConfig(image_size=16, downsamplings=4)


def _pairs(key, n):
    """Binary 'real' blobs, and as their 'sim' image the inverse, blurred: a mapping the generator can learn."""
    real = (jax.random.uniform(key, (n, 8, 8)) > 0.6).astype(jnp.float32)
    real = jnp.repeat(jnp.repeat(real, 4, axis=1), 4, axis=2)
    kernel = jnp.ones((3, 3)) / 9.0
    sim = jax.vmap(lambda im: jax.scipy.signal.convolve2d(1.0 - im, kernel, mode="same"))(real)
    return real, sim


@pytest.fixture(scope="module")
def trained():
    state = gan.init(SMALL, jax.random.PRNGKey(0))
    l1 = []
    key = jax.random.PRNGKey(1)
    for i in range(60):
        key, kd, ks = jax.random.split(key, 3)
        real, sim = _pairs(kd, 8)
        state, losses = gan.train_step(state, real, sim, ks)
        l1.append(float(losses["l1"]))
        assert all(np.isfinite(float(v)) for v in losses.values()), losses
    return state, l1


def test_training_learns_the_paired_mapping(trained):
    state, l1 = trained
    assert int(state.step) == 60
    real, sim = _pairs(jax.random.PRNGKey(99), 16)  # pairs it never saw
    out = gan.translate(state.generator_params, SMALL, real)
    assert out.shape == (16, 32, 32) and float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    untrained = gan.translate(gan.init(SMALL, jax.random.PRNGKey(0)).generator_params, SMALL, real)
    err, err0 = float(jnp.mean(jnp.abs(out - sim))), float(jnp.mean(jnp.abs(untrained - sim)))
    assert err < 0.5 * err0, (err, err0)
    assert np.mean(l1[-10:]) < 0.5 * np.mean(l1[:5]), l1


def test_a_saved_generator_translates_as_before(trained, tmp_path):
    state, _ = trained
    gan.save(tmp_path / "gan", state.generator_params, SMALL)
    params, config = gan.load(tmp_path / "gan")
    assert config == SMALL
    real, _ = _pairs(jax.random.PRNGKey(5), 4)
    np.testing.assert_array_equal(np.asarray(gan.translate(params, config, real)),
                                  np.asarray(gan.translate(state.generator_params, SMALL, real)))
    with pytest.raises(FileExistsError):
        gan.save(tmp_path / "gan", params, SMALL)


def test_the_training_cli_trains_saves_and_refuses_bad_input(tmp_path, capsys):
    real, sim = _pairs(jax.random.PRNGKey(7), 20)
    data = tmp_path / "pairs.npz"
    np.savez(data, real=np.asarray(real * 255).astype(np.uint8), sim=np.asarray(sim))  # uint8 and float both read
    small = ["--downsamplings", "3", "--base-channels", "4", "--learning-rate", "2e-3", "--batch-size", "8"]
    out = tmp_path / "gan"
    assert train_gan.main(["--data", str(data), "--out", str(out), "--epochs", "2", "--val-fraction", "0.2", *small]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines[:2]] == ["epoch 1/2", "epoch 2/2"]
    assert "adversarial" in lines[1] and "val L1" in lines[1] and "nan" not in lines[1]
    params, config = gan.load(out)
    assert config == SMALL
    np.save(tmp_path / "one.npy", np.zeros((4, 32, 32)))
    (tmp_path / "afile").write_text("")
    bad_shape = tmp_path / "bad.npz"
    np.savez(bad_shape, real=np.zeros((4, 32, 32)), sim=np.zeros((4, 32, 16)))
    for argv, message in [
        (["--data", str(data), "--out", str(out)], "exists"),
        (["--data", str(tmp_path / "none.npz"), "--out", str(tmp_path / "o")], "cannot read pairs"),
        (["--data", str(bad_shape), "--out", str(tmp_path / "o")], "must both be (N, S, S)"),
        (["--data", str(data), "--out", str(tmp_path / "o"), "--downsamplings", "6"], "do not divide"),
        (["--data", str(data), "--out", str(tmp_path / "o"), "--val-fraction", "1"], "--val-fraction"),
        (["--data", str(tmp_path / "one.npy"), "--out", str(tmp_path / "o")], "is one array"),
        (["--data", str(data), "--out", str(tmp_path / "afile" / "o")], "cannot make"),
    ]:
        assert train_gan.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "o").exists()
