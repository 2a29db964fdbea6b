"""Suite-wide fixtures: the reference experiment (``tests/refdata.py``) and the built FMUs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from refdata import load_reference

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def reference() -> np.ndarray:
    return load_reference()


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """Every FMU of the project, built once per test session."""
    from mrm_cosim.fmi.build import build_all

    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out

