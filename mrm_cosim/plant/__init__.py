"""Harmonic-drive arm plant: compliance, friction, dynamics, sensors (docs/model.md sections
2-5), and the effects library (section 8)."""

from mrm_cosim.plant.model import DivergenceError, Plant, initial_state, simulate_open_loop

__all__ = ["DivergenceError", "Plant", "initial_state", "simulate_open_loop"]
