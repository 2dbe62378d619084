"""Shared test set-up: a persistent JAX compilation cache outside the repository, so that MJX's slow CPU
compiles are paid once per machine rather than once per run."""
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")

import jax  # noqa: E402

_cache = Path(os.environ.get("BITOUCH_JAX_CACHE", Path.home() / ".cache" / "bitouch_mjx" / "jax"))
_cache.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(_cache))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
