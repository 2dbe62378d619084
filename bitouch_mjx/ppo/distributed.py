"""Training as several processes (one per host, or one per GPU) on JAX's distributed runtime.

    python -m bitouch_mjx.train --coordinator HOST:PORT --num-processes N --process-id I ...
    srun python -m bitouch_mjx.train --distributed ...      # SLURM or Open MPI: JAX reads them from the job

brax's PPO does the rest once the runtime is up: it splits num_envs over every device of every process
(jax.process_count() x local devices) and pmeans the gradients and the normaliser statistics across all of
them, so every process ends with the same parameters. brax calls progress_fn and policy_params_fn after the
first epoch on process 0 alone, so that process alone writes the run directory. docs/distributed.md says how
to launch it.
"""
from __future__ import annotations

import argparse

import jax

from bitouch_mjx.ppo import cli


def add_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("several processes (JAX's distributed runtime; docs/distributed.md)")
    group.add_argument("--coordinator", metavar="HOST:PORT",
                       help="address of process 0, which every process connects to "
                            "(with --num-processes, --process-id)")
    group.add_argument("--num-processes", type=cli.positive_int, help="how many processes train together")
    group.add_argument("--process-id", type=cli.non_negative_int, help="this process's index, 0 to N-1")
    group.add_argument("--distributed", action="store_true",
                       help="take what is not given of the three from the cluster (SLURM, Open MPI), as JAX detects it")


def initialize(args: argparse.Namespace) -> None:
    """Join the processes named by the flags (nothing to do without any); raises cli.UsageError.

    Must run before anything touches a device: JAX fixes the set of devices when its backend starts."""
    given = {"--coordinator": args.coordinator, "--num-processes": args.num_processes,
             "--process-id": args.process_id}
    if not args.distributed:
        if all(v is None for v in given.values()):
            return
        missing = [flag for flag, v in given.items() if v is None]
        if missing:
            raise cli.UsageError(f"{', '.join(missing)} missing: give all of --coordinator, --num-processes and "
                                 "--process-id, or --distributed to take them from the cluster")
    if args.num_processes is not None and args.process_id is not None and args.process_id >= args.num_processes:
        raise cli.UsageError(f"--process-id {args.process_id} must be below --num-processes {args.num_processes}")
    try:
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    except (RuntimeError, ValueError, TypeError) as e:  # no cluster detected, coordinator unreachable, ...
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:300]
        raise cli.UsageError(f"cannot start JAX's distributed runtime: {first}") from None


def is_primary() -> bool:
    """Whether this process writes the run directory and prints the run's progress (process 0 does)."""
    return jax.process_index() == 0


def in_each_process() -> str:
    """' in each of N processes' for a run of several, for the line that says what trains; else ''."""
    return f" in each of {jax.process_count()} processes" if jax.process_count() > 1 else ""
