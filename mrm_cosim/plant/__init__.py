"""Harmonic-drive arm plant: compliance, friction, dynamics, sensors (docs/model.md sections
2-5), and the effects library (section 8).

The names below are imported on first use: ``mrm_cosim.params`` imports the effect
definitions (``plant/effects.py``) and must not pull in the plant, which imports ``params``.
"""

from __future__ import annotations

from typing import Any

__all__ = ["DivergenceError", "Plant", "initial_state", "simulate_open_loop"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from mrm_cosim.plant import model

        return getattr(model, name)
    raise AttributeError(f"module 'mrm_cosim.plant' has no attribute {name!r}")
