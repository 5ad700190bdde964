"""hzdjax: JAX-accelerated batch gait synthesis (Hybrid Zero Dynamics) for bipeds.

Importing hzdjax turns on JAX's float64 support (``jax_enable_x64``): the dynamics and the
solver run in float64 by default; pass float32 arrays to run a function in float32.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"


def load_robot(name_or_path):
    """Load a robot by asset name (``"digit"``, ``"fivelink"``) or robot.yaml path."""
    from hzdjax.robot import load_robot as _load

    return _load(name_or_path)


def enable_compilation_cache(path=None) -> None:
    """Persist compiled XLA programs across processes (default: ~/.cache/hzdjax/jax)."""
    import os
    from pathlib import Path

    path = Path(path or os.environ.get("HZDJAX_CACHE", Path.home() / ".cache/hzdjax/jax"))
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def __getattr__(name):
    if name == "GaitLibrary":  # lazily: h5py and the library module load on first use
        from hzdjax.library import GaitLibrary

        return GaitLibrary
    raise AttributeError(f"module 'hzdjax' has no attribute {name!r}")


__all__ = ["GaitLibrary", "__version__", "enable_compilation_cache", "load_robot"]
