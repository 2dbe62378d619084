"""Export a trained policy for the robot: one .npz that bitouch_mjx.deploy.numpy_policy runs with numpy alone.

    python -m bitouch_mjx.export_policy --checkpoint policies/bi_reorient --out bi_reorient.npz

The export is checked before it is reported: the numpy actor and the JAX policy act on the same random
observations, and the largest difference of their actions is printed with the numpy actor's time per action.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from bitouch_mjx.ppo import cli

PROG = "python -m bitouch_mjx.export_policy"
CHECK_OBSERVATIONS = 8
TOLERANCE = 1e-4  # float32 sums in another order; a wrong layer differs by far more


class CheckFailed(Exception):
    """The exported actor does not act as the JAX policy does."""


def build_parser() -> cli.OneLineParser:
    p = cli.OneLineParser(prog=PROG, description="Export a PPO checkpoint's deterministic actor as numpy arrays.")
    p.add_argument("--checkpoint", required=True, type=Path, help="a run's logdir (latest checkpoint) or one checkpoint")
    p.add_argument("--out", required=True, type=Path, help="the .npz to write")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    return p


def random_observations(policy, n: int, seed: int = 0) -> dict:
    """Observations around the training statistics: proprio at mean ± a few std, images in [0, 1]."""
    import numpy as np

    rng = np.random.default_rng(seed)
    z = rng.normal(size=(n, policy.proprio_size)).astype(np.float32)
    mean = policy.params.get("normalizer/mean/proprio", 0.0)
    std = policy.params.get("normalizer/std/proprio", 1.0)
    obs = {"proprio": (mean + 2.0 * std * z).astype(np.float32)}
    if policy.tactile_shape is not None:
        obs["tactile"] = rng.uniform(size=(n, *policy.tactile_shape)).astype(np.float32)
    return obs


def check(policy, ckpt) -> tuple[float, float]:
    """(largest |numpy − JAX| action difference, numpy seconds per single action)."""
    import jax
    import numpy as np

    from bitouch_mjx.ppo import networks

    obs = random_observations(policy, CHECK_OBSERVATIONS)
    jax_policy = ckpt.make_policy(deterministic=True)
    reference = np.asarray(jax_policy(networks.agent_observation(obs), jax.random.PRNGKey(0))[0])
    diff = float(np.max(np.abs(policy(obs) - reference)))
    one = {k: v[0] for k, v in obs.items()}
    policy(one)
    start = time.perf_counter()
    for _ in range(10):
        policy(one)
    return diff, (time.perf_counter() - start) / 10


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.out.suffix != ".npz":
        return cli.fail(PROG, f"--out must end in .npz, not {args.out.name!r}")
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
        if not measured[0] <= TOLERANCE:
            raise CheckFailed(f"the numpy actor differs from the JAX policy by {measured[0]:.3g} (> {TOLERANCE}); "
                              f"{args.out} not written")

    try:
        out, policy = export.export(ckpt, args.out, overwrite=args.force, verify=verify)
    except (FileExistsError, CheckFailed) as e:
        return cli.fail(PROG, str(e))
    except OSError as e:
        return cli.fail(PROG, f"cannot write {args.out}: {e}")
    diff, seconds = measured
    print(f"{out}: {policy.task} at step {policy.config.get('step', 0)}, {out.stat().st_size / 1e6:.2f} MB; "
          f"numpy vs JAX actions differ by at most {diff:.1e}; {seconds * 1e3:.1f} ms per action")
    return 0


if __name__ == "__main__":
    sys.exit(main())
