"""Export a trained policy for the robot: one .npz that bitouch_mjx.deploy.numpy_policy runs with numpy alone,
or (--format onnx) one .onnx graph of the same actor (deploy.onnx_policy) for onnxruntime and the like.

    python -m bitouch_mjx.export_policy --checkpoint policies/bi_reorient --out bi_reorient.npz
    python -m bitouch_mjx.export_policy --checkpoint policies/bi_reorient --format onnx --out bi_reorient.onnx

The export is checked before it is reported: the exported actor (numpy, or the .onnx file run by
onnxruntime) and the JAX policy act on the same random observations, and the largest difference of their
actions is printed with the exported actor's time per action. ONNX needs the `[onnx]` extra
(pip install 'bitouch_mjx[onnx]': onnx and onnxruntime).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from bitouch_mjx.observation import PROPRIO_KEY, TACTILE_KEY
from bitouch_mjx.ppo import cli

PROG = "python -m bitouch_mjx.export_policy"
CHECK_OBSERVATIONS = 8
TOLERANCE = 1e-4  # float32 sums in another order; a wrong layer differs by far more
TOLERANCE_ONNX = 1e-5  # onnxruntime's float32 kernels stay closer to XLA's than numpy's einsum does
FORMATS = {"numpy": ".npz", "onnx": ".onnx"}


class CheckFailed(Exception):
    """The exported actor does not act as the JAX policy does."""


def build_parser() -> cli.OneLineParser:
    p = cli.OneLineParser(prog=PROG, description="Export a PPO checkpoint's deterministic actor as numpy arrays.")
    p.add_argument("--checkpoint", required=True, type=Path, help="a run's logdir (latest checkpoint) or one checkpoint")
    p.add_argument("--out", required=True, type=Path, help="the file to write (.npz, or .onnx for --format onnx)")
    p.add_argument("--format", default="numpy", help="numpy (the default: deploy.numpy_policy) or onnx")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    return p


def random_observations(policy, n: int, seed: int = 0) -> dict:
    """Observations around the training statistics: proprio at mean ± a few std, images in [0, 1]."""
    import numpy as np

    rng = np.random.default_rng(seed)
    z = rng.normal(size=(n, policy.proprio_size)).astype(np.float32)
    mean = policy.params.get("normalizer/mean/proprio", 0.0)
    std = policy.params.get("normalizer/std/proprio", 1.0)
    obs = {PROPRIO_KEY: (mean + 2.0 * std * z).astype(np.float32)}
    if policy.tactile_shape is not None:
        obs[TACTILE_KEY] = rng.uniform(size=(n, *policy.tactile_shape)).astype(np.float32)
    return obs


def check(policy, ckpt) -> tuple[float, float]:
    """(largest |numpy − JAX| action difference, numpy seconds per single action)."""
    import jax
    import numpy as np

    obs = random_observations(policy, CHECK_OBSERVATIONS)
    jax_policy = ckpt.make_policy(deterministic=True)
    reference = np.asarray(jax_policy(obs, jax.random.PRNGKey(0))[0])
    diff = float(np.max(np.abs(policy(obs) - reference)))
    one = {k: v[0] for k, v in obs.items()}
    policy(one)
    start = time.perf_counter()
    for _ in range(10):
        policy(one)
    return diff, (time.perf_counter() - start) / 10


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.format not in FORMATS:
        return cli.fail(PROG, f"--format must be one of {', '.join(FORMATS)}, not {args.format!r}")
    suffix = FORMATS[args.format]
    if args.out.suffix != suffix:
        return cli.fail(PROG, f"--out must end in {suffix} for --format {args.format}, not {args.out.name!r}")
    if args.format == "onnx":
        import importlib.util

        missing = [m for m in ("onnx", "onnxruntime") if importlib.util.find_spec(m) is None]
        if missing:
            return cli.fail(PROG, f"--format onnx needs {' and '.join(missing)}: pip install 'bitouch_mjx[onnx]'")
    tolerance = TOLERANCE_ONNX if args.format == "onnx" else TOLERANCE
    with cli.quiet_stdout():
        from bitouch_mjx.deploy import export
        from bitouch_mjx.ppo import checkpoint
    try:
        ckpt = checkpoint.load(args.checkpoint)
    except checkpoint.CheckpointError as e:
        return cli.fail(PROG, str(e))
    except (OSError, ValueError) as e:  # e.g. Orbax on a params/ folder with nothing in it
        return cli.fail(PROG, f"cannot read checkpoint {args.checkpoint}: {e}")
    measured: list[float] = []

    def verify(policy):
        measured[:] = check(policy, ckpt)
        if not measured[0] <= tolerance:
            raise CheckFailed(f"the {args.format} actor differs from the JAX policy by {measured[0]:.3g} (> {tolerance}); "
                              f"{args.out} not written")

    write = export.export_onnx if args.format == "onnx" else export.export
    try:
        out, policy = write(ckpt, args.out, overwrite=args.force, verify=verify)
    except (FileExistsError, CheckFailed) as e:
        return cli.fail(PROG, str(e))
    except OSError as e:
        return cli.fail(PROG, f"cannot write {args.out}: {e}")
    diff, seconds = measured
    print(f"{out}: {policy.config['task']} at step {policy.config.get('step', 0)}, {out.stat().st_size / 1e6:.2f} MB; "
          f"{args.format} vs JAX actions differ by at most {diff:.1e}; {seconds * 1e3:.1f} ms per action")
    return 0


if __name__ == "__main__":
    sys.exit(main())
