"""Harmonic-drive arm plant: compliance (MODEL.md 2), friction (3), dynamics (4), sensors (5),
and the effects library."""

from mrm_cosim.plant.model import DivergenceError, Plant, initial_state, simulate_open_loop

__all__ = ["DivergenceError", "Plant", "initial_state", "simulate_open_loop"]
