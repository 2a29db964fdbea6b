"""SSP export/import, and our Jacobi master against libcosim and ecos on the exported SSP."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from mrm_cosim.cosim import Master, load_scenario, read_csv
from mrm_cosim.cosim.ssp import NS, export_ssp, load_ssp, system_connector

REPO = Path(__file__).resolve().parents[1]
SCEN = REPO / "scenarios"
STOP = 2.0  # seconds compared with the other masters


@pytest.fixture(scope="module")
def smoke(fmu_dir):
    assert (fmu_dir / "DecentralizedController.fmu").exists()
    return load_scenario(SCEN / "smoke.toml", fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def ssp(smoke, tmp_path_factory) -> Path:
    return export_ssp(smoke, tmp_path_factory.mktemp("ssp") / "smoke.ssp", stop_time=STOP)


@pytest.fixture(scope="module")
def ours(smoke):
    return Master(smoke, algorithm="jacobi", stop_time=STOP).run()


@pytest.mark.parametrize("scenario", sorted(p.name for p in SCEN.glob("*.toml")))
def test_every_shipped_scenario_exports_a_schema_valid_ssd(scenario, fmu_dir, tmp_path):
    """fmpy and pyssp-standard validate the SSD against the SSP 1.0 schemas (an
    ``ssc:Annotation`` holds one element; connectors, elements and connections in schema
    order)."""
    from fmpy.ssp.ssd import read_ssd
    from pyssp_standard.ssd import SSD

    sc = load_scenario(SCEN / scenario, fmu_dir=fmu_dir)
    path = export_ssp(sc, tmp_path / "s.ssp")
    ssd = read_ssd(str(path), validate=True)
    assert [c.name for c in ssd.system.elements] == list(sc.components)
    # and pyssp-standard's compliance check (xmlschema, the SSP 1.0 schemas it ships)
    with zipfile.ZipFile(path) as z:
        z.extract("SystemStructure.ssd", tmp_path)
    with SSD(tmp_path / "SystemStructure.ssd") as other:
        other.__check_compliance__()  # raises xmlschema's XMLSchemaValidationError
        assert len(other.connections()) == len(sc.connections) + len(sc.record)


def test_recorded_variables_are_system_outputs_and_read_back_without_our_annotation(
        ssp, smoke, tmp_path):
    """Generic tools see the results through system-level output connectors; an SSD without
    the mrm-cosim annotation (as another tool writes it) records exactly those."""
    with zipfile.ZipFile(ssp) as z:
        members = {n: z.read(n) for n in z.namelist()}
    root = ET.fromstring(members["SystemStructure.ssd"])
    system = root.find(f"{{{NS['ssd']}}}System")
    outs = [c.get("name") for c in system.find(f"{{{NS['ssd']}}}Connectors")]
    assert outs == [system_connector(i, v) for i, v in smoke.record]
    to_system = [(c.get("startElement"), c.get("startConnector"))
                 for c in system.iter(f"{{{NS['ssd']}}}Connection") if not c.get("endElement")]
    assert to_system == list(smoke.record)
    for anns in root.iter(f"{{{NS['ssd']}}}Annotations"):
        for an in list(anns):
            if an.get("type") == "org.mrm-cosim":
                anns.remove(an)
    members["SystemStructure.ssd"] = ET.tostring(root, encoding="utf-8", xml_declaration=True)
    plain = tmp_path / "plain.ssp"
    with zipfile.ZipFile(plain, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)
    sc = load_ssp(plain)
    assert sc.record == smoke.record
    assert len(sc.connections) == len(smoke.connections)


def test_archive_layout(ssp, smoke):
    with zipfile.ZipFile(ssp) as z:
        names = set(z.namelist())
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    assert "SystemStructure.ssd" in names
    assert {f"resources/{name}.fmu" for name in smoke.components} <= names  # per instance
    comps = {c.get("name"): c for c in root.iter(f"{{{NS['ssd']}}}Component")}
    assert list(comps) == list(smoke.components)
    # every connected variable is a connector of its component
    for c in smoke.connections:
        for inst, var in ((c.src, c.out), (c.dst, c.inp)):
            conn = [x.get("name") for x in comps[inst].iter(f"{{{NS['ssd']}}}Connector")]
            assert var in conn
    fs = root.find(f".//{{{NS['osp']}}}FixedStepAlgorithm")
    assert float(fs.get("baseStepSize")) == smoke.step
    de = root.find(f"{{{NS['ssd']}}}DefaultExperiment")
    assert float(de.get("stopTime")) == STOP
    params = {p.get("name") for p in comps["estimator_1"].iter(f"{{{NS['ssv']}}}Parameter")}
    assert {"method", "h_s"} <= params


def test_cli_export(fmu_dir, smoke, tmp_path):
    out = tmp_path / "x.ssp"
    r = subprocess.run([sys.executable, "-m", "mrm_cosim.cli", "export-ssp",
                        str(SCEN / "smoke.toml"), "-o", str(out), "--fmu-dir", str(fmu_dir)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert load_ssp(out).components.keys() == smoke.components.keys()


def test_master_runs_the_ssp_identically(ssp, ours):
    sc = load_scenario(ssp)
    assert sc.stop_time == STOP and sc.record == load_ssp(ssp).record
    r = Master(sc).run()
    for k in ours.columns:
        assert np.array_equal(r[k], ours[k]), k


def test_ssp_with_unconnected_inputs_runs(ssp, tmp_path):
    """fmpy.simulate_ssp stops on unconnected inputs; ours keeps their start values."""
    d = tmp_path / "x"
    with zipfile.ZipFile(ssp) as z:
        z.extractall(d)
    ssd = d / "SystemStructure.ssd"
    tree = ET.parse(ssd)
    conns = tree.getroot().find(f".//{{{NS['ssd']}}}Connections")
    for c in list(conns):
        if c.get("endElement") == "plant":
            conns.remove(c)
    tree.write(ssd, xml_declaration=True, encoding="utf-8")
    r = Master(load_ssp(d), stop_time=0.05).run()
    assert r.stopped is None and len(r.time) == 51
    # tau_cmd_i keep their start value 0: the arm hangs at rest
    assert np.abs(r["plant.q_1"]).max() < 1e-9


def _host(host: str, ssp: Path, out: Path) -> dict:
    """libcosim / ecos in their own process (libcosim aborts its host on some FMU errors)."""
    r = subprocess.run([sys.executable, "-m", "mrm_cosim.cosim.hosts", host, str(ssp),
                        str(out)], capture_output=True, text=True, timeout=300)
    lines = [x for x in r.stdout.splitlines() if x.startswith("{")]
    assert r.returncode == 0 and lines, r.stdout + r.stderr
    return json.loads(lines[-1])


def _compare(ours, theirs: dict[str, np.ndarray]) -> dict[str, float]:
    """Largest difference per variable relative to the variable's largest magnitude (a
    relative error per sample is meaningless at zero crossings). The hosts' rows are the
    points 1..n, ours 0..n."""
    worst = {}
    for k in ours.columns:
        a = ours[k][1:]
        b = theirs[k]
        assert len(a) == len(b), k
        worst[k] = float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-300))
    return worst


def test_jacobi_equals_libcosim(ssp, ours, tmp_path):
    """Same stepping semantics (libcosim's fixed_step_algorithm: N initialization iterations,
    then every slave steps from the values of the previous point): agreement to round-off.
    Measured: <= 1e-11 of each variable's range over 2 s (the only difference is the
    communication time passed to doStep, integer nanoseconds in libcosim)."""
    _host("libcosim", ssp, tmp_path / "lc.csv")
    worst = _compare(ours, read_csv(tmp_path / "lc.csv"))
    assert max(worst.values()) <= 1e-9, worst


def test_jacobi_equals_ecos(ssp, smoke, ours, tmp_path):
    """ecos steps like libcosim but accumulates the communication time (t += h) where
    libcosim and our default use t_0 + k h; the trajectory's q_d then differs by 2e-13 and
    the closed loop (quantized encoders, Stribeck friction) amplifies that to 6e-9 of tau_f's
    range in 2 s (measured). With the same time arithmetic (``accumulate_time``) our master
    equals ecos to round-off."""
    try:
        import ecospy  # noqa: F401
    except ImportError as exc:  # its binary needs Debian's libtbb12 (.ci/sysdeps installs it)
        pytest.fail(f"ecospy does not import ({exc}): install Debian's libtbb12 "
                    "(make test does it as root)")
    _host("ecos", ssp, tmp_path / "ec.csv")
    theirs = read_csv(tmp_path / "ec.csv")
    assert max(_compare(ours, theirs).values()) <= 1e-7
    same_t = Master(smoke, algorithm="jacobi", stop_time=STOP, accumulate_time=True).run()
    worst = _compare(same_t, theirs)
    assert max(worst.values()) <= 1e-9, worst


def test_fmpy_simulate_ssp_runs_the_exported_archive_alone(ssp, smoke, ours):
    """fmpy's ``simulate_ssp`` ignores SSP parameter bindings; the archive's per-instance FMUs
    start from the scenario's parameters, so the exported file alone runs the scenario.
    fmpy steps Jacobi-style with t += h: equal to our master with the same time arithmetic
    (``accumulate_time``, measured 0.0). With our default t0 + k h the trajectory differs by
    about 2e-13 and the closed loop amplifies it, as with ecos (measured 7.6e-11 of range over
    1 s, 2.3e-9 over 2 s). fmpy's row k is the value after the step from t_k, our row k + 1."""
    from fmpy.ssp.simulation import simulate_ssp

    r = simulate_ssp(str(ssp), stop_time=STOP, step_size=smoke.step)
    same_t = Master(smoke, algorithm="jacobi", stop_time=STOP, accumulate_time=True).run()
    for run, tol in ((same_t, 1e-12), (ours, 1e-8)):
        for inst, var in smoke.record:
            a = run[f"{inst}.{var}"][1:]
            b = r[system_connector(inst, var)]
            # fmpy loops while t < stop with t += h: rounding may add one step past the stop
            assert len(b) in (len(a), len(a) + 1)
            assert np.abs(a - b[:len(a)]).max() <= tol * np.ptp(a), (inst, var)


def test_per_instance_fmus_carry_the_parameters_as_start_values(ssp, smoke):
    import io

    with zipfile.ZipFile(ssp) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
        sources = {c.get("name"): c.get("source")
                   for c in root.iter(f"{{{NS['ssd']}}}Component")}
        for name, comp in smoke.components.items():
            assert sources[name] == f"resources/{name}.fmu"  # every smoke instance has some
            with zipfile.ZipFile(io.BytesIO(z.read(sources[name]))) as fmu:
                md = ET.fromstring(fmu.read("modelDescription.xml"))
                assert json.loads(fmu.read("resources/start_values.json")) == comp.parameters
            start = {sv.get("name"): sv[0].get("start") for sv in md.iter("ScalarVariable")}
            for k, v in comp.parameters.items():
                assert float(start[k]) == float(v), (name, k)


def test_ssp_errors_name_the_archive_and_a_nameless_system_is_read(ssp, tmp_path):
    """A bad parameter in an unpacked SSP is reported against the archive's folder, not
    against the last connection's start element (the loop over connections once reused the
    path's name), and an ``ssd:SystemStructureDescription`` without ``name`` takes the folder's
    name instead of failing with an AttributeError."""
    from mrm_cosim.cosim.scenario import ScenarioError

    d = tmp_path / "tampered"
    with zipfile.ZipFile(ssp) as z:
        z.extractall(d)
    ssd = d / "SystemStructure.ssd"
    tree = ET.parse(ssd)
    del tree.getroot().attrib["name"]
    tree.write(ssd, xml_declaration=True, encoding="utf-8")
    assert load_ssp(d).name == "tampered"
    text = ssd.read_text()
    good = next(p for p in ET.parse(ssd).getroot().iter(f"{{{NS['ssv']}}}Real")
                if p.get("value") not in (None, ""))
    ssd.write_text(text.replace(f'value="{good.get("value")}"', 'value="nan"', 1))
    with pytest.raises(ScenarioError, match="tampered") as info:
        load_ssp(d)
    assert "controller_2" not in str(info.value).split(":", 1)[0]
