"""Scenarios generated from an arm file (mrm_cosim/cosim/generate.py, `mrm-cosim scenario`):
the reference arm's is scenarios/paper_2dof.toml, a 3-joint one builds, checks and runs, the
N-joint trajectory, the joint-count check of the wiring, and the command's refusals."""

from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mrm_cosim.cli import main
from mrm_cosim.cosim import Master, ScenarioError, fmu_info, load_scenario
from mrm_cosim.cosim.generate import closed_loop, scenario_text, wiring, write_scenario
from mrm_cosim.fmi.build import build_plant_for_arm, build_trajectory_for_arm
from mrm_cosim.params import ParameterError
from mrm_cosim.trajectory import (
    SinusoidTrajectory,
    TrajectoryParams,
    joint_count,
    trajectory_params,
)

REPO = Path(__file__).resolve().parents[1]
ARMS = REPO / "mrm_cosim/data/arms"
PAPER = REPO / "scenarios/paper_2dof.toml"


def _arm_fmus(fmu_dir: Path, arm_file: Path, out: Path) -> Path:
    """The project's FMUs for ``arm_file``: its plant and trajectory built here, the
    per-joint estimator and controller reused from the session's build (they do not depend
    on the arm)."""
    out.mkdir(parents=True, exist_ok=True)
    build_plant_for_arm(arm_file, out)
    build_trajectory_for_arm(arm_file, out)
    for m in ("RarkfEstimator", "DecentralizedController"):
        shutil.copyfile(fmu_dir / f"{m}.fmu", out / f"{m}.fmu")
    return out


@pytest.fixture(scope="module")
def fmus2(fmu_dir, tmp_path_factory) -> Path:
    return _arm_fmus(fmu_dir, ARMS / "reference_2dof.toml", tmp_path_factory.mktemp("arm2"))


@pytest.fixture(scope="module")
def fmus3(fmu_dir, tmp_path_factory) -> Path:
    return _arm_fmus(fmu_dir, ARMS / "example_3joint.toml", tmp_path_factory.mktemp("arm3"))


def _effective(sc, name: str) -> dict[str, float]:
    """A component's parameter values as its FMU will start: its start values, then the
    scenario's."""
    c = sc.components[name]
    info = fmu_info(c.fmu)
    out = {v.name: float(v.start) for v in info.variables.values()
           if v.causality == "parameter" and v.start is not None}
    out.update({k: float(v) for k, v in c.parameters.items()})
    return out


def test_reference_arm_gives_the_paper_scenario(fmus2, fmu_dir, tmp_path):
    gen = load_scenario(write_scenario(ARMS / "reference_2dof.toml", tmp_path / "gen.toml",
                                       fmu_dir=fmus2, algorithm="jacobi"))
    paper = load_scenario(PAPER, fmu_dir=fmu_dir)
    assert sorted(gen.components) == sorted(paper.components)
    for name in paper.components:
        a, b = fmu_info(gen.components[name].fmu), fmu_info(paper.components[name].fmu)
        assert a.model_identifier == b.model_identifier, name
        if a.model_identifier == "MRMPlant":
            # the arm plant's own defaults are the arm file's (tests/test_arm.py: equal to
            # the reference); the scenario gives the same values as the paper's
            assert gen.components[name].parameters == paper.components[name].parameters
        else:
            assert _effective(gen, name) == _effective(paper, name), name
    assert set(gen.connections) == set(paper.connections)
    assert len(gen.connections) == len(paper.connections) == 20
    assert sorted(gen.record) == sorted(paper.record)
    for k in ("step", "start_time", "stop_time", "algorithm", "record_every"):
        assert getattr(gen, k) == getattr(paper, k), k


def test_reference_arm_scenario_runs_as_the_paper_one(fmus2, fmu_dir, tmp_path):
    gen = load_scenario(write_scenario(ARMS / "reference_2dof.toml", tmp_path / "gen.toml",
                                       fmu_dir=fmus2, stop_time=0.3, algorithm="jacobi"))
    paper = load_scenario(PAPER, fmu_dir=fmu_dir)
    a = Master(gen).run()
    b = Master(paper, stop_time=0.3).run()
    assert a.stopped is None and b.stopped is None
    assert len(a.time) == len(b.time) == 301
    for k, v in b.columns.items():
        # the N-joint plant equals the 2-DOF one to 1e-12 (tests/test_chain.py)
        np.testing.assert_allclose(a.columns[k], v, rtol=0, atol=1e-9, err_msg=k)


def test_three_joint_scenario_builds_checks_and_runs(fmus3, tmp_path):
    p = write_scenario(ARMS / "example_3joint.toml", tmp_path / "s3.toml", fmu_dir=fmus3,
                       stop_time=0.2)
    sc = load_scenario(p)
    assert sorted(sc.components) == sorted(
        ["trajectory", "plant"] + [f"{c}_{i}" for c in ("controller", "estimator")
                                   for i in (1, 2, 3)])
    assert len(sc.connections) == 30
    # each joint's controller and estimator take that joint's module (the wrist: gamma 50)
    assert sc.components["controller_3"].parameters["gamma"] == 50.0
    assert sc.components["estimator_3"].parameters["k_f0"] == 600.0
    assert sc.components["estimator_3"].parameters["K_t"] == 0.015
    assert sc.components["controller_1"].parameters["gamma"] == 100.0
    res = Master(sc).run()
    assert res.stopped is None and len(res.time) == 201
    for k, v in res.columns.items():
        assert np.all(np.isfinite(v)), k
    assert np.abs(res.columns["trajectory.q_d_3"]).max() > 0.0
    # the wrist follows its reference within the start-up's error (0.2 s, 5 mrad)
    e3 = res.columns["plant.q_3"] - res.columns["trajectory.q_d_3"]
    assert np.abs(e3).max() < 5e-3


def test_wiring_is_every_consumer_input_once():
    for n in (1, 3, 7):
        conns = wiring(n)
        targets = [(d, i) for _, _, d, i in conns]
        assert len(targets) == len(set(targets)) == 10 * n
        assert ("controller_1", "tau_cmd", "plant", "tau_cmd_1") in conns
        assert (f"estimator_{n}", "tau_hat", f"controller_{n}", "tau_hat") in conns
        assert ("trajectory", f"q_d_ddot_{n}", f"controller_{n}", "q_d_ddot") in conns


def test_generated_text_is_commented_toml(tmp_path):
    text = scenario_text(ARMS / "example_3joint.toml", tmp_path / "s.toml",
                         fmu_dir=tmp_path / "fmus")
    doc = tomllib.loads(text)
    assert doc["components"]["plant"]["fmu"] == "fmus/MRMPlant.fmu"
    assert "# reduction ratio" in text and "module 'wrist'" in text
    assert "mrm-cosim build --arm" in text


def test_plant_of_another_joint_count_is_one_clear_problem(fmu_dir, fmus3, tmp_path):
    p = write_scenario(ARMS / "example_3joint.toml", tmp_path / "s.toml", fmu_dir=fmu_dir,
                       stop_time=0.1)
    with pytest.raises(ScenarioError,
                       match=r"2 problems: \(1\) components.trajectory: TrajectoryGenerator.fmu"
                             r" is built for 2 joints, the wiring uses 3.*\(2\) components."
                             r"plant: MRMPlant.fmu is built for 2 joints, the wiring uses 3"):
        load_scenario(p)
    p = write_scenario(ARMS / "reference_2dof.toml", tmp_path / "s2.toml", fmu_dir=fmus3,
                       stop_time=0.1)
    with pytest.raises(ScenarioError, match=r"1 problem: \(1\) components.plant: MRMPlant.fmu "
                                            r"is built for 3 joints, the wiring uses 2"):
        load_scenario(p)


def test_n_joint_trajectory_is_one_definition():
    assert TrajectoryParams is trajectory_params(2)
    t6 = trajectory_params(6)
    assert len(t6.field_info()) == 6 * 9 + 6 + 1
    assert t6().amp_6_1 == 0.5 and t6().freq_6_1 == 0.5 and t6().amp_6_2 == 0.0
    with pytest.raises(ParameterError, match="freq_5_1"):
        t6(freq_5_1=-1.0).validate()
    with pytest.raises(ParameterError, match="1 to 7 joints, not 8"):
        trajectory_params(8)
    assert joint_count({"amp_5_2": 0.1, "t_ramp": 1.0}) == 5 and joint_count({}) == 2
    tr = SinusoidTrajectory(t6(phase_4_1=0.3))
    assert len(tr(1.5)) == 6 and tr(1.5)[3] != tr(1.5)[2]


def test_module_gains_rule():
    arm = __import__("mrm_cosim.arm", fromlist=["load_arm"]).load_arm(
        ARMS / "example_3joint.toml")
    loop = closed_loop(arm)
    c1, c2, c3 = (next(p for p in loop.parts if p.name == f"controller_{i}") for i in (1, 2, 3))
    # the reference module (the elbow) keeps the reference gains (none written); the
    # shoulder's rotor (I_m gamma = 8e-4 kg.m2) is twice the reference's, the wrist's
    # (5e-5 kg.m2) 1/8 of it, and so are their torque gains
    assert "k_i" not in c2.parameters
    assert c1.parameters["k_i"] == pytest.approx(5.0 * 2, rel=1e-12)
    assert c3.parameters["k_i"] == pytest.approx(5.0 / 8, rel=1e-12)
    assert c3.parameters["adapt_max"] == pytest.approx(0.02 / 8, rel=1e-12)


def _cli(*args: str) -> int:
    return main(["scenario", *args])


def test_cli_writes_a_scenario_that_loads(fmus3, tmp_path, capsys):
    out = tmp_path / "my_scen.toml"
    assert _cli("--arm", str(ARMS / "example_3joint.toml"), "--fmu-dir", str(fmus3), "-o",
                str(out), "--stop-time", "0.1") == 0
    assert "3-joint arm" in capsys.readouterr().out
    assert load_scenario(out).stop_time == 0.1


@pytest.mark.parametrize("case", ["bad_arm", "input", "parent_is_file", "stop_time", "step",
                                  "joint_count", "amplitude"])
def test_cli_refusals_one_line_nothing_written(case, fmu_dir, tmp_path, capsys):
    arm = tmp_path / "arm.toml"
    shutil.copyfile(ARMS / "example_3joint.toml", arm)
    out = tmp_path / "s.toml"
    args = ["--arm", str(arm), "-o", str(out), "--fmu-dir", str(tmp_path / "none")]
    expect = {"bad_arm": "gamma = 0.5 is outside", "input": "is the input file",
              "parent_is_file": "arm.toml", "stop_time": "--stop-time = -1.0",
              "step": "whole multiple of the arm's sample period",
              "joint_count": "MRMPlant.fmu has 2 joints, the arm 3",
              "amplitude": "amp_1_1 = 20.0"}[case]
    if case == "bad_arm":
        arm.write_text(arm.read_text().replace("gamma = 50.0", "gamma = 0.5"))
    elif case == "input":
        args[3] = str(arm)
        out = arm
    elif case == "parent_is_file":
        args[3] = str(arm / "s.toml")
    elif case == "stop_time":
        args += ["--stop-time", "-1"]
    elif case == "step":
        args += ["--step", "0.0015"]
    elif case == "joint_count":
        args[5] = str(fmu_dir)
    else:
        args += ["--amplitude", "20"]
    before = arm.read_text()
    assert _cli(*args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mrm-cosim: error: ") and expect in err, err
    assert arm.read_text() == before
    if case != "input":
        assert not out.exists()
    assert not list(tmp_path.glob("*.part"))


def test_sizing_notes_name_an_undersized_module(tmp_path):
    from mrm_cosim.arm import load_arm
    from mrm_cosim.cosim.generate import load_ratios, sizing_notes

    ref = load_ratios(load_arm(ARMS / "reference_2dof.toml"))
    # the reference shoulder moves 0.183 kg.m2 of links over a 0.04 kg.m2 rotor (docs/model.md)
    assert ref[0] == pytest.approx(4.57, abs=0.01) and ref[1] < ref[0]
    assert sizing_notes(load_arm(ARMS / "reference_2dof.toml")) == []
    assert sizing_notes(load_arm(ARMS / "example_6joint.toml")) == []
    assert sizing_notes(load_arm(ARMS / "example_3joint.toml")) == []
    # the same arm with the reference module at the shoulder: load ratio 9.6
    small = tmp_path / "small_shoulder.toml"
    text = (ARMS / "example_3joint.toml").read_text()
    assert 'module = "shoulder"' in text
    small.write_text(text.replace('module = "shoulder"', 'module = "csf11"', 1))
    notes = sizing_notes(load_arm(small))
    assert len(notes) == 1 and notes[0].startswith("joint 1: moves 9.6 times")


def test_cli_refuses_a_plant_built_for_another_arm(fmus3, fmu_dir, tmp_path, capsys):
    arm = tmp_path / "arm.toml"
    arm.write_text((ARMS / "example_3joint.toml").read_text().replace("m = 0.05", "m = 0.5"))
    assert _cli("--arm", str(arm), "--fmu-dir", str(fmus3), "-o", str(tmp_path / "s.toml")) == 2
    assert "MRMPlant.fmu was built for another arm file" in capsys.readouterr().err
    two = tmp_path / "two.toml"
    two.write_text((ARMS / "reference_2dof.toml").read_text().replace("m = 0.5\n", "m = 0.7\n"))
    assert _cli("--arm", str(two), "--fmu-dir", str(fmu_dir), "-o", str(tmp_path / "s.toml")) == 2
    assert "was built for the 2-DOF reference arm" in capsys.readouterr().err
    assert not (tmp_path / "s.toml").exists()
    # the reference arm file and the 2-DOF plant built without it are the same arm
    assert _cli("--arm", str(ARMS / "reference_2dof.toml"), "--fmu-dir", str(fmu_dir), "-o",
                str(tmp_path / "s.toml")) == 0


def test_any_name_or_path_is_written_as_one_toml_line(tmp_path):
    # hostile6: a newline or DEL in --name, the arm file's name, a module name or --fmu-dir
    # broke the written TOML (a traceback); a name that is not UTF-8 crashed the write
    text = (ARMS / "example_3joint.toml").read_text()
    arm = tmp_path / "we\nird.toml"
    arm.write_text(text.replace('[module.wrist]', '[module."wr\\nist"]')
                   .replace('module = "wrist"', 'module = "wr\\nist"'))
    name = 'a\x7fb\nc"\\'
    doc = tomllib.loads(scenario_text(arm, tmp_path / "o\nut.toml", name=name,
                                      fmu_dir=tmp_path / "x\ny", stop_time=1.0))
    assert doc["name"] == name
    assert doc["components"]["plant"]["fmu"] == "x\ny/MRMPlant.fmu"
    with pytest.raises(ParameterError, match=r"^--name .* is not valid UTF-8"):
        scenario_text(ARMS / "reference_2dof.toml", tmp_path / "s.toml", name="\udcff")
    with pytest.raises(ParameterError, match=r"^--fmu-dir .* is not valid UTF-8"):
        scenario_text(ARMS / "reference_2dof.toml", tmp_path / "s.toml", fmu_dir="\udcff")


@pytest.mark.parametrize("model", ["MRMPlant", "TrajectoryGenerator", "RarkfEstimator",
                                   "DecentralizedController"])
def test_cli_refuses_an_output_onto_one_of_its_fmus(model, tmp_path, capsys):
    # hostile6: -o DIR/MRMPlant.fmu with --fmu-dir DIR overwrote the plant FMU with the text
    fdir = tmp_path / "fmus"
    fdir.mkdir()
    fmu = fdir / f"{model}.fmu"
    fmu.write_bytes(b"not touched")
    assert _cli("--arm", str(ARMS / "reference_2dof.toml"), "--fmu-dir", str(fdir),
                "-o", str(fmu)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"is the input file {fmu}" in err, err
    assert fmu.read_bytes() == b"not touched"


def test_cli_refuses_an_fmu_dir_that_is_a_file(tmp_path, capsys):
    # hostile6: --fmu-dir ARM.toml wrote a scenario naming ARM.toml/MRMPlant.fmu
    out = tmp_path / "s.toml"
    assert _cli("--arm", str(ARMS / "reference_2dof.toml"), "--fmu-dir",
                str(ARMS / "reference_2dof.toml"), "-o", str(out)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--fmu-dir" in err and "is a file, expected" in err, err
    assert not out.exists()


def test_cli_refuses_an_ssp_output_name(tmp_path, capsys):
    # hostile6: -o s.ssp wrote TOML that `run s.ssp` then refused as a damaged zip
    out = tmp_path / "s.ssp"
    assert _cli("--arm", str(ARMS / "reference_2dof.toml"), "-o", str(out)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "writes a TOML scenario" in err, err
    assert not out.exists()


def test_an_arm_plants_parameters_are_checked_before_a_run_or_a_sweep(fmus3, tmp_path):
    # the scenario check knew only the 2-DOF plant's names: k_f0_3 = -1 on a 3-joint plant
    # passed, and the FMU refused it at start (a failed sweep row, exit 0)
    from mrm_cosim.sweep import SpecError, prepare_sweep

    scen = tmp_path / "s3.toml"
    write_scenario(ARMS / "example_3joint.toml", scen, fmu_dir=fmus3, stop_time=0.2)
    bad = tmp_path / "bad.toml"
    bad.write_text(scen.read_text().replace(
        "[components.plant.parameters]\n",
        "[components.plant.parameters]\nk_f0_3 = -1.0\nm_2 = 0.0\n", 1))
    with pytest.raises(ScenarioError, match=r"components.plant.parameters: plant parameters: "
                                            r"2 problems: \[\[joint\]\] 3: k_f0 = -1.0 is "
                                            r"outside its allowed range \(0, inf\); \[\[link\]\] "
                                            r"2: m = 0.0 is outside"):
        load_scenario(bad)
    with pytest.raises(SpecError, match=r"\(1\) sample 1: components.plant.parameters: plant "
                                        r"parameters: 1 problem: \[\[joint\]\] 3: k_f0 = -1.0"):
        prepare_sweep(scen, ["plant.k_f0_3=list(2000,-1)"], out=tmp_path / "sw")
    assert not (tmp_path / "sw").exists()
    assert len(prepare_sweep(scen, ["plant.k_f0_3=*list(0.9,1.1)"],
                             out=tmp_path / "sw").values) == 2


@pytest.mark.parametrize("damage, why", [
    (lambda t: t.replace(b"g = 9.81", b"g = 1" + b"0" * 400), "too large"),
    (lambda t: b"\xff\xfe" + t, "codec can't decode"),
    (lambda t: t + b"\n[[joint]\n", "Expected ']]'"),
])
def test_a_damaged_arm_file_in_a_plant_is_named_not_a_traceback(fmus3, tmp_path, damage, why):
    # hostile9a: a tampered resources/arm.toml gave an OverflowError traceback (or fell back to
    # the 2-DOF checks silently) while the scenario loaded
    import zipfile

    fdir = tmp_path / "fmus"
    shutil.copytree(fmus3, fdir)
    src = fmus3 / "MRMPlant.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(fdir / "MRMPlant.fmu", "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            zout.writestr(item, damage(data) if item.filename == "resources/arm.toml" else data)
    scen = tmp_path / "s3.toml"
    write_scenario(ARMS / "example_3joint.toml", scen, fmu_dir=fdir, stop_time=0.2)
    with pytest.raises(ScenarioError, match=r"components.plant.parameters: MRMPlant.fmu: its "
                                            r"resources/arm.toml cannot be read \(.*"
                                            + __import__("re").escape(why)):
        load_scenario(scen)
