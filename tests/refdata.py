"""The project's reference experiment: where it lives and how to read it (defined once).

``tests/data/reference_nominal.csv.gz`` holds 20 s of the reference 2-DOF arm at 1 ms, nominal
model, in the measurement format of ``docs/measurements.md``, plus the true signals of the
simulation that made it (``q_i``, ``theta_i``, ``q_dot_i``, ``theta_dot_i``, ``tau_f_i``). It was
made by an implementation of ``docs/model.md`` independent of this one (RK4 with 20 sub-steps per
sample); see ``tests/data/README.md``. Tests and benchmarks import this module.
"""

from __future__ import annotations

import gzip
from functools import cache
from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).resolve().parent / "data" / "reference_nominal.csv.gz"


@cache
def load_reference() -> np.ndarray:
    """The reference experiment as a structured array, one field per column (read once)."""
    with gzip.open(REFERENCE, "rt") as f:
        data = np.genfromtxt(f, delimiter=",", names=True)
    data.flags.writeable = False
    return data
