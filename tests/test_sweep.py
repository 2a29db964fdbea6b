"""Parameter sweeps (mrm_cosim.sweep, ``mrm-cosim sweep``): specifications, plan, metrics, and
the Dask engine on a LocalCluster of two worker processes over the smoke scenario (0.5 s)."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from mrm_cosim.cli import main
from mrm_cosim.cosim import Results, load_scenario
from mrm_cosim.sweep import TIMING_COLUMNS, SpecError, SweepError, parse_specs, plan, prepare_sweep
from mrm_cosim.sweep import metrics as M
from mrm_cosim.sweep.engine import PlanError, SampleTask, run_sample

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "scenarios" / "smoke.toml"
T_STOP = 0.5  # s of the smoke loop per sample


@pytest.fixture(scope="module")
def smoke(fmu_dir):
    return load_scenario(SMOKE, fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def client():
    """A LocalCluster of 2 worker processes, one thread each, for the whole module."""
    from mrm_cosim.sweep import open_client

    c, cluster = open_client(workers=2)
    yield c
    c.close()
    cluster.close()


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _results(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


# ------------------------------------------------------------------ specifications and plan


def test_bad_specs_are_reported_all_at_once(smoke):
    bad = ["plant.k_f0=uniform(3000,2000)",   # empty range
           "plnt.m_p=list(0)",                # unknown instance
           "plant.k_f00=list(2500)",          # unknown parameter
           "controller_1.k_r=list(0.1,-1)",   # outside [0, inf)
           "plant.m_p=uniform(-0.5,1)",       # outside [0, inf)
           "estimator_1.method=list(9)",      # not an allowed value
           "controller_1.kind=uniform(0,1)",  # an Integer
           "plant.q_1=list(0)",               # an output
           "plant.k_f0=gauss(1,2)",           # unknown distribution
           "nonsense"]
    with pytest.raises(SpecError) as ei:
        parse_specs(bad, smoke)
    p = ei.value.problems
    assert len(p) == len(bad)
    for pat, text in zip(
            ["empty range", "unknown instance 'plnt' \\(did you mean 'plant'\\?\\)",
             "no parameter 'k_f00' \\(did you mean 'k_f0'\\?\\)",
             r"k_r value -1 is outside its allowed range \[0, inf\)",
             r"m_p value -0.5 is outside its allowed range \[0, inf\)",
             r"method value 9 is outside its allowed range one of \{0, 1, 2, 3, 4, 5\}",
             "is an Integer", "is an output, not a parameter", "unknown distribution 'gauss'",
             "is not of the form"], p, strict=True):
        assert __import__("re").search(pat, text), (pat, text)


def test_relative_spec_checks_the_scaled_range(smoke):
    with pytest.raises(SpecError, match=r"k_f0 value -2500 is outside"):
        parse_specs(["plant.k_f0=*uniform(-1,1.3)"], smoke)
    with pytest.raises(SpecError, match="varied by both"):
        parse_specs(["plant.k_f0=list(2000)", "plant.k_f0,plant.c_f=list(1)"], smoke)


def test_the_noise_seed_is_an_fmi_integer(smoke):
    # hostile9a: the seed's range was [0, 2**53) but an FMI 2.0 Integer is an int32: 2**32
    # ran as seed 0, 3e9 failed at initialization
    with pytest.raises(SpecError, match=r"seed value 4.29497e\+09 is outside its allowed "
                                        r"range \[0, 2.14748e\+09\]"):
        parse_specs(["plant.seed=list(4294967296)"], smoke)
    assert parse_specs([f"plant.seed=list({2**31 - 1})"], smoke)


def test_sub_step_counts_are_checked_against_the_plants_cap(smoke):
    # the plants refuse n_sub above N_SUB_MAX; the sweep said so only in failed rows, exit 0
    with pytest.raises(SpecError, match=r"n_sub value 20000 is outside its allowed range "
                                        r"\[1, 10000\]"):
        parse_specs(["plant.n_sub=list(20000)"], smoke)
    assert parse_specs(["plant.n_sub=list(10000)"], smoke)


def test_plan_is_seeded_per_index_and_factorial(smoke):
    specs = parse_specs(["plant.k_f0=*uniform(0.7,1.3)", "plant.seed=randint(0,99)",
                         "controller_1.kind,controller_2.kind=list(0,1)",
                         "plant.m_p=grid(0,1,3)"], smoke)
    a, b = plan(specs, 4, seed=7), plan(specs, 9, seed=7)
    assert len(a) == 4 * 6 and len(b) == 9 * 6
    assert a == b[:len(a)]                       # sample i does not depend on N
    assert plan(specs, 4, seed=8) != a
    for v in b:
        assert 0.7 * 2500 <= v["plant.k_f0"] < 1.3 * 2500
        assert v["controller_1.kind"] == v["controller_2.kind"] in (0, 1)
        assert isinstance(v["plant.seed"], int) and 0 <= v["plant.seed"] <= 99
    # one draw, six combinations: common random numbers, every combination once
    first = b[:6]
    assert len({v["plant.k_f0"] for v in first}) == 1
    assert {(v["controller_1.kind"], v["plant.m_p"]) for v in first} == {
        (k, m) for k in (0, 1) for m in (0.0, 0.5, 1.0)}


def test_latin_hypercube_strata(smoke):
    specs = parse_specs(["plant.k_f0=lhs(2000,3000)", "plant.c_f=lhs(0.2,0.3)"], smoke)
    vals = plan(specs, 10, seed=3)
    for col, lo, hi in (("plant.k_f0", 2000, 3000), ("plant.c_f", 0.2, 0.3)):
        u = (np.array([v[col] for v in vals]) - lo) / (hi - lo)
        assert sorted(np.floor(u * 10).astype(int)) == list(range(10))  # one per stratum
    assert plan(specs, 10, seed=3) == vals


# ------------------------------------------------------------------ metrics


def test_metrics_of_a_known_run(smoke):
    from mrm_cosim.controller import ControllerParams, ultimate_bound
    from mrm_cosim.cosim.scenario import check_wiring

    loops = M.find_loop(smoke, check_wiring(smoke))
    assert [(lp.j, lp.controller, lp.estimator, lp.q_d) for lp in loops] == [
        (1, "controller_1", "estimator_1", ("trajectory", "q_d_1")),
        (2, "controller_2", "estimator_2", ("trajectory", "q_d_2"))]
    t = np.arange(0, 1.0001, 1e-3)
    late = t >= 0.5
    cols = {}
    for j in (1, 2):
        cols[f"plant.q_{j}"] = np.sin(t) + np.where(late, 2e-4 * j, 0.1)  # big before settle
        cols[f"trajectory.q_d_{j}"] = np.sin(t)
        cols[f"plant.tau_f_{j}"] = np.zeros_like(t)
        cols[f"estimator_{j}.tau_hat"] = np.where(np.arange(len(t)) % 2, 0.1, -0.1)
        cols[f"controller_{j}.r"] = np.where(late, 0.01 * np.cos(t), 5.0)
        cols[f"controller_{j}.tau_cmd"] = np.where(t < 0.1, 0.12, 0.0)  # tau_max = 0.12
    res = Results(t, cols)
    m = M.compute(res, smoke, loops, settle=0.5)
    for j in (1, 2):
        assert m[f"e_max_{j}"] == pytest.approx(2e-4 * j, rel=1e-9)
        assert m[f"e_rms_{j}"] == pytest.approx(2e-4 * j, rel=1e-9)
        assert m[f"tau_err_rms_{j}"] == pytest.approx(0.1, rel=1e-9)
        assert m[f"r_peak_{j}"] == pytest.approx(0.01 * math.cos(0.5), rel=1e-9)
        bound = ultimate_bound(ControllerParams(joint=j))
        assert m[f"r_bound_{j}"] == pytest.approx(bound, rel=1e-12)
        assert m[f"r_ratio_{j}"] == pytest.approx(m[f"r_peak_{j}"] / bound, rel=1e-12)
        assert m[f"sat_time_{j}"] == pytest.approx(0.1, abs=1.5e-3)


def test_planned_values_get_every_check_the_fmus_make(smoke, fmu_dir, tmp_path):
    # a filter above the Nyquist frequency of its sample period: each value is inside the
    # field's own range, the pair is not; the FMU refused it at start, in a failed row, exit 0
    out = tmp_path / "sw"
    kw = dict(out=out, stop_time=T_STOP, fmu_dir=fmu_dir)
    with pytest.raises(PlanError, match=r"^1 of the 2 planned samples would be refused by "
                                        r"their FMUs: \(1\) sample 1: "
                                        r"components.controller_1.parameters: parameter "
                                        r"f_tau_lp = 900.0 Hz is outside its allowed range "
                                        r"\(0, 500\) Hz \(Nyquist of h\)$"):
        prepare_sweep(SMOKE, ["controller_1.f_tau_lp=list(3,900)"], **kw)
    with pytest.raises(SpecError, match=r"f_min = 20.0 and f_max = 20.0: f_min must be below"):
        prepare_sweep(SMOKE, ["estimator_1.f_min=list(1,20)", "estimator_1.f_max=list(20)"],
                      **kw)
    with pytest.raises(SpecError, match=r"sample 0: component controller_2 steps 0.001 s "
                                        r"\(1 x 0.001 s\), not a whole multiple of its sample "
                                        r"period h = 0.0007 s"):
        prepare_sweep(SMOKE, ["controller_2.h=list(0.0007)"], **kw)
    with pytest.raises(SpecError, match=r"sample 0: component controller_1 steps 0.001 s "
                                        r"\(1 x 0.001 s\), 1e\+06 periods of its h = 1e-09 s; "
                                        r"at most 100000 are allowed in one step"):
        prepare_sweep(SMOKE, ["controller_1.h=list(1e-9)"], **kw)
    # random draws: every sample is checked; five are named, then how many more fail
    with pytest.raises(PlanError) as ei:
        prepare_sweep(SMOKE, ["controller_1.f_v=uniform(100,600)"], samples=40, seed=0, **kw)
    p = ei.value.problems
    n_bad = sum(v["controller_1.f_v"] >= 500 for v in plan(
        parse_specs(["controller_1.f_v=uniform(100,600)"], smoke), 40, 0))
    assert n_bad > 5 and len(p) == 6 and all("(Nyquist of h)" in m for m in p[:5])
    assert p[5] == f"... and {n_bad - 5} more samples fail"
    assert str(ei.value).startswith(f"{n_bad} of the 40 planned samples would be refused")
    assert not out.exists()
    # a normal draw is unbounded: checked at its mean, a draw beyond fails its own row
    assert len(prepare_sweep(SMOKE, ["controller_1.f_v=normal(400,200)"], samples=3,
                             **kw).values) == 3
    with pytest.raises(PlanError, match=r"sample 0 \(normal draws at their mean\): .*f_v = "
                                        r"600.0 Hz is outside"):
        prepare_sweep(SMOKE, ["controller_1.f_v=normal(600,10)"], samples=3, **kw)
    # a sample period drawn from a normal divides the step with probability 0
    with pytest.raises(SpecError, match=r"controller_1.h is a sample period, which must divide "
                                        r"the communication step; vary it with list or grid"):
        prepare_sweep(SMOKE, ["controller_1.h=normal(0.001,1e-7)"], samples=3, **kw)
    # hostile9a: a range wider than the largest float drew inf and nan (or overflowed numpy)
    for kind in ("uniform(-1.7e308,1.7e308)", "grid(-1.7e308,1.7e308,3)"):
        with pytest.raises(SpecError, match=r"is wider than the largest float"):
            prepare_sweep(SMOKE, [f"trajectory.phase_1_1={kind}"], samples=2, **kw)
    assert not out.exists()
    # the cheap checks of --out come first
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x").write_text("mine")
    with pytest.raises(SweepError, match="is not a sweep folder"):
        prepare_sweep(SMOKE, ["controller_1.f_v=list(900)"], out=busy, fmu_dir=fmu_dir)


def test_a_drawn_value_outside_its_range_is_a_failed_row(smoke):
    from mrm_cosim.sweep.engine import _sha256

    fmus = {n: _sha256(c.fmu) for n, c in smoke.components.items()}
    blobs = {s: (Path(c.fmu).name, Path(c.fmu).read_bytes())
             for s, c in zip(fmus.values(), smoke.components.values(), strict=True)}
    row = run_sample(SampleTask(3, {"plant.m_p": -0.1}, smoke, fmus, 0.25, T_STOP), blobs)
    assert row["status"] == "failed" and row["index"] == 3
    assert "plant: parameter m_p = -0.1 is outside its allowed range [0, inf)" in row["error"]
    assert math.isnan(row["wall_time"])  # refused before any step
    # inside its own range, beyond the Nyquist frequency: the checks between fields
    row = run_sample(SampleTask(4, {"controller_1.f_v": 612.0}, smoke, fmus, 0.25, T_STOP),
                     blobs)
    assert row["status"] == "failed" and math.isnan(row["wall_time"])
    assert row["error"] == ("components.controller_1.parameters: parameter f_v = 612.0 Hz is "
                            "outside its allowed range (0, 500) Hz (Nyquist of h)")


# ------------------------------------------------------------------ command line


def test_cli_refuses_bad_vary_before_any_worker(fmu_dir, tmp_path, capsys, monkeypatch):
    import mrm_cosim.sweep.engine as eng

    def no_cluster(*a, **k):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(eng, "open_client", no_cluster)
    out = tmp_path / "sw"
    rc = main(["sweep", str(SMOKE), "--fmu-dir", str(fmu_dir), "--out", str(out),
               "--vary", "plant.k_f0=uniform(3000,2000)", "--vary", "plant.zz=list(1)",
               "--vary", "plant.m_p=list(-1)", "--samples", "2"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("mrm-cosim: error: 3 bad --vary")
    assert "empty range" in err and "no parameter 'zz'" in err and "m_p value -1" in err
    assert not out.exists()
    rc = main(["sweep", str(SMOKE), "--fmu-dir", str(fmu_dir), "--out", str(out),
               "--vary", "controller_1.kind=list(0,1)", "--samples", "3"])
    assert rc == 2 and "no random specification" in capsys.readouterr().err


# ------------------------------------------------------------------ the engine


# k_f0 = 1e24 N.m/rad passes every parameter check (its range is (0, inf)) but is beyond the
# sub-step cap's stability: the plant diverges at t = 0.175 s, a failed row found only by running
VARY = ["plant.k_w0=*uniform(0.7,1.3)", "plant.seed=randint(0,1000)",
        "plant.k_f0=list(2500,1e24)"]


def _sweep(out, fmu_dir, samples=3, **kw):
    return prepare_sweep(SMOKE, VARY, out=out, samples=samples, seed=11, stop_time=T_STOP,
                         fmu_dir=fmu_dir, **kw)


@pytest.fixture(scope="module")
def reference(client, fmu_dir, tmp_path_factory):
    """The sweep on both workers, with the runs kept: (out, rows)."""
    out = tmp_path_factory.mktemp("sweep") / "two"
    res = _sweep(out, fmu_dir, keep_runs=True).run(client=client)
    return out, res


def test_sweep_rows_failures_runs_and_plots(reference):
    out, res = reference
    rows = _rows(out / "summary.csv")
    assert [int(r["sample"]) for r in rows] == list(range(6))
    assert len({r["worker"] for r in rows}) == 2          # both workers took samples
    for r in rows:
        if float(r["plant.k_f0"]) == 1e24:
            assert r["status"] == "failed" and "plant state diverged" in r["error"]
            assert r["e_max_1"] == ""
            continue
        assert r["status"] == "ok" and r["error"] == ""
        for j in (1, 2):
            assert 0 < float(r[f"e_rms_{j}"]) <= float(r[f"e_max_{j}"]) < 2e-3
            assert 0 < float(r[f"tau_err_rms_{j}"]) < 0.5
            assert float(r[f"r_ratio_{j}"]) == pytest.approx(
                float(r[f"r_peak_{j}"]) / float(r[f"r_bound_{j}"]), rel=1e-12)
        assert float(r["wall_time"]) > 0
    assert sum(r["status"] == "ok" for r in rows) == 3 and res.failed == 3
    rec = json.loads((out / "samples" / "000000.json").read_text())  # strict JSON
    assert rec["values"]["plant.seed"] == int(rows[0]["plant.seed"])
    run = _rows(out / "runs" / "000000.csv")
    assert len(run) == int(round(T_STOP / 1e-3)) + 1 and "controller_1.r" in run[0]
    assert {p.name for p in out.glob("*.png")} >= {"distribution.png", "vs_plant.k_w0.png",
                                                   "vs_plant.seed.png"}


def test_same_seed_one_worker_same_metrics(reference, client, fmu_dir, tmp_path):
    out, _ = reference
    one = next(iter(client.scheduler_info()["workers"]))
    res = _sweep(tmp_path / "one", fmu_dir).run(client=client, on_workers=[one], plots=False)
    assert {r["worker"] for r in res.rows} == {one}
    assert _results(_rows(tmp_path / "one" / "summary.csv")) == _results(
        _rows(out / "summary.csv"))


def test_resume_skips_finished_samples(reference, client, fmu_dir, tmp_path):
    out = tmp_path / "res"
    r1 = _sweep(out, fmu_dir, samples=1).run(client=client, plots=False)
    assert (r1.ran, r1.reused) == (2, 0)
    (out / "samples" / "000001.json").unlink()               # as if interrupted there
    r2 = _sweep(out, fmu_dir, samples=3).run(client=client, plots=False)
    assert (r2.ran, r2.reused) == (5, 1)
    r3 = _sweep(out, fmu_dir, samples=3).run(client=client, plots=False)
    assert (r3.ran, r3.reused) == (0, 6)
    assert _results(_rows(out / "summary.csv")) == _results(_rows(reference[0] / "summary.csv"))
    with pytest.raises(SweepError, match="holds another sweep \\(differs in: seed\\)"):
        prepare_sweep(SMOKE, VARY, out=out, samples=3, seed=12, stop_time=T_STOP,
                      fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A fleet's folder: a nominal log, one with strong Coulomb/viscous friction, a file that
    is no measurement file, and one that is not a .csv (ignored)."""
    from mrm_cosim.diagnosis.synth import synthesize, write_measurements

    d = tmp_path_factory.mktemp("logs")
    write_measurements(d / "robot_a.csv", synthesize([], seed=1, duration=3.0))
    write_measurements(d / "robot_b.csv.gz",
                       synthesize(["coulomb_viscous"], amplitude=2.0, seed=2, duration=3.0))
    (d / "robot_c.csv").write_text("time,q_meas_1\n0,0\n")       # not a measurement file
    (d / "notes.txt").write_text("ignored")
    (d / "model.toml").write_text("[arm]\nm_p = 0.1\n")  # a model file (not a .csv: ignored)
    (d / "models").mkdir()  # an improve fleet's earlier output, then used as a model
    (d / "models" / "robot_a.toml").write_text("[arm]\n")
    return d


@pytest.mark.slow
def test_fleet_diagnosis_one_table(client, logs, tmp_path):
    from mrm_cosim.sweep.fleet import diagnose_fleet, fleet_files

    with pytest.raises(ValueError, match="no measurement files .* in: nowhere/\\*.csv"):
        fleet_files([str(logs), "nowhere/*.csv"])
    rows = diagnose_fleet([str(logs)], tmp_path / "fleet", client=client)
    table = _rows(tmp_path / "fleet" / "fleet.csv")
    assert [Path(r["file"]).name for r in table] == ["robot_a.csv", "robot_b.csv.gz",
                                                     "robot_c.csv"]
    assert [r["status"] for r in rows] == ["ok", "ok", "failed"]
    assert "missing required columns" in table[2]["error"] and table[2]["missing_effects"] == ""
    assert "coulomb_viscous" in table[1]["missing_effects"].split("+")
    for r in table[:2]:
        assert 0.0 <= float(r["explained_fraction"]) <= 1.0
        assert Path(r["report"]).is_file()
        json.loads((Path(r["report"]).parent / "diagnosis.json").read_text())
    # the same rows as strict JSON, and a page linking each report
    doc = json.loads((tmp_path / "fleet" / "fleet.json").read_text(),
                     parse_constant=lambda c: pytest.fail(f"bare {c} in fleet.json"))
    assert [r["status"] for r in doc["rows"]] == ["ok", "ok", "failed"]
    page = (tmp_path / "fleet" / "index.html").read_text()
    assert page.count('href="reports/') == 2 and "robot_c.csv" in page


@pytest.mark.slow
def test_fleet_improve_fits_each_file_and_saves_its_model(client, logs, tmp_path):
    from mrm_cosim.diagnosis.improve import fit_model, load_model
    from mrm_cosim.diagnosis.inputs import load_case
    from mrm_cosim.sweep.fleet import run_fleet

    with pytest.raises(ValueError, match="unknown effect\\(s\\) frictionn"):
        run_fleet([str(logs)], tmp_path / "x", command="improve", add=["frictionn"],
                  client=client)
    res = run_fleet([str(logs)], tmp_path / "imp", command="improve", add=["coulomb_viscous"],
                    client=client, reports=False)
    assert [r["status"] for r in res.rows] == ["ok", "ok", "failed"]
    b = res.rows[1]
    # the fleet's row is what `improve` of that file alone gives
    data, arm, eff = load_case(b["file"])
    alone = fit_model(data, ["coulomb_viscous"], arm, eff)
    assert b["error_after"] == pytest.approx(alone.error_after, rel=1e-9)
    assert b["reduction"] > 0.9  # strong friction, fitted: most of the error goes
    arm, eff = load_model(b["model"])
    assert eff.fc_delta_1 == pytest.approx(float(b["parameters"].split(";")[0].split("=")[1]),
                                           rel=1e-5)
    assert not (tmp_path / "imp" / "reports").exists()


@pytest.mark.slow
def test_cli_fleet_on_an_existing_scheduler(client, logs, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["diagnose", str(logs / "robot_a.csv"), str(logs / "*.gz"), "--out", str(out),
               "--scheduler", client.scheduler.address, "--json", str(tmp_path / "f.json")])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "2 files, 2 done, 0 failed" in text
    assert [Path(r["file"]).name for r in _rows(out / "fleet.csv")] == ["robot_a.csv",
                                                                       "robot_b.csv.gz"]
    assert json.loads((tmp_path / "f.json").read_text())["command"] == "diagnose"
    # the same file named twice is one task; a fleet in which no file works exits 1
    rc = main(["diagnose", str(logs / "robot_c.csv"), str(logs / "." / "robot_c.csv"),
               "--out", str(out), "--scheduler", client.scheduler.address])
    text = capsys.readouterr()
    assert rc == 1 and "1 files, 0 done, 1 failed" in text.out, text
    assert "no file could be diagnosed" in text.err


@pytest.mark.slow
def test_cli_fleet_without_a_scheduler_is_refused_and_writes_nothing(logs, tmp_path, capsys):
    rc = main(["diagnose", str(logs), "--out", str(tmp_path / "F"), "--scheduler",
               "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert rc == 2 and "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in err, err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "F").exists()


@pytest.mark.parametrize("argv, message", [
    (["diagnose", "{logs}", "--report", "r"], "--report is for one file"),
    (["improve", "{logs}", "--add", "stribeck", "--save-model", "m.toml"],
     "--save-model is for one file"),
    (["diagnose", "{logs}/none*.csv"], "no measurement files"),
    (["diagnose", "{logs}", "--workers", "0"], "--workers 0 must be >= 1"),
    (["diagnose", "{logs}", "--scheduler", "nowhere"], "is not an address"),
    (["diagnose", "{logs}", "--out", "{logs}/robot_a.csv"], "is a file, expected a folder"),
    (["diagnose", "{logs}", "--model", "{logs}/notes.txt"], "model file .*notes.txt"),
    # outputs that would overwrite an input or the fleet's own files
    (["diagnose", "{logs}", "--out", "F", "--json", "F/fleet.csv"],
     "--json F/fleet.csv: the fleet writes that file itself"),
    (["diagnose", "{logs}", "--model", "{logs}/model.toml", "--json", "{logs}/model.toml"],
     "--json .*model.toml: is the input file"),
    (["improve", "{logs}", "--add", "stribeck", "--out", "{logs}", "--model",
      "{logs}/models/robot_a.toml"], "models/robot_a.toml: is the input file"),
    (["diagnose", "{logs}/robot_a.csv", "{logs}/./robot_a.csv", "--out", "{logs}/robot_a.csv"],
     "is a file, expected a folder"),
])
def test_cli_fleet_refuses_bad_options_before_any_work(logs, tmp_path, capsys, monkeypatch,
                                                       argv, message):
    import re

    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in logs.iterdir())
    rc = main([a.format(logs=logs) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2 and re.search(message, err), err
    assert len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in logs.iterdir()) == before
    assert list(tmp_path.iterdir()) == []  # no out/fleet, nothing written


@pytest.mark.slow
def test_killed_worker_mid_sweep_every_row_completes(reference, client, fmu_dir, tmp_path):
    pids = client.run(os.getpid)
    killed = []

    def kill_one(n, rec):
        if n == 1:
            addr = next(a for a in pids if a != rec["worker"])  # the one still busy
            os.kill(pids[addr], signal.SIGKILL)
            killed.append(addr)

    res = _sweep(tmp_path / "kill", fmu_dir).run(client=client, on_result=kill_one,
                                                 plots=False)
    assert killed
    rows = _rows(tmp_path / "kill" / "summary.csv")
    assert [r["status"] for r in rows] == [r["status"] for r in _rows(
        reference[0] / "summary.csv")]
    assert _results(rows) == _results(_rows(reference[0] / "summary.csv"))
    assert res.ran == 6


def test_sweep_file_problems_at_once_and_the_shipped_study(fmu_dir, tmp_path):
    from mrm_cosim.sweep.engine import load_sweep_file

    bad = tmp_path / "bad.toml"
    bad.write_text('extra = 1\n[sweep]\nvary = "plant.m_p=list(0)"\nsamples = 2.5\nfoo = 1\n')
    with pytest.raises(SweepError, match=r"unknown top-level key 'extra'.*sweep.vary = "
                                         r"'plant.m_p=list\(0\)' must be a list.*samples = 2.5 "
                                         r"must be a int.*unknown key sweep.foo"):
        load_sweep_file(bad)
    kw = load_sweep_file(REPO / "studies" / "robustness.sweep.toml")
    robust, pd = (prepare_sweep(REPO / "scenarios" / f, out=tmp_path / f, fmu_dir=fmu_dir,
                                **{**kw, "samples": 5})
                  for f in ("robustness.toml", "robustness_pd.toml"))
    assert robust.values == pd.values and len(robust.values) == 5  # the same plants
    assert {c["kind"] for n, c in ((n, c.parameters) for n, c in pd.scenario.components.items())
            if n.startswith("controller")} == {1}
    v = robust.values[0]
    assert v["plant.k_w0"] / 0.5 == pytest.approx(v["plant.k_f0"] / 2500, rel=1e-12)
    assert v["plant.f_s"] / 0.002 == pytest.approx(v["plant.f_c"] / 0.004, rel=1e-12)


def test_cli_sweep_progress_summary_and_resume(client, fmu_dir, tmp_path, capsys, monkeypatch):
    import mrm_cosim.sweep.engine as eng

    class Shared:  # the module's cluster, left open by the command
        def __getattr__(self, name):
            return getattr(client, name)

        def close(self):
            pass

    monkeypatch.setattr(eng, "open_client", lambda scheduler, workers: (Shared(), None))
    out = tmp_path / "cli"
    argv = ["sweep", str(SMOKE), "--fmu-dir", str(fmu_dir), "--out", str(out), "--stop-time",
            str(T_STOP), "--vary", "plant.m_p=uniform(0,0.5)", "--samples", "2", "--seed", "3",
            "--no-plots"]
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "2 samples (1 combinations x 2 draws, seed 3)" in cap.out
    assert "2 samples run, 0 reused" in cap.out and "of 2 runs:" in cap.out
    assert "2/2 samples" in cap.err and "eta" in cap.err
    assert len(_rows(out / "summary.csv")) == 2 and not list(out.glob("*.png"))
    assert main(argv) == 0
    assert "0 samples run, 2 reused" in capsys.readouterr().out


def test_progress_eta_counts_only_this_sessions_samples():
    import io

    from mrm_cosim.sweep import TextProgress

    buf = io.StringIO()
    p = TextProgress(10, stream=buf)
    p(6, 0)                      # 6 reused: no rate yet
    p.t0 -= 4.0                  # 4 s later, 2 samples more: 2 s each, 2 left
    p(8, 1)
    lines = buf.getvalue().splitlines()
    assert "6/10 samples" in lines[0] and "eta      ? s" in lines[0]
    eta = float(lines[-1].split("eta")[1].split()[0])
    assert "8/10 samples (1 failed)" in lines[-1] and eta == pytest.approx(4.0, abs=0.2)
