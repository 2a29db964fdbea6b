"""Measurement files (docs/measurements.md): strict loading, and comparison with the model."""

from mrm_cosim.measurements.io import REQUIRED, MeasurementError, load_measurements

__all__ = ["REQUIRED", "MeasurementError", "load_measurements"]
