"""Shared fixtures: the reference experiment of ../shared/data and the built FMUs."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO.parent / "shared" / "data" / "reference_nominal.csv.gz"


@pytest.fixture(scope="session")
def reference() -> np.ndarray:
    if not REFERENCE.exists():
        pytest.skip(f"reference experiment not found at {REFERENCE}")
    with gzip.open(REFERENCE, "rt") as f:
        return np.genfromtxt(f, delimiter=",", names=True)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """Every FMU of the project, built once per test session."""
    from mrm_cosim.fmi.build import build_all

    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out

