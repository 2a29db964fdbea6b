"""compare(): window fit, residual statistics, failure windows and regimes (the full report:
test_report.py).

Figures measured on 20 s synthetic runs (seeds 1-8, nominal): fit of theta_meas/q_meas
99.7-99.97 %, no regime flagged in 8 of 8 seeds (largest RMS ratio 1.37), 0-7 failure windows.
With effects: coulomb_viscous x2 fit 86 % / 46 % (joints 1 / 2); payload 91-95 % / 75-85 %;
cogging flags the motor-angle periodicity at harmonic 6 (ratio 25-31); friction_drift flags the
drift (change 13-25 noise levels over the file).
"""

from __future__ import annotations

import json

import pytest

from mrm_cosim.diagnosis.compare import compare
from mrm_cosim.diagnosis.synth import synthesize

pytestmark = pytest.mark.slow

SIGNALS = ("theta_meas_1", "theta_meas_2", "q_meas_1", "q_meas_2")


@pytest.fixture(scope="module")
def nominal():
    return synthesize([], seed=1, duration=20)


@pytest.fixture(scope="module")
def nominal_result(nominal):
    return compare(nominal)


def _fits(res):
    return [res["window_fit"]["signals"][k]["fit_percent"] for k in SIGNALS]


def _flagged(res, joint=None):
    return {g["regime"] for g in res["flagged"] if joint is None or g["joint"] == joint}


def test_nominal_fit_high_and_nothing_flagged(nominal_result):
    res = nominal_result
    json.dumps(res)  # JSON-ready
    assert min(_fits(res)) > 99.5
    assert res["window_fit"]["n_diverged"] == 0
    assert res["flagged"] == []
    for st in res["equation_error"]["per_channel"].values():
        assert 0.7 < st["rms_noise_units"] < 1.4
        assert st["whiteness"]["fraction_outside"] <= 0.25
    assert res["failures"]["fraction_of_time"] < 0.05
    assert res["elapsed_s"] > 0.0  # reported; its speed target lives in the benchmarks


def test_second_nominal_seed_nothing_flagged():
    res = compare(synthesize([], seed=2, duration=20))
    assert min(_fits(res)) > 99.5
    assert res["flagged"] == []


def test_coulomb_viscous_fit_drops(nominal_result):
    res = compare(synthesize(["coulomb_viscous"], amplitude=2.0, seed=1, duration=20))
    assert max(_fits(res)) < 95.0
    for c in ("motor_1", "motor_2"):
        st = res["equation_error"]["per_channel"][c]
        assert st["rms_noise_units"] > 10
        assert st["whiteness"]["fraction_outside"] > 0.5
    assert res["failures"]["fraction_of_time"] > 0.5


def test_payload_flags_position_or_torque():
    res = compare(synthesize(["payload"], seed=0, duration=20))
    assert min(_fits(res)) < 95.0
    regimes = _flagged(res)
    assert regimes & {"position_low", "position_mid", "position_high", "high_torque"}
    assert "motor_angle_periodicity" not in regimes
    assert res["equation_error"]["per_channel"]["link_1"]["rms_noise_units"] > 3


def test_cogging_flags_harmonic_6():
    res = compare(synthesize(["cogging"], seed=1, duration=20))
    for j in (1, 2):
        pm = res["regimes"][f"joint_{j}"]["motor_angle_periodicity"]
        assert pm["flagged"]
        assert pm["top_harmonic"] == 6
        assert pm["worst_channel"] == f"motor_{j}"
    assert "drift" not in _flagged(res)


def test_friction_drift_flags_drift():
    res = compare(synthesize(["friction_drift"], seed=1, duration=20))
    for j in (1, 2):
        dr = res["regimes"][f"joint_{j}"]["drift"]
        assert dr["flagged"]
        assert dr["worst_channel"] == f"motor_{j}"
        assert dr["p_value"] < 1e-3
    assert "motor_angle_periodicity" not in _flagged(res)


def test_nominal_drift_and_periodicity_not_flagged(nominal_result):
    for j in (1, 2):
        reg = nominal_result["regimes"][f"joint_{j}"]
        assert not reg["drift"]["flagged"]
        assert not reg["motor_angle_periodicity"]["flagged"]
        assert len(reg["drift"]["channels"][f"motor_{j}"]["block_mean"]) == 10


def test_compare_only_report_says_what_it_lacks(tmp_path, nominal):
    """A compare report (no diagnosis, no improvement) says so, and draws no improvement."""
    from mrm_cosim.diagnosis.compare import analyse
    from mrm_cosim.diagnosis.report import write_report
    from mrm_cosim.diagnosis.verdict import Findings

    f = Findings(source="nominal", fingerprint="-", analysis=analyse(nominal))
    page = write_report(f, tmp_path / "rep", nominal).read_text()
    assert "No diagnosis in this report" in page
    assert "id='improvement'" not in page
    assert page.count("<img ") == 8
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == ["findings.json",
                                                                    "index.html"]


def test_fit_stats_of_no_valid_sample_are_none_without_a_warning():
    # hostile6: compare --arm of a valid but absurd arm (no window the model predicts) printed
    # numpy RuntimeWarnings (std and mean of an empty slice) on stderr
    import warnings

    import numpy as np

    from mrm_cosim.diagnosis.compare import _fit_stats

    empty = np.empty(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        st = _fit_stats(empty, empty, empty)
    assert set(st.values()) == {None} and "nrmse" in st
