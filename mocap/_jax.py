"""JAX set-up shared by the optimisers: float64, and the persistent compilation cache so a shape compiled
once (per skeleton, per frame bucket) is not compiled again in the next run of the command."""

from __future__ import annotations

import os
from pathlib import Path

_configured = False


def cache_dir() -> Path:
    """``$MOCAP_JAX_CACHE``, else ``$XDG_CACHE_HOME/mocap/jax`` (``~/.cache/mocap/jax``)."""
    env = os.environ.get("MOCAP_JAX_CACHE")
    if env:
        return Path(env)
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "mocap" / "jax"


def configure_jax(x64: bool = True):
    """Import jax with float64 enabled and the persistent compilation cache on; returns the module."""
    global _configured
    import jax

    if not _configured:
        jax.config.update("jax_enable_x64", x64)
        try:
            d = cache_dir()
            d.mkdir(parents=True, exist_ok=True)
            jax.config.update("jax_compilation_cache_dir", str(d))
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        except OSError:  # read-only home: run without the cache
            pass
        _configured = True
    return jax


def bucket(n: int, minimum: int = 64) -> int:
    """Padded batch size for ``n`` items: the next power of two (at least ``minimum``), so that takes of
    different lengths share a handful of compiled shapes."""
    b = minimum
    while b < n:
        b *= 2
    return b
