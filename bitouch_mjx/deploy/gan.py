"""Real-to-sim image translation (pix2pix, docs/reference.md §6): the real TacTip's preprocessed image in, the image
the simulator would render for the same contact out, so that a policy trained on sim images runs on the robot.

    U-Net generator: `downsamplings` stride-2 4×4 convs (64 … 512 channels; at 128² seven reach 1×1), instance
        norm (not on the first or innermost), LeakyReLU 0.2; mirrored transposed convs with skip connections,
        dropout 0.5 on the three innermost; tanh out, mapped to [0, 1].
    Conditional PatchGAN discriminator: (real, sim) pair → a grid of real/fake scores, 4 conv blocks.
    Loss: least squares GAN + 100 × L1; Adam 2e-4, β (0.5, 0.999), batch 64 (the original's).

    state = init(GanConfig(), jax.random.PRNGKey(0))
    state, losses = train_step(state, real_batch, sim_batch, key)       # (B, 128, 128) images in [0, 1]
    sim_like = translate(state.generator_params, config, real_images)   # what the policy sees

Paired data comes from the sensor pressed on a flat surface at labelled poses (paper: 5,000 + 2,000 pairs,
depth 0.5–8 mm, ±30°) and the simulator rendering the same poses: bitouch_mjx.collect_pairs makes it (docs/robot.md).
"""
from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path
from typing import Any

import flax.linen as nn
import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp

CONFIG_NAME, PARAMS_NAME = "gan_config.json", "generator"


@dataclasses.dataclass(frozen=True)
class GanConfig:
    image_size: int = 128
    downsamplings: int = 7
    base_channels: int = 64
    max_channels: int = 512
    discriminator_blocks: int = 4
    dropout: float = 0.5
    dropout_layers: int = 3  # the innermost decoder layers that drop out while training
    l1_weight: float = 100.0
    learning_rate: float = 2e-4
    beta1: float = 0.5
    beta2: float = 0.999

    def __post_init__(self):
        if self.image_size % (2 ** self.downsamplings):
            raise ValueError(f"{self.downsamplings} stride-2 layers do not divide an image of {self.image_size} px")
        if self.score_grid() < 1:
            raise ValueError(f"the discriminator's score grid is empty at {self.image_size} px with "
                             f"{self.discriminator_blocks} blocks (32 px or more for 4)")

    def score_grid(self) -> int:
        """Side of the PatchGAN's score grid: stride-2 blocks halve, the last block and the score conv
        (4 × 4, stride 1, padding 1) each take one off."""
        side = self.image_size // 2 ** (self.discriminator_blocks - 1)
        return side - 2

    def channels(self, i: int) -> int:
        return min(self.base_channels * 2 ** i, self.max_channels)


_PAD1 = ((1, 1), (1, 1))  # 4 × 4 kernel, stride 2: exactly halves the side


class Generator(nn.Module):
    config: GanConfig

    @nn.compact
    def __call__(self, image, train: bool = False):
        c, n = self.config, self.config.downsamplings
        h = image[..., None] * 2.0 - 1.0
        skips = []
        for i in range(n):
            h = nn.Conv(c.channels(i), (4, 4), strides=(2, 2), padding=_PAD1, name=f"down_{i}")(h)
            if 0 < i < n - 1:  # none on the raw input's features, none on the 1 × 1 innermost
                h = nn.InstanceNorm(name=f"down_norm_{i}")(h)
            h = nn.leaky_relu(h, 0.2)
            skips.append(h)
        for i in reversed(range(n - 1)):
            h = nn.ConvTranspose(c.channels(i), (4, 4), strides=(2, 2), padding="SAME", name=f"up_{i}")(h)
            h = nn.InstanceNorm(name=f"up_norm_{i}")(h)
            if i >= n - 1 - c.dropout_layers:
                h = nn.Dropout(c.dropout, deterministic=not train)(h)
            h = jnp.concatenate([nn.relu(h), skips[i]], axis=-1)
        h = nn.ConvTranspose(1, (4, 4), strides=(2, 2), padding="SAME", name="out")(h)
        return (jnp.tanh(h[..., 0]) + 1.0) / 2.0


class Discriminator(nn.Module):
    config: GanConfig

    @nn.compact
    def __call__(self, real, sim):
        c = self.config
        h = jnp.stack([real, sim], axis=-1) * 2.0 - 1.0
        for i in range(c.discriminator_blocks):
            stride = 2 if i < c.discriminator_blocks - 1 else 1
            h = nn.Conv(c.channels(i), (4, 4), strides=(stride, stride), padding=_PAD1, name=f"block_{i}")(h)
            if i > 0:
                h = nn.InstanceNorm(name=f"norm_{i}")(h)
            h = nn.leaky_relu(h, 0.2)
        return nn.Conv(1, (4, 4), padding=_PAD1, name="score")(h)[..., 0]


@flax.struct.dataclass
class GanState:
    generator_params: Any
    discriminator_params: Any
    generator_opt: Any
    discriminator_opt: Any
    step: jax.Array
    config: GanConfig = flax.struct.field(pytree_node=False)


def _optimizer(config: GanConfig):
    return optax.adam(config.learning_rate, b1=config.beta1, b2=config.beta2)


def init(config: GanConfig, key: jax.Array) -> GanState:
    kg, kd = jax.random.split(key)
    dummy = jnp.zeros((1, config.image_size, config.image_size))
    gp = jax.jit(Generator(config).init)(kg, dummy)
    dp = jax.jit(Discriminator(config).init)(kd, dummy, dummy)
    opt = _optimizer(config)
    return GanState(gp, dp, opt.init(gp), opt.init(dp), jnp.zeros((), jnp.int32), config)


def _lsgan(scores, target: float):
    return jnp.mean((scores - target) ** 2)


@jax.jit
def train_step(state: GanState, real: jax.Array, sim: jax.Array, key: jax.Array):
    """One update of the discriminator, then of the generator, on a batch of (B, H, W) image pairs."""
    c = state.config
    gen, disc, opt = Generator(c), Discriminator(c), _optimizer(c)
    fake = gen.apply(state.generator_params, real, train=True, rngs={"dropout": key})

    def d_loss(dp):
        return 0.5 * (_lsgan(disc.apply(dp, real, sim), 1.0)
                      + _lsgan(disc.apply(dp, real, jax.lax.stop_gradient(fake)), 0.0))

    loss_d, grads = jax.value_and_grad(d_loss)(state.discriminator_params)
    updates, d_opt = opt.update(grads, state.discriminator_opt, state.discriminator_params)
    dp = optax.apply_updates(state.discriminator_params, updates)

    def g_loss(gp):
        out = gen.apply(gp, real, train=True, rngs={"dropout": key})
        adversarial = _lsgan(disc.apply(dp, real, out), 1.0)
        l1 = jnp.mean(jnp.abs(out - sim))
        return adversarial + c.l1_weight * l1, (adversarial, l1)

    (loss_g, (adv, l1)), grads = jax.value_and_grad(g_loss, has_aux=True)(state.generator_params)
    updates, g_opt = opt.update(grads, state.generator_opt, state.generator_params)
    gp = optax.apply_updates(state.generator_params, updates)
    state = state.replace(generator_params=gp, discriminator_params=dp, generator_opt=g_opt,
                          discriminator_opt=d_opt, step=state.step + 1)
    return state, dict(discriminator=loss_d, generator=loss_g, adversarial=adv, l1=l1)


@functools.partial(jax.jit, static_argnums=1)
def translate(generator_params, config: GanConfig, real: jax.Array) -> jax.Array:
    """(B, H, W) real images in [0, 1] → the sim-like images, deterministically (no dropout)."""
    return Generator(config).apply(generator_params, real, train=False)


def save(path: str | Path, generator_params, config: GanConfig) -> Path:
    """The generator (all that inference needs) and its config; `path` must not exist yet."""
    path = Path(path).absolute()
    if path.exists():
        raise FileExistsError(f"{path} exists; not overwriting it")
    path.mkdir(parents=True)
    arrays = jax.tree_util.tree_map(np.asarray, flax.serialization.to_state_dict(jax.device_get(generator_params)))
    with ocp.PyTreeCheckpointer() as checkpointer:  # an Orbax pytree of numpy arrays, as PPO's checkpoints
        checkpointer.save(path / PARAMS_NAME, arrays)
    (path / CONFIG_NAME).write_text(json.dumps(dataclasses.asdict(config), indent=2))
    return path


def load(path: str | Path) -> tuple[Any, GanConfig]:
    path = Path(path).absolute()
    config = GanConfig(**json.loads((path / CONFIG_NAME).read_text()))
    template = jax.eval_shape(Generator(config).init, jax.random.PRNGKey(0),
                              jnp.zeros((1, config.image_size, config.image_size)))
    with ocp.PyTreeCheckpointer() as checkpointer:
        raw = checkpointer.restore(path / PARAMS_NAME)  # numpy arrays, as saved
    restored = jax.tree_util.tree_map(lambda t, x: np.asarray(x, t.dtype).reshape(t.shape),
                                      flax.serialization.to_state_dict(template), raw)
    return flax.serialization.from_state_dict(template, restored), config
