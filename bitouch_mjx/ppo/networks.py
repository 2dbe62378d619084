"""Actor and asymmetric critic for the tactile tasks, as brax PPO networks (Flax linen).

    tactile (2, H, W) ─ shared-weight CNN per sensor ─ F features each ─┐
    proprio (P,)      ─ MLP ───────────────────────────────────────────┼─ MLP ─ action distribution
    privileged (Q,)   ─ MLP (critic only) ─────────────────────────────┘   (critic: ─ MLP ─ value)

The two sensors go through one encoder (the sensors are the same device, mirrored): the sensor axis is
treated as a batch axis, the features are concatenated afterwards, so the encoder's cost and parameters
do not depend on the number of sensors. Policy and critic each have their own encoder.

Observation normalisation: brax keeps running statistics for every observation key that does not start
with 'pixels/'. The environments call the images TACTILE_KEY ('pixels/tactile', bitouch_mjx/observation.py),
so the images, already in [0, 1], are never normalised, while 'proprio' and 'privileged' may be.
"""
from __future__ import annotations

import functools
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
from brax.training import distribution
from brax.training import networks as brax_networks
from brax.training import types
from brax.training.agents.ppo import networks as ppo_networks
from flax import linen

from bitouch_mjx.observation import PRIVILEGED_KEY, PROPRIO_KEY, TACTILE_KEY

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "swish": linen.swish,
    "relu": linen.relu,
    "elu": linen.elu,
    "tanh": linen.tanh,
    "gelu": linen.gelu,
}

# Defaults of make_ppo_networks' keyword arguments; ppo.config uses this dict as the `network` section.
DEFAULT_NETWORK_CONFIG: dict[str, Any] = dict(
    tactile_encoder="conv",  # 'conv' or 'patch' (conv with kernel = stride as reshape + Dense; fast on CPU)
    tactile_channels=(16, 32, 32),  # conv filters per layer of the per-sensor encoder
    tactile_kernel_sizes=(8, 4, 3),  # square kernel side per layer (pixels)
    tactile_strides=(4, 2, 2),  # 64² → 16² → 8² → 4²; 128² → 32² → 16² → 8²
    tactile_feature_size=64,  # features per sensor after the encoder
    tactile_scale=1.0,  # multiplies the image before the encoder (e.g. 0.1 for indentation in mm)
    proprio_hidden_sizes=(64, 64),
    privileged_hidden_sizes=(64,),
    policy_hidden_sizes=(256, 256),
    value_hidden_sizes=(256, 256),
    activation="swish",
    distribution_type="tanh_normal",  # 'tanh_normal' (actions squashed to [-1, 1]) or 'normal'
    init_noise_std=1.0,  # 'normal' only: initial action std
)


class MLP(linen.Module):
    layer_sizes: Sequence[int]
    activation: Callable[[jax.Array], jax.Array]
    activate_final: bool = True

    @linen.compact
    def __call__(self, x):
        for i, size in enumerate(self.layer_sizes):
            x = linen.Dense(size, kernel_init=jax.nn.initializers.lecun_uniform(), name=f"dense_{i}")(x)
            if self.activate_final or i < len(self.layer_sizes) - 1:
                x = self.activation(x)
        return x


def patchify(x: jax.Array, p: int) -> jax.Array:
    """(..., H, W, C) → (..., ⌈H/p⌉, ⌈W/p⌉, p·p·C): non-overlapping p×p patches (zero-padded edges)."""
    *batch, h, w, c = x.shape
    ph, pw = (-h) % p, (-w) % p
    if ph or pw:
        x = jnp.pad(x, [(0, 0)] * len(batch) + [(0, ph), (0, pw), (0, 0)])
        h, w = h + ph, w + pw
    x = x.reshape(*batch, h // p, p, w // p, p, c)
    x = jnp.swapaxes(x, -4, -3)  # (..., h/p, w/p, p, p, c)
    return x.reshape(*batch, h // p, w // p, p * p * c)


class TactileEncoder(linen.Module):
    """(..., S, H, W) images → (..., S·F) features, one set of weights shared by the S sensors.

    kind 'conv': Conv layers (kernel_sizes, strides, SAME padding). kind 'patch': each layer a Dense over
    non-overlapping patches of side strides[i], i.e. a conv whose kernel equals its stride (kernel_sizes
    unused). On a CPU the patch form trains about 4x faster (XLA's conv backward is slow there); on a GPU
    both are matrix products.
    """

    channels: Sequence[int]
    kernel_sizes: Sequence[int]
    strides: Sequence[int]
    feature_size: int
    scale: float = 1.0
    kind: str = "conv"

    @linen.compact
    def __call__(self, images):
        x = images[..., None] * self.scale  # (..., S, H, W, 1): the sensor axis is a batch axis
        for i, (c, k, s) in enumerate(zip(self.channels, self.kernel_sizes, self.strides)):
            if self.kind == "patch":
                x = linen.relu(linen.Dense(c, name=f"patch_{i}")(patchify(x, s)))
            else:
                x = linen.relu(linen.Conv(c, (k, k), strides=(s, s), padding="SAME", name=f"conv_{i}")(x))
        x = x.reshape(x.shape[:-3] + (-1,))  # (..., S, h·w·c)
        x = linen.relu(linen.Dense(self.feature_size, name="project")(x))
        return x.reshape(x.shape[:-2] + (-1,))  # (..., S·F)


class _Trunk(linen.Module):
    """Encoders of the observation keys this network sees, concatenated, then the hidden MLP."""

    config: Mapping[str, Any]
    use_tactile: bool
    use_privileged: bool
    hidden_sizes: Sequence[int]

    @linen.compact
    def __call__(self, obs):
        cfg = self.config
        act = ACTIVATIONS[cfg["activation"]]
        features = [MLP(tuple(cfg["proprio_hidden_sizes"]), act, name="proprio_mlp")(obs[PROPRIO_KEY])]
        if self.use_tactile:
            features.append(TactileEncoder(
                tuple(cfg["tactile_channels"]), tuple(cfg["tactile_kernel_sizes"]), tuple(cfg["tactile_strides"]),
                int(cfg["tactile_feature_size"]), float(cfg["tactile_scale"]), cfg["tactile_encoder"],
                name="tactile_encoder")(obs[TACTILE_KEY]))
        if self.use_privileged:
            features.append(
                MLP(tuple(cfg["privileged_hidden_sizes"]), act, name="privileged_mlp")(obs[PRIVILEGED_KEY]))
        return MLP(tuple(self.hidden_sizes), act, name="hidden")(jnp.concatenate(features, axis=-1))


class Actor(linen.Module):
    """Policy: proprio + tactile → distribution parameters (brax's layout for the chosen distribution)."""

    config: Mapping[str, Any]
    action_size: int
    use_tactile: bool

    @linen.compact
    def __call__(self, obs):
        h = _Trunk(self.config, self.use_tactile, False, tuple(self.config["policy_hidden_sizes"]), name="trunk")(obs)
        if self.config["distribution_type"] == "tanh_normal":
            return linen.Dense(2 * self.action_size, name="head")(h)  # loc, pre-softplus scale
        mean = linen.Dense(self.action_size, name="head")(h)
        std = self.param("std", lambda _: jnp.full((self.action_size,), float(self.config["init_noise_std"])))
        return mean, jnp.broadcast_to(std, mean.shape)


class Critic(linen.Module):
    """Asymmetric critic: proprio + tactile + privileged → scalar value."""

    config: Mapping[str, Any]
    use_tactile: bool
    use_privileged: bool

    @linen.compact
    def __call__(self, obs):
        h = _Trunk(self.config, self.use_tactile, self.use_privileged,
                   tuple(self.config["value_hidden_sizes"]), name="trunk")(obs)
        return linen.Dense(1, name="head")(h)[..., 0]


def _preprocess(obs, processor_params, preprocess_observations_fn):
    """The vector observations normalised with the running statistics; the images as they are."""
    obs = dict(obs)
    mean = getattr(processor_params, "mean", None)
    for key in (PROPRIO_KEY, PRIVILEGED_KEY):
        if key in obs and isinstance(mean, Mapping) and key in mean:
            obs[key] = preprocess_observations_fn(obs[key], brax_networks.normalizer_select(processor_params, key))
    return obs


def make_ppo_networks(
    observation_size: Mapping[str, Any],
    action_size: int,
    preprocess_observations_fn: types.PreprocessObservationFn = types.identity_observation_preprocessor,
    **network_config: Any,
) -> ppo_networks.PPONetworks:
    """brax network factory: `observation_size` maps obs keys (bitouch_mjx/observation.py) to shapes."""
    unknown = set(network_config) - set(DEFAULT_NETWORK_CONFIG)
    if unknown:
        raise ValueError(f"unknown network config keys: {sorted(unknown)}")
    cfg = {**DEFAULT_NETWORK_CONFIG, **network_config}
    if cfg["tactile_encoder"] not in ("conv", "patch"):
        raise ValueError(f"tactile_encoder must be 'conv' or 'patch', not {cfg['tactile_encoder']!r}")
    if not (len(cfg["tactile_channels"]) == len(cfg["tactile_kernel_sizes"]) == len(cfg["tactile_strides"])):
        raise ValueError("tactile_channels, tactile_kernel_sizes and tactile_strides must have one entry per layer")
    if cfg["activation"] not in ACTIVATIONS:
        raise ValueError(f"unknown activation {cfg['activation']!r}; choose from {sorted(ACTIVATIONS)}")
    sizes = {k: tuple(v) if isinstance(v, (tuple, list)) else (int(v),) for k, v in observation_size.items()}
    use_tactile = TACTILE_KEY in sizes
    use_privileged = PRIVILEGED_KEY in sizes

    if cfg["distribution_type"] == "tanh_normal":
        dist = distribution.NormalTanhDistribution(event_size=action_size)
    elif cfg["distribution_type"] == "normal":
        dist = distribution.NormalDistribution(event_size=action_size)
    else:
        raise ValueError(f"distribution_type must be 'tanh_normal' or 'normal', not {cfg['distribution_type']!r}")

    actor = Actor(cfg, action_size, use_tactile)
    critic = Critic(cfg, use_tactile, use_privileged)
    dummy = {k: jnp.zeros((1,) + tuple(s), jnp.float32) for k, s in sizes.items()}

    def policy_apply(processor_params, policy_params, obs):
        # The actor never sees 'privileged': dropped before normalising, so a policy also runs on an env
        # whose privileged vector differs from its training's (e.g. evaluated with randomisation on).
        obs = {k: v for k, v in obs.items() if k != PRIVILEGED_KEY}
        return actor.apply(policy_params, _preprocess(obs, processor_params, preprocess_observations_fn))

    def value_apply(processor_params, value_params, obs):
        return critic.apply(value_params, _preprocess(obs, processor_params, preprocess_observations_fn))

    # Initialisation is jitted: run eagerly, each of its hundreds of small ops compiles on its own (~15 s
    # on a 2-core CPU); as one program it takes about a second.
    return ppo_networks.PPONetworks(
        policy_network=brax_networks.FeedForwardNetwork(init=jax.jit(lambda key: actor.init(key, dummy)),
                                                        apply=policy_apply),
        value_network=brax_networks.FeedForwardNetwork(init=jax.jit(lambda key: critic.init(key, dummy)),
                                                       apply=value_apply),
        parametric_action_distribution=dist,
    )


def network_factory(**network_config: Any):
    """`make_ppo_networks` with the given config bound, in the form brax's ppo.train expects."""
    unknown = set(network_config) - set(DEFAULT_NETWORK_CONFIG)
    if unknown:
        raise ValueError(f"unknown network config keys: {sorted(unknown)}")
    return functools.partial(make_ppo_networks, **network_config)


def normalised_network_config(network_config: Mapping[str, Any] | None) -> dict[str, Any]:
    """Defaults filled in, sequences as tuples: the form saved with a checkpoint and compared on resume."""
    cfg = {**DEFAULT_NETWORK_CONFIG, **dict(network_config or {})}
    return {k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in cfg.items()}
