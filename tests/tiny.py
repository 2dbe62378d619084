"""PPO settings small enough to compile in seconds on a 2-core CPU, shared by the training tests."""

# The suite is compile-bound (MJX's graphs on a 2-core CPU), so its processes compile with XLA's CPU backend at
# -O0 and without LLVM's expensive passes: on this box that cut a cold bi_lift step's compile ~30 % and a
# test group of GAN, MJX and PPO tests from 302 s to 91 s, and the tests' short rollouts do not run
# measurably slower. Commands outside the tests keep XLA's defaults.
XLA_TEST_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"


def xla_flags(device_count: int = 1) -> str:
    """XLA_FLAGS for a test process: `device_count` host devices, the suite's compile flags."""
    return f"--xla_force_host_platform_device_count={device_count} {XLA_TEST_FLAGS}"

TINY_NET = dict(tactile_channels=(4,), tactile_kernel_sizes=(4,), tactile_strides=(4,), tactile_feature_size=8,
                proprio_hidden_sizes=(16,), privileged_hidden_sizes=(8,), policy_hidden_sizes=(32,),
                value_hidden_sizes=(32,))
# As train.py --set arguments: 8 x 4 trajectories of 8 steps = 256 env steps per update, 2 epochs.
TINY_SETTINGS = [f"network.{k}={','.join(map(str, v)) if isinstance(v, tuple) else v}" for k, v in TINY_NET.items()] + [
    "batch_size=8", "num_minibatches=4", "unroll_length=8", "num_evals=3", "num_updates_per_batch=2"]

# brax logs the training rollouts' episode metrics through a host callback, and JAX does not cache a program
# with one, so such a training step is compiled afresh every run (over a minute for a task's, here). The
# trainings that read none of the 'episode/*' and 'loss/*' scalars it sends run without it; the training
# notebook's test keeps it and checks what it logs.
NO_CALLBACK = "log_training_metrics=false"


def set_args(settings=TINY_SETTINGS) -> list[str]:
    return sum((["--set", s] for s in settings), [])
