"""A trained policy in plain numpy, for the robot's PC: no JAX, Flax or brax needed to act.

    policy = NumpyPolicy.load("bi_reorient.npz")          # written by python -m bitouch_mjx.export_policy
    action = policy({"proprio": p, "pixels/tactile": images})   # (A,) in [-1, 1]; or batched, (B, P) / (B, 2, H, W)

The keys are the env's observation keys (bitouch_mjx/observation.py).

The file holds the actor's weights, the running mean and std that normalise 'proprio', and the run's
config (task, env config, network) as JSON. The forward pass mirrors bitouch_mjx.ppo.networks.Actor and
brax's deterministic action (the distribution's mode): the same layers, SAME padding and activations.
The test checks it against the JAX policy. The critic is not exported, since acting needs only the actor.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from bitouch_mjx.observation import PROPRIO_KEY, TACTILE_KEY

CONFIG_KEY = "config.json"
FORMAT = "bitouch_mjx numpy policy v1"


def _gelu(x):  # flax's linen.gelu is jax.nn.gelu with its default approximate=True
    return 0.5 * x * (1.0 + np.tanh(math.sqrt(2.0 / math.pi) * (x + 0.044715 * x ** 3)))


def _relu(x):  # the tactile encoder's activation whatever `activation` says, as in networks.TactileEncoder
    return np.maximum(x, 0.0)


def _sigmoid(x):
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # no overflow warning for large |x|


ACTIVATIONS = {
    "swish": lambda x: x * _sigmoid(x),
    "relu": _relu,
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
    "tanh": np.tanh,
    "gelu": _gelu,
}


def conv2d_same(x: np.ndarray, kernel: np.ndarray, bias: np.ndarray, stride: int) -> np.ndarray:
    """(N, H, W, C) * (k, k, C, O) with stride and XLA's SAME padding (the lower side gets the smaller half)."""
    n, h, w, c = x.shape
    k = kernel.shape[0]
    out_h, out_w = -(-h // stride), -(-w // stride)
    pad_h, pad_w = max((out_h - 1) * stride + k - h, 0), max((out_w - 1) * stride + k - w, 0)
    x = np.pad(x, [(0, 0), (pad_h // 2, pad_h - pad_h // 2), (pad_w // 2, pad_w - pad_w // 2), (0, 0)])
    windows = np.lib.stride_tricks.sliding_window_view(x, (k, k), axis=(1, 2))[:, ::stride, ::stride]
    # windows: (N, out_h, out_w, C, k, k) → contract (k, k, C) with the kernel's first three axes
    return np.einsum("nhwcij,ijco->nhwo", windows, kernel, optimize=True) + bias


def patchify(x: np.ndarray, p: int) -> np.ndarray:
    """(..., H, W, C) → (..., ⌈H/p⌉, ⌈W/p⌉, p·p·C), as networks.patchify (zero-padded edges)."""
    *batch, h, w, c = x.shape
    ph, pw = (-h) % p, (-w) % p
    x = np.pad(x, [(0, 0)] * len(batch) + [(0, ph), (0, pw), (0, 0)])
    h, w = h + ph, w + pw
    x = x.reshape(*batch, h // p, p, w // p, p, c).swapaxes(-4, -3)
    return x.reshape(*batch, h // p, w // p, p * p * c)


class NumpyPolicy:
    """Deterministic actor of an exported checkpoint. `params` maps '/'-joined Flax names to arrays."""

    def __init__(self, params: Mapping[str, np.ndarray], config: Mapping[str, Any]):
        self.params = {k: np.asarray(v, np.float32) for k, v in params.items()}
        self.config = dict(config)
        self.network = dict(config["network"])
        self.action_size = int(config["action_size"])
        sizes = {k: tuple(v) for k, v in config["observation_size"].items()}
        self.proprio_size = sizes[PROPRIO_KEY][-1]
        self.tactile_shape = sizes.get(TACTILE_KEY)
        self._act = ACTIVATIONS[self.network["activation"]]

    @classmethod
    def load(cls, path: str | Path) -> "NumpyPolicy":
        with np.load(Path(path), allow_pickle=False) as data:
            if CONFIG_KEY not in data.files:
                raise ValueError(f"{path} is not an exported policy (no {CONFIG_KEY})")
            config = json.loads(str(data[CONFIG_KEY]))
            params = {k: data[k] for k in data.files if k != CONFIG_KEY}
        if config.get("format") != FORMAT:
            raise ValueError(f"{path}: format {config.get('format')!r}, expected {FORMAT!r}")
        return cls(params, config)

    @property
    def task(self) -> str:
        return self.config["task"]

    def _dense(self, name: str, x: np.ndarray) -> np.ndarray:
        return x @ self.params[f"{name}/kernel"] + self.params[f"{name}/bias"]

    def _mlp(self, name: str, sizes, x: np.ndarray) -> np.ndarray:
        for i in range(len(sizes)):
            x = self._act(self._dense(f"{name}/dense_{i}", x))
        return x

    def _encode(self, images: np.ndarray) -> np.ndarray:
        """(B, S, H, W) → (B, S·F), one encoder for every sensor (the sensor axis is a batch axis)."""
        net, root = self.network, "policy/trunk/tactile_encoder"
        b, s = images.shape[:2]
        x = images.reshape(b * s, *images.shape[2:], 1) * float(net["tactile_scale"])
        for i, stride in enumerate(net["tactile_strides"]):
            if net["tactile_encoder"] == "patch":
                x = _relu(self._dense(f"{root}/patch_{i}", patchify(x, int(stride))))
            else:
                x = _relu(conv2d_same(x, self.params[f"{root}/conv_{i}/kernel"], self.params[f"{root}/conv_{i}/bias"],
                                      int(stride)))
        x = _relu(self._dense(f"{root}/project", x.reshape(b * s, -1)))
        return x.reshape(b, -1)

    def normalise_proprio(self, proprio: np.ndarray) -> np.ndarray:
        mean = self.params.get("normalizer/mean/proprio")
        return proprio if mean is None else (proprio - mean) / self.params["normalizer/std/proprio"]

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Action(s) in [-1, 1] ('tanh_normal'; 'normal' gives the raw mean, which the env clips)."""
        proprio = np.asarray(obs[PROPRIO_KEY], np.float32)
        single = proprio.ndim == 1
        proprio = proprio.reshape(-1, proprio.shape[-1])
        if proprio.shape[-1] != self.proprio_size:
            raise ValueError(f"proprio has {proprio.shape[-1]} entries; this policy takes {self.proprio_size}")
        net = self.network
        features = [self._mlp("policy/trunk/proprio_mlp", net["proprio_hidden_sizes"], self.normalise_proprio(proprio))]
        if self.tactile_shape is not None:
            images = np.asarray(obs[TACTILE_KEY], np.float32)
            images = images.reshape(-1, *images.shape[-3:])
            if images.shape[1:] != self.tactile_shape or len(images) != len(proprio):
                raise ValueError(f"tactile images of shape {images.shape[1:]} for {len(proprio)} observation(s); "
                                 f"this policy takes {self.tactile_shape} each")
            features.append(self._encode(images))
        h = self._mlp("policy/trunk/hidden", net["policy_hidden_sizes"], np.concatenate(features, axis=-1))
        out = self._dense("policy/head", h)
        action = np.tanh(out[:, :self.action_size]) if net["distribution_type"] == "tanh_normal" else out
        return action[0] if single else action
