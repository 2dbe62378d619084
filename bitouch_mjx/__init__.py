"""Bi-Touch bimanual tactile manipulation on MuJoCo MJX + JAX."""
import os as _os

# XLA's CPU backend (jaxlib 0.10.2) deadlocks executing the batched env step once the batch is large
# enough (bi_gather at 64 envs, bi_push at 256: every thread idle, the result never ready). Its
# concurrency-optimised scheduler is the cause: with it off the same programs run. The flag is
# CPU-only and is read when the backend starts, so setting it here, at import, is early enough.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"
if _FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = f"{_os.environ.get('XLA_FLAGS', '')} {_FLAG}=false".strip()
