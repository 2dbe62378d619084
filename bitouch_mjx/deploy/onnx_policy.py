"""The exported actor as an ONNX graph, for runtimes other than Python and numpy (onnxruntime, TensorRT, ...).

    model = onnx_policy.build(numpy_policy)          # an onnx.ModelProto of the same forward pass
    runtime = onnxruntime.InferenceSession(model.SerializeToString())
    action, = runtime.run(None, {"proprio": p, "pixels/tactile": images})   # (B, A); images (B, S, H, W)

The graph is built node by node from the weights of a NumpyPolicy (deploy.numpy_policy), whose forward pass
mirrors bitouch_mjx.ppo.networks.Actor: the same layers in the same order, XLA's SAME padding for the
convolutions (the lower side gets the smaller half), the patch encoder's zero-padded patches, and the
activations written as numpy_policy writes them (gelu the tanh approximation, as flax's). The batch axis
is free; everything else is fixed by the policy. The run's config is kept in the model's metadata
(`config.json`). Needs the `onnx` package (the `[onnx]` extra); not imported by the rest of deploy.
"""
from __future__ import annotations

import json
import math

import numpy as np

from bitouch_mjx.deploy.numpy_policy import CONFIG_KEY, NumpyPolicy
from bitouch_mjx.observation import PROPRIO_KEY, TACTILE_KEY

OPSET = 17
ACTION = "action"
MEAN, STD = "normalizer/mean/proprio", "normalizer/std/proprio"  # initialisers kept under these names


class _Graph:
    """Nodes and constant initialisers, each under a fresh name."""

    def __init__(self):
        from onnx import helper, numpy_helper

        self.helper, self.numpy_helper = helper, numpy_helper
        self.nodes, self.initializers, self._n = [], [], 0

    def name(self, stem: str) -> str:
        self._n += 1
        return f"{stem}_{self._n}"

    def const(self, value, stem: str = "c", dtype=np.float32, exact_name: str | None = None) -> str:
        name = exact_name or self.name(stem)
        self.initializers.append(self.numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def op(self, kind: str, *inputs: str, **attrs) -> str:
        out = self.name(kind.lower())
        self.nodes.append(self.helper.make_node(kind, list(inputs), [out], **attrs))
        return out


def _activation(g: _Graph, kind: str, x: str) -> str:
    if kind == "relu":
        return g.op("Relu", x)
    if kind == "tanh":
        return g.op("Tanh", x)
    if kind == "elu":
        return g.op("Elu", x, alpha=1.0)
    if kind == "swish":
        return g.op("Mul", x, g.op("Sigmoid", x))
    if kind == "gelu":  # 0.5·x·(1 + tanh(√(2/π)·(x + 0.044715·x³)))
        cube = g.op("Mul", g.op("Mul", x, x), x)
        inner = g.op("Mul", g.op("Add", x, g.op("Mul", cube, g.const(0.044715))), g.const(math.sqrt(2 / math.pi)))
        return g.op("Mul", g.op("Mul", x, g.const(0.5)), g.op("Add", g.op("Tanh", inner), g.const(1.0)))
    raise ValueError(f"no ONNX form for activation {kind!r}")


def _dense(g: _Graph, policy: NumpyPolicy, name: str, x: str) -> str:
    p = policy.params
    return g.op("Add", g.op("MatMul", x, g.const(p[f"{name}/kernel"], "kernel")), g.const(p[f"{name}/bias"], "bias"))


def _mlp(g: _Graph, policy: NumpyPolicy, name: str, sizes, x: str) -> str:
    for i in range(len(sizes)):
        x = _activation(g, policy.network["activation"], _dense(g, policy, f"{name}/dense_{i}", x))
    return x


def _same_pads(size: int, k: int, stride: int) -> tuple[int, int]:
    out = -(-size // stride)
    total = max((out - 1) * stride + k - size, 0)
    return total // 2, total - total // 2


def _encode(g: _Graph, policy: NumpyPolicy, images: str) -> str:
    """(B, S, H, W) → (B, S·F), as NumpyPolicy._encode: one encoder, the sensor axis folded into the batch."""
    net, root, p = policy.network, "policy/trunk/tactile_encoder", policy.params
    s, h, w = policy.tactile_shape
    scale = g.const(float(net["tactile_scale"]))
    if net["tactile_encoder"] == "patch":  # NHWC throughout, as the numpy pass
        x, c = g.op("Mul", g.op("Reshape", images, g.const([-1, h, w, 1], "shape", np.int64)), scale), 1
        for i, stride in enumerate(net["tactile_strides"]):
            q = int(stride)
            ph, pw = (-h) % q, (-w) % q
            x = g.op("Pad", x, g.const([0, 0, 0, 0, 0, ph, pw, 0], "pads", np.int64))
            h, w = h + ph, w + pw
            x = g.op("Reshape", x, g.const([-1, h // q, q, w // q, q, c], "shape", np.int64))
            x = g.op("Transpose", x, perm=[0, 1, 3, 2, 4, 5])
            h, w, c = h // q, w // q, q * q * c
            x = g.op("Reshape", x, g.const([-1, h, w, c], "shape", np.int64))
            x = g.op("Relu", _dense(g, policy, f"{root}/patch_{i}", x))
            c = p[f"{root}/patch_{i}/kernel"].shape[-1]
    else:  # NCHW for ONNX's Conv, back to NHWC before the flatten so the projection's rows match
        x = g.op("Mul", g.op("Reshape", images, g.const([-1, 1, h, w], "shape", np.int64)), scale)
        for i, stride in enumerate(net["tactile_strides"]):
            kernel = p[f"{root}/conv_{i}/kernel"]  # (k, k, C, O)
            k, q = kernel.shape[0], int(stride)
            (top, bottom), (left, right) = _same_pads(h, k, q), _same_pads(w, k, q)
            x = g.op("Conv", x, g.const(kernel.transpose(3, 2, 0, 1), "kernel"), g.const(p[f"{root}/conv_{i}/bias"]),
                     kernel_shape=[k, k], strides=[q, q], pads=[top, left, bottom, right])
            x = g.op("Relu", x)
            h, w, c = -(-h // q), -(-w // q), kernel.shape[-1]
        x = g.op("Transpose", x, perm=[0, 2, 3, 1])
    x = g.op("Reshape", x, g.const([-1, h * w * c], "shape", np.int64))
    x = g.op("Relu", _dense(g, policy, f"{root}/project", x))
    features = p[f"{root}/project/kernel"].shape[-1]
    return g.op("Reshape", x, g.const([-1, s * features], "shape", np.int64))


def build(policy: NumpyPolicy):
    """The deterministic actor of `policy` as an onnx.ModelProto: inputs named as the env's observations,
    'proprio' (B, P) and, for a tactile policy, 'pixels/tactile' (B, S, H, W), float32; output 'action' (B, A)."""
    import onnx
    from onnx import TensorProto, helper

    g, net = _Graph(), policy.network
    inputs = [helper.make_tensor_value_info(PROPRIO_KEY, TensorProto.FLOAT, ["batch", policy.proprio_size])]
    x = PROPRIO_KEY
    if MEAN in policy.params:
        x = g.op("Div", g.op("Sub", x, g.const(policy.params[MEAN], exact_name=MEAN)),
                 g.const(policy.params[STD], exact_name=STD))
    features = [_mlp(g, policy, "policy/trunk/proprio_mlp", net["proprio_hidden_sizes"], x)]
    if policy.tactile_shape is not None:
        inputs.append(helper.make_tensor_value_info(TACTILE_KEY, TensorProto.FLOAT, ["batch", *policy.tactile_shape]))
        features.append(_encode(g, policy, TACTILE_KEY))
    x = g.op("Concat", *features, axis=-1) if len(features) > 1 else features[0]
    out = _dense(g, policy, "policy/head", _mlp(g, policy, "policy/trunk/hidden", net["policy_hidden_sizes"], x))
    a = policy.action_size
    out = g.op("Slice", out, g.const([0], "starts", np.int64), g.const([a], "ends", np.int64),
               g.const([-1], "axes", np.int64))
    if net["distribution_type"] == "tanh_normal":
        out = g.op("Tanh", out)
    g.nodes.append(helper.make_node("Identity", [out], [ACTION]))
    outputs = [helper.make_tensor_value_info(ACTION, TensorProto.FLOAT, ["batch", a])]
    graph = helper.make_graph(g.nodes, f"{policy.task}_actor", inputs, outputs, g.initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="bitouch_mjx")
    model.ir_version = min(model.ir_version, 8)  # readable by onnxruntime releases back to 1.10
    helper.set_model_props(model, {CONFIG_KEY: json.dumps(policy.config, sort_keys=True, default=list)})
    onnx.checker.check_model(model, full_check=True)
    return model


class OnnxPolicy:
    """An exported .onnx actor run by onnxruntime, called like a NumpyPolicy (single or batched); `params`
    holds only the proprio normaliser's mean and std, read from the graph."""

    def __init__(self, model_bytes: bytes):
        import onnx
        import onnxruntime
        from onnx import numpy_helper

        self.session = onnxruntime.InferenceSession(model_bytes, providers=["CPUExecutionProvider"])
        self.inputs = [i.name for i in self.session.get_inputs()]
        meta = self.session.get_modelmeta().custom_metadata_map
        self.config = json.loads(meta[CONFIG_KEY]) if CONFIG_KEY in meta else {}
        graph = onnx.load_from_string(model_bytes).graph
        self.params = {t.name: numpy_helper.to_array(t) for t in graph.initializer if t.name in (MEAN, STD)}
        sizes = {k: tuple(v) for k, v in self.config.get("observation_size", {}).items()}
        self.proprio_size = self.session.get_inputs()[0].shape[-1]
        self.tactile_shape = sizes.get(TACTILE_KEY)
        expected = [PROPRIO_KEY] + ([TACTILE_KEY] if self.tactile_shape is not None else [])
        if self.inputs != expected:
            raise ValueError(f"the ONNX graph's inputs are {self.inputs}, not {expected}: export the policy again "
                             "with python -m bitouch_mjx.export_policy")

    @classmethod
    def load(cls, path) -> "OnnxPolicy":
        with open(path, "rb") as f:
            return cls(f.read())

    @property
    def task(self) -> str:
        return self.config["task"]

    def __call__(self, obs) -> np.ndarray:
        proprio = np.asarray(obs[PROPRIO_KEY], np.float32)
        single = proprio.ndim == 1
        feed = {PROPRIO_KEY: proprio.reshape(-1, proprio.shape[-1])}
        if self.tactile_shape is not None:
            images = np.asarray(obs[TACTILE_KEY], np.float32)
            feed[TACTILE_KEY] = images.reshape(-1, *images.shape[-3:])
        action = self.session.run([ACTION], feed)[0]
        return action[0] if single else action
