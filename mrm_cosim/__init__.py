"""mrm-cosim: FMI co-simulation components for modular robot manipulators with harmonic drives."""

from mrm_cosim._numba_cache import configure as _configure_numba_cache

__version__ = "0.1.0"

# before any kernel module is imported: their cache=True decorators read the folder
_configure_numba_cache()
