"""mrm-cosim: FMI co-simulation components for modular robot manipulators with harmonic drives."""

__version__ = "0.1.0"
