"""Bi-Touch bimanual tactile manipulation on MuJoCo MJX + JAX."""
import os as _os
import sys as _sys

# XLA's CPU backend (jaxlib 0.10.2) deadlocks executing the batched env step once the batch is large
# enough (bi_gather at 64 envs, bi_push at 256: every thread idle, the result never ready). Its
# concurrency-optimised scheduler is the cause: with it off the same programs run. The flag is
# CPU-only and is read when the backend starts, so setting it here, at import, is early enough unless
# JAX has already started (a notebook that ran jax first): then say so rather than hang later.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"
if _FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = f"{_os.environ.get('XLA_FLAGS', '')} {_FLAG}=false".strip()
    _jax = _sys.modules.get("jax")
    _started = getattr(getattr(getattr(_jax, "_src", None), "xla_bridge", None), "backends_are_initialized", None)
    if _started is not None and _started() and _jax.default_backend() == "cpu":
        import warnings as _warnings

        _warnings.warn(f"JAX started before bitouch_mjx was imported, so {_FLAG}=false is not in effect and "
                       "large CPU batches may hang: import bitouch_mjx first, or set XLA_FLAGS yourself",
                       RuntimeWarning, stacklevel=2)
