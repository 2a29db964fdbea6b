"""The recipes of docs/fmi_tools.md: fmu-manipulation-toolbox's checker and container, fmpy's
container FMU, and what cofmupy does to our Integer variables."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mrm_cosim.cosim import Master, ScenarioError, load_scenario
from mrm_cosim.cosim.hosts import (
    container_description,
    fmpy_container,
    fmutool_container,
    write_container_description,
)
from mrm_cosim.cosim.ssp import system_connector

REPO = Path(__file__).resolve().parents[1]
FMUS = ["MRMPlant", "RarkfEstimator", "DecentralizedController", "TrajectoryGenerator"]
TOL = 1e-9  # of each recorded variable's range (measured: 0.0, see docs/fmi_tools.md)


@pytest.fixture(scope="module")
def smoke(fmu_dir):
    return load_scenario(REPO / "scenarios" / "smoke.toml", fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def ours(smoke):
    return Master(smoke, algorithm="jacobi").run()


def _fmutool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmutool", *args],
                          capture_output=True, text=True, timeout=120)


def _check_compliant(fmu: Path) -> None:
    r = _fmutool("-input", str(fmu), "-check")
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "This FMU seems to be compliant with FMI-2.0." in out, out
    assert "No semantic error against the FMI-2 standard." in out, out


def _cli(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mrm_cosim.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def _equals_master(fmu: Path, sc, ours) -> dict[str, float]:
    """Simulate the container with fmpy at the scenario's step; the largest difference of each
    recorded variable from our Jacobi master, relative to the variable's range. The rows are
    the same communication points 0..n (fmpy's row 0 is read after initialization)."""
    from fmpy import simulate_fmu

    r = simulate_fmu(str(fmu), stop_time=sc.stop_time, step_size=sc.step,
                     output_interval=sc.step)
    worst = {}
    for inst, var in sc.record:
        a = ours[f"{inst}.{var}"]
        b = r[system_connector(inst, var)]
        assert len(b) == len(a), (inst, var, len(a), len(b))
        worst[f"{inst}.{var}"] = float(np.abs(a - b).max() / np.ptp(a))
    return worst


@pytest.mark.parametrize("name", FMUS)
def test_fmutool_checker_reports_fmi2_compliance(name, fmu_dir):
    """fmu-manipulation-toolbox's ``fmutool -check``: the FMI 2.0 schema and its semantic rules
    (causality, variability, initial, start values, the model structure); exit 7 on an error."""
    _check_compliant(fmu_dir / f"{name}.fmu")


def test_fmutool_container_from_the_generated_description_equals_master(smoke, ours,
                                                                        tmp_path):
    """The recipe: the project writes the JSON description and copies the FMUs beside it, the
    user runs ``fmucontainer``; the container FMU equals our master and passes the checker."""
    desc = write_container_description(smoke, tmp_path / "c")
    assert desc == tmp_path / "c" / "smoke.json"
    data = json.loads(desc.read_text())
    assert [o[2] for o in data["output"]] == [system_connector(*r) for r in smoke.record]
    assert ["controller_2.fmu", "joint", "2"] in data["start"]  # an Integer, as an integer
    r = subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmucontainer",
                        "-container", desc.name, "-fmu-directory", str(desc.parent)],
                       capture_output=True, text=True, timeout=300)
    fmu = desc.parent / "smoke.fmu"
    assert r.returncode == 0 and fmu.is_file(), r.stdout + r.stderr
    worst = _equals_master(fmu, smoke, ours)
    assert max(worst.values()) <= TOL, worst
    _check_compliant(fmu)


def test_fmutool_container_of_the_exported_ssp_alone_equals_master(smoke, ours, tmp_path):
    """``fmucontainer -container smoke.ssp:0.001`` on the archive ``export-ssp`` writes: the
    toolbox ignores SSP parameter bindings and reads only System, Component and Connection,
    so this needs the system-level output connectors and the per-instance FMUs that start
    from the scenario's parameters (issue 15.2). It also ignores the OSP step annotation
    (without ``:STEP`` it takes 0.1 s)."""
    from mrm_cosim.cosim.ssp import export_ssp

    export_ssp(smoke, tmp_path / "smoke.ssp")
    r = subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmucontainer",
                        "-container", f"smoke.ssp:{smoke.step!r}", "-fmu-directory",
                        str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and (tmp_path / "smoke.fmu").is_file(), r.stdout + r.stderr
    worst = _equals_master(tmp_path / "smoke.fmu", smoke, ours)
    assert max(worst.values()) <= TOL, worst


def test_fmutool_container_api_builds_the_same_container(smoke, tmp_path):
    """:func:`fmutool_container` (the Python API) builds what the CLI recipe builds: the same
    runtime configuration (``resources/container.txt``) and variables."""
    api = fmutool_container(smoke, tmp_path / "api" / "smoke.fmu")
    desc = write_container_description(smoke, tmp_path / "cli")
    r = subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmucontainer",
                        "-container", desc.name, "-fmu-directory", str(desc.parent)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr

    def parts(p: Path) -> tuple[bytes, list[str]]:
        from xml.etree import ElementTree as ET

        with zipfile.ZipFile(p) as z:
            md = ET.fromstring(z.read("modelDescription.xml"))
            return z.read("resources/container.txt"), [
                v.get("name") for v in md.iter("ScalarVariable")]

    assert parts(api) == parts(desc.parent / "smoke.fmu")


def test_fmpy_container_equals_master(smoke, ours, tmp_path):
    """fmpy's container FMU of the whole system (``fmpy.container_fmu``, with the three
    workarounds of :func:`fmpy_container`): equal to our Jacobi master, and schema- and
    semantically valid for fmu-manipulation-toolbox's checker."""
    fmu = fmpy_container(smoke, tmp_path / "out" / "smoke_fmpy.fmu")
    with zipfile.ZipFile(fmu) as z:
        assert "Container.zip" not in z.namelist()
        conf = json.loads(z.read("resources/container.json"))
    assert {c["variableType"] for c in conf["connections"]} == {"Float64"}
    worst = _equals_master(fmu, smoke, ours)
    assert max(worst.values()) <= TOL, worst
    _check_compliant(fmu)


def test_gauss_seidel_container_from_the_command_line_equals_master(smoke, fmu_dir,
                                                                    tmp_path):
    """``mrm-cosim export-container --tool fmu-manipulation-toolbox --algorithm gauss-seidel``:
    the toolbox's sequential mode, the FMUs in our master's order, each stepping from the
    latest values: equal to our Gauss-Seidel master."""
    out = tmp_path / "gs.fmu"
    r = _cli("export-container", REPO / "scenarios" / "smoke.toml", "-o", out, "--fmu-dir",
             fmu_dir, "--tool", "fmu-manipulation-toolbox", "--algorithm", "gauss-seidel")
    assert r.returncode == 0 and r.stdout.strip() == str(out), r.stdout + r.stderr
    gs = Master(smoke, algorithm="gauss-seidel")
    desc = container_description(smoke, algorithm="gauss-seidel")
    assert desc["sequential"] and desc["fmu"] == [f"{n}.fmu" for n in gs.order]
    worst = _equals_master(out, smoke, gs.run())
    assert max(worst.values()) <= TOL, worst


@pytest.mark.parametrize("build", [fmpy_container, container_description])
def test_containers_refuse_what_they_cannot_reproduce(build, smoke, tmp_path):
    """A container steps every component at every point from time 0, fmpy's Jacobi-style
    only: a decimated component or another start time is refused (fmpy's: also Gauss-Seidel),
    all problems at once, before anything is written."""
    comps = dict(smoke.components)
    comps["estimator_1"] = replace(comps["estimator_1"], every=2)
    sc = replace(smoke, algorithm="gauss-seidel", components=comps)
    args = (sc, tmp_path / "x.fmu") if build is fmpy_container else (sc,)
    match = (r"2 problems.*Jacobi-style only.*estimator_1: every = 2" if build is fmpy_container
             else r"1 problem.*estimator_1: every = 2")
    with pytest.raises(ScenarioError, match=match):
        build(*args)
    assert not list(tmp_path.iterdir())
    with pytest.raises(ScenarioError, match="start_time = 0.5"):
        build(*((replace(smoke, start_time=0.5, stop_time=1.5),) + args[1:]))


@pytest.mark.parametrize("build", [fmpy_container, container_description])
def test_containers_refuse_clashing_file_and_variable_names(build, smoke, tmp_path):
    """Embedded FMUs are stored by file name and the container's variables under flattened
    names (``instance_variable``): two different files of one name, or one name twice, would
    silently overwrite each other."""
    import shutil

    other = tmp_path / "other"
    other.mkdir()
    fmu = shutil.copy(smoke.components["controller_2"].fmu, other)
    comps = dict(smoke.components)
    comps["controller_2"] = replace(comps["controller_2"], fmu=Path(fmu))
    # an input held at a value (a container parameter plant_tau_cmd_1) and recorded (a
    # container output plant_tau_cmd_1)
    comps["plant"] = replace(comps["plant"], parameters={**comps["plant"].parameters,
                                                         "tau_cmd_1": 0.0})
    sc = replace(smoke, components=comps, record=[*smoke.record, ("plant", "tau_cmd_1")],
                 connections=[c for c in smoke.connections if c.inp != "tau_cmd_1"])
    args = (sc, tmp_path / "x.fmu") if build is fmpy_container else (sc,)
    with pytest.raises(ScenarioError, match=r"2 problems.*two different FMU files are named "
                                            r"DecentralizedController.fmu.*"
                                            r"occur twice: plant_tau_cmd_1"):
        build(*args)
    assert not (tmp_path / "x.fmu").exists()


def test_cli_refuses_a_gauss_seidel_fmpy_container(fmu_dir, tmp_path):
    out = tmp_path / "x.fmu"
    r = _cli("export-container", REPO / "scenarios" / "smoke.toml", "-o", out, "--fmu-dir",
             fmu_dir, "--tool", "fmpy", "--algorithm", "gauss-seidel")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "fmpy's container FMU steps Jacobi-style only" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()


# cofmupy 1.0.0 (wrappers.Fmu2Handler) sets every value with fmi2SetReal, Integer parameters
# included, after fmi2Instantiate and before fmi2SetupExperiment; this replays those calls.
COFMUPY_CALLS = """
import json, sys
import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE,
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE,
                       free)
path, name, value = sys.argv[1], sys.argv[2], float(sys.argv[3])
md = fmpy.read_model_description(path)
var = {v.name: v for v in md.modelVariables}
logs, out = [], {"type": var[name].type}
cb = fmi2CallbackFunctions()
cb.logger = fmi2CallbackLoggerTYPE(lambda e, i, s, c, m: logs.append(m.decode()))
cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
s.instantiate(callbacks=cb, loggingOn=True)
def call(key, f):
    try:
        f()
        out[key] = 0
    except FMICallException as exc:
        out[key] = exc.status
call("setReal", lambda: s.setReal([var[name].valueReference], [value]))
call("setup", lambda: s.setupExperiment(startTime=0.0))
call("enter", s.enterInitializationMode)
call("exit", s.exitInitializationMode)
call("doStep", lambda: s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3))
out["logs"] = logs
print(json.dumps(out))
"""


@pytest.mark.parametrize(("fmu", "name", "value"), [
    ("DecentralizedController", "joint", 2), ("RarkfEstimator", "method", 4),
    ("MRMPlant", "n_sub", 10)])
def test_an_integer_set_with_set_real_as_cofmupy_does_is_refused(fmu, name, value, fmu_dir):
    """cofmupy's way: fmi2SetReal on an Integer parameter. The FMU refuses it (FMI 2.0, 2.1.7:
    a variable is set with the function of its type), logs one line naming the wrong type, and
    the step fails instead of running with the default value."""
    r = subprocess.run([sys.executable, "-c", COFMUPY_CALLS, str(fmu_dir / f"{fmu}.fmu"),
                        name, str(value)], capture_output=True, text=True, timeout=120)
    lines = [x for x in r.stdout.splitlines() if x.startswith("{")]
    assert lines, r.stdout + r.stderr
    out = json.loads(lines[-1])
    assert out["type"] == "Integer"
    assert any("fmi2SetReal failed" in m and "is not of type Real" in m for m in out["logs"]), out
    assert out["doStep"] != 0 or out["setReal"] != 0, out  # refused: never a silent OK


def test_cofmupy_workaround_per_instance_fmus_start_from_the_integers(smoke, tmp_path):
    """The workaround for cofmupy: the SSP export's per-instance FMUs carry every parameter,
    Integers included, as start values, so a cofmupy configuration needs no
    ``initialization`` (docs/fmi_tools.md)."""
    import io
    from xml.etree import ElementTree as ET

    from mrm_cosim.cosim.ssp import export_ssp

    ssp = export_ssp(smoke, tmp_path / "smoke.ssp")
    with zipfile.ZipFile(ssp) as z:
        fmu = zipfile.ZipFile(io.BytesIO(z.read("resources/controller_2.fmu")))
    md = ET.fromstring(fmu.read("modelDescription.xml"))
    starts = {sv.get("name"): (sv[0].tag, sv[0].get("start")) for sv in md.iter("ScalarVariable")}
    assert starts["joint"] == ("Integer", "2")
    assert starts["kind"] == ("Integer", "0")
