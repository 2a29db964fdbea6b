"""Figures of the paper (mrm_cosim.results): files written, column mapping, missing columns."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from mrm_cosim.estimator import estimate
from mrm_cosim.results import (
    FIGURES,
    load_results_csv,
    lowpass_offline,
    map_columns,
    paper_figures,
)

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run():
    from mrm_cosim.monolithic import run_closed_loop

    return run_closed_loop(2.0)


def _cosim_columns(res):
    """The in-process record renamed as a co-simulation results.csv names it."""
    out = {"time": res["time"]}
    for i in (1, 2):
        out[f"plant.q_{i}"] = res[f"q_{i}"]
        out[f"plant.tau_f_{i}"] = res[f"tau_f_{i}"]
        out[f"trajectory.q_d_{i}"] = res[f"q_d_{i}"]
        out[f"estimator_{i}.tau_hat"] = res[f"tau_hat_{i}"]
        out[f"estimator_{i}.tau_meas"] = res[f"tau_meas_{i}"]
    return out


def _assert_pngs(files, out_dir, prefix=""):
    assert len(files) == 8
    assert [f.name for f in files] == [f"{prefix}{stem}.png" for *_, stem in FIGURES]
    for f in files:
        assert f.parent == out_dir
        data = f.read_bytes()
        assert len(data) > 5000 and data[:8] == PNG


def test_paper_figures_from_run(run, tmp_path):
    files = paper_figures(run, tmp_path)
    _assert_pngs(files, tmp_path)


def test_paper_figures_from_cosim_csv(run, tmp_path):
    cols = _cosim_columns(run)
    path = tmp_path / "results.csv"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(list(cols))
        for row in zip(*(c.tolist() for c in cols.values()), strict=True):
            w.writerow([repr(v) for v in row])
    back = load_results_csv(path)
    assert list(back) == list(cols)  # dotted names kept verbatim
    for k, v in cols.items():
        np.testing.assert_array_equal(back[k], v)
    out = tmp_path / "figs"
    files = paper_figures(back, out, prefix="cosim_")
    _assert_pngs(files, out, "cosim_")


def test_column_mapping_both_schemes(run):
    a = map_columns(run)
    b = map_columns(_cosim_columns(run))
    for c in ("time", "q_1", "q_d_2", "tau_f_1", "tau_hat_2", "tau_meas_1"):
        np.testing.assert_array_equal(a[c], b[c])
    # encoders are mapped under both schemes too
    c = map_columns({"time": [0.0, 1e-3], "plant.theta_meas_1": [1, 2], "plant.q_meas_1": [3, 4]})
    assert set(c) == {"time", "theta_meas_1", "q_meas_1"}


def test_missing_column_is_named(run, tmp_path):
    cols = _cosim_columns(run)
    del cols["plant.tau_f_2"]
    with pytest.raises(ValueError, match=r"tau_f_2 .*'plant\.tau_f_2'"):
        paper_figures(cols, tmp_path)
    with pytest.raises(ValueError, match=r"no column for q_d_1"):
        map_columns({"time": [0.0]}, required=["q_d_1"])
    # tau_meas: neither recorded nor computable from the encoders
    del cols["estimator_1.tau_meas"]
    cols["plant.tau_f_2"] = run["tau_f_2"]
    with pytest.raises(ValueError, match=r"tau_meas_1 .*theta_meas_1"):
        paper_figures(cols, tmp_path)
    assert not list(tmp_path.glob("*.png"))


def test_tau_meas_derived_from_encoders(run, tmp_path):
    cols = _cosim_columns(run)
    del cols["estimator_1.tau_meas"], cols["estimator_2.tau_meas"]
    for i in (1, 2):
        cols[f"plant.theta_meas_{i}"] = run[f"theta_meas_{i}"]
        cols[f"plant.q_meas_{i}"] = run[f"q_meas_{i}"]
    files = paper_figures(cols, tmp_path)
    assert len(files) == 8


def test_lowpass_offline_is_method_1(run):
    lp = lowpass_offline(run["tau_meas_1"])
    ref = estimate(1, run["theta_meas_1"], run["q_meas_1"], run["current_1"])[0]
    np.testing.assert_allclose(lp, ref, rtol=0, atol=1e-12)
