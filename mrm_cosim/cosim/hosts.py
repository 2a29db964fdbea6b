"""Other masters on an exported SSP: libcosim (libcosimpy) and ecos (ecospy), for comparison
with :class:`~mrm_cosim.cosim.master.Master` and for the speed benchmark.

Run each in its own process (``python -m mrm_cosim.cosim.hosts libcosim FILE.ssp OUT.csv``):
libcosim aborts its host on some FMU errors and a failed pythonfmu FMU can crash it later.
Both hosts step Jacobi-style (every instance steps from the values of the previous
communication point), like our master with ``algorithm = "jacobi"``. The rows written are
those at the communication points ``1..n`` (after each step); row 0 is not observable the same
way in both.

:func:`fmpy_container` and :func:`fmutool_container` pack a whole scenario into one container
FMU (fmpy's ``container_fmu``, fmu-manipulation-toolbox's ``fmucontainer``): the recorded
variables are its outputs (named as the SSP export's system connectors, ``instance_variable``)
and the scenario's parameters its start values. Both step Jacobi-style at the scenario's step,
fmu-manipulation-toolbox's also Gauss-Seidel in our master's order; both equal our master with
the same algorithm. docs/fmi_tools.md has the recipes and what was measured
(``mrm-cosim export-container`` on the command line)."""

from __future__ import annotations

import gc
import json
import shutil
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mrm_cosim.cosim.ssp import (
    _EXTRACTED,
    _cleanup,
    drop_system_connections,
    extract_ssp,
    load_ssp,
    system_connector,
)

if TYPE_CHECKING:
    from mrm_cosim.cosim.scenario import Scenario


def _component_only_copy(ssp: str | Path) -> Path:
    """An extracted copy of ``ssp`` without the connections to the system's own connectors:
    libcosim ("No such node (<xmlattr>.endElement)") and ecos ("No element named: plant")
    refuse them (libcosimpy 0.0.x, ecospy 0.7)."""
    src = Path(ssp)
    if src.is_dir():
        folder = Path(tempfile.mkdtemp(prefix="mrm-ssp-"))
        _EXTRACTED.append(str(folder))
        shutil.copytree(src, folder, dirs_exist_ok=True)
    else:
        folder = extract_ssp(src)
    drop_system_connections(folder / "SystemStructure.ssd")
    return folder


def run_libcosim(ssp: str | Path, stop_time: float | None = None, *,
                 record: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray], float]:
    """Run an SSP with libcosim; returns time (points 1..n), recorded columns and the wall
    time of the stepping (with ``record=False`` one ``simulate_until``, nothing recorded)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    sc = load_ssp(ssp)
    ex = CosimExecution.from_ssp_file(str(_component_only_copy(ssp)))
    stop = sc.stop_time if stop_time is None else stop_time
    n = int(round((stop - sc.start_time) / sc.step))
    idx = {name: ex.slave_index_from_instance_name(name) for name in sc.components}
    vrs = {name: {v.name.decode(): (v.reference, v.type) for v in ex.slave_variables(i)}
           for name, i in idx.items()}
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    cols = [f"{i}.{v}" for i, v in sc.record]
    data = np.zeros((n if record else 0, len(cols)))
    # group the recorded variables per slave and type for batched reads
    groups = []
    for j, (inst, var) in enumerate(sc.record):
        vr, typ = vrs[inst][var]
        groups.append((idx[inst], vr, int(typ), j))
    t0 = time.perf_counter()
    if record:
        from libcosimpy.CosimEnums import CosimVariableType

        real_t = int(CosimVariableType.REAL.value)
        for k in range(n):
            if not ex.step(1):
                raise RuntimeError(f"libcosim step {k} failed: {ex.status()}")
            for si, vr, typ, j in groups:
                if typ == real_t:
                    data[k, j] = obs.last_real_values(si, [vr])[0]
                else:
                    data[k, j] = obs.last_integer_values(si, [vr])[0]
    else:
        ns = int(round(sc.step * 1e9))
        if not ex.simulate_until(target_time=int(round(sc.start_time * 1e9)) + n * ns):
            raise RuntimeError(f"libcosim failed: {ex.status()}")
    wall = time.perf_counter() - t0
    del obs, ex
    gc.collect()
    t = sc.start_time + sc.step * np.arange(1, n + 1)
    return t, {c: data[:, j] for j, c in enumerate(cols)}, wall


def run_ecos(ssp: str | Path, stop_time: float | None = None, *,
             record: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray], float]:
    """Run an SSP with ecos (ecospy); as :func:`run_libcosim`."""
    from ecospy import EcosSimulation

    sc = load_ssp(ssp)
    stop = sc.stop_time if stop_time is None else stop_time
    n = int(round((stop - sc.start_time) / sc.step))
    cols = [f"{i}.{v}" for i, v in sc.record]
    ids = [f"{i}::{v}" for i, v in sc.record]
    data = np.zeros((n if record else 0, len(cols)))
    sim = EcosSimulation(step_size=sc.step, ssp_path=str(_component_only_copy(ssp)))
    sim.init(parameter_set="initial")
    t0 = time.perf_counter()
    if record:
        get = sim.get_real
        for k in range(n):
            sim.step(1)
            data[k] = [get(i) for i in ids]
    else:
        sim.step(n)
    wall = time.perf_counter() - t0
    sim.terminate()
    sim.free()
    t = sc.start_time + sc.step * np.arange(1, n + 1)
    return t, {c: data[:, j] for j, c in enumerate(cols)}, wall



# ------------------------------------------------------------------ container FMUs


def _container_problems(sc: Scenario, algorithm: str, gauss_seidel: bool) -> list[str]:
    """What a fixed-step container cannot reproduce of ``sc`` run with ``algorithm``
    (``gauss_seidel``: the container can step in a given order)."""
    problems = []
    if algorithm not in ("jacobi", "gauss-seidel"):
        problems.append(f"algorithm = {algorithm!r}: not 'jacobi' or 'gauss-seidel'")
    elif algorithm != "jacobi" and not gauss_seidel:
        problems.append(f"algorithm = {algorithm!r}: fmpy's container FMU steps Jacobi-style "
                        "only (use algorithm = \"jacobi\", or fmu-manipulation-toolbox's "
                        "container)")
    for name, c in sc.components.items():
        if c.every != 1:
            problems.append(f"component {name}: every = {c.every}: a container steps every "
                            "component at every communication point")
    if sc.start_time != 0.0:
        problems.append(f"start_time = {sc.start_time!r}: the host sets a container's start "
                        "time; export the scenario with start_time = 0")
    # the embedded FMUs are stored by file name (fmpy: by stem), the container's variables
    # under flattened names: neither may collide
    files: dict[str, Path] = {}
    for c in sc.components.values():
        src = Path(c.fmu).resolve()
        if files.setdefault(src.stem, src) != src:
            problems.append(f"two different FMU files are named {src.name} ({files[src.stem]} "
                            f"and {src}): rename one")
    names = [system_connector(i, v) for i, v in sc.record] + [
        f"{n}_{p}" for n, c in sc.components.items() for p in c.parameters]
    clash = sorted({x for x in names if names.count(x) > 1})
    if clash:
        problems.append(f"container variable names occur twice: {', '.join(clash)} (rename "
                        "an instance)")
    return problems


def _start_text(value: float | int | bool, fmi_type: str) -> str:
    """A scenario value as the start attribute of an FMI 2 variable of ``fmi_type``."""
    if fmi_type == "Boolean":
        return "true" if value else "false"
    if fmi_type == "Integer":
        return str(int(value))
    return repr(float(value))


def _check_container(sc: Scenario, algorithm: str, gauss_seidel: bool) -> dict:
    """Raise a ScenarioError naming everything the container cannot do; the FMU infos."""
    from mrm_cosim.cosim.scenario import ScenarioError, check_wiring

    infos = check_wiring(sc)  # every instance, variable and parameter exists (else raises)
    problems = _container_problems(sc, algorithm, gauss_seidel)
    if problems:
        raise ScenarioError(sc.source, problems)
    return infos


def fmpy_container(sc: Scenario, path: str | Path, *, algorithm: str | None = None) -> Path:
    """Write the whole scenario ``sc`` as one container FMU made with fmpy's
    ``fmpy.container_fmu`` (fmpy 0.3.32; its binary runs the components); returns ``path``.

    The container's outputs are the recorded variables, named ``instance_variable``
    (:func:`~mrm_cosim.cosim.ssp.system_connector`); every value the scenario gives a
    component (a parameter, or an input held constant) is a container parameter
    ``instance_name`` whose start value is the scenario's. The container steps every component
    from the values of the previous communication point at ``sc.step``: our Jacobi master
    (docs/fmi_tools.md, measured equal to the last bit on the smoke scenario).

    Three things in fmpy 0.3.32's ``create_container_fmu`` are worked around here:

    1. it starts with ``shutil.rmtree`` of its work folder, so that folder must exist (and is
       wiped): a fresh temporary folder is given;
    2. it writes each connection's ``variableType`` as the FMI 2 type name (``"Real"``),
       which its own binary refuses when the FMU is instantiated ("unknown variant `Real`,
       expected one of `Float32`, `Float64`, ..."): the names are mapped as it maps those of
       the variables (``Real`` -> ``Float64``, ``Integer`` -> ``Int32``);
    3. it zips the work folder into an archive inside that same folder, so the FMU holds a
       stray ``Container.zip``: the FMU is packed again without it.

    Raises :class:`~mrm_cosim.cosim.scenario.ScenarioError` for what this container cannot
    reproduce (``algorithm``, default the scenario's, other than Jacobi; a component stepping
    every n-th point; a start time other than 0)."""
    import fmpy
    from fmpy import read_model_description

    try:
        from fmpy.container_fmu.cli import create_container_fmu
    except ImportError:
        raise ImportError(f"fmpy_container needs fmpy's container_fmu (fmpy 0.3.32 has it), "
                          f"this is fmpy {fmpy.__version__}: pip install 'fmpy>=0.3.32'") from None
    from fmpy.container_fmu.config import Component, Configuration, Connection
    from fmpy.model_description import (
        CoSimulation,
        DefaultExperiment,
        ModelDescription,
        ModelVariable,
        Unknown,
    )

    _check_container(sc, algorithm or sc.algorithm, gauss_seidel=False)
    path = Path(path)
    comps, variables = {}, {}
    for name, c in sc.components.items():
        md = read_model_description(str(c.fmu))
        variables[name] = {v.name: v for v in md.modelVariables}
        comps[name] = Component(name=name, filename=Path(c.fmu), modelDescription=md)
    connections = [Connection(comps[c.src], [variables[c.src][c.out]], comps[c.dst],
                              [variables[c.dst][c.inp]]) for c in sc.connections]
    container_vars = [ModelVariable(type="Real", variability="continuous",
                                    causality="independent", name="time")]
    mappings = {}
    outputs = []
    for inst, var in sc.record:
        v = variables[inst][var]
        cv = ModelVariable(type=v.type, variability=v.variability, causality="output",
                           initial="calculated", name=system_connector(inst, var),
                           description=v.description)
        container_vars.append(cv)
        outputs.append(Unknown(variable=cv))
        mappings[cv] = [(comps[inst], v)]
    for name, c in sc.components.items():
        for pname, value in c.parameters.items():
            v = variables[name][pname]
            cv = ModelVariable(type=v.type, variability="fixed", causality="parameter",
                               initial="exact", name=f"{name}_{pname}",
                               start=_start_text(value, v.type), description=v.description)
            container_vars.append(cv)
            mappings[cv] = [(comps[name], v)]
    md = ModelDescription(
        fmiVersion="2.0", modelName=sc.name, instantiationToken="",
        description=sc.description or None,
        defaultExperiment=DefaultExperiment(startTime="0", stopTime=repr(sc.stop_time),
                                            stepSize=repr(sc.step)),
        coSimulation=CoSimulation(fixedInternalStepSize=sc.step),
        modelVariables=container_vars,
        # the model structure fmpy leaves to the caller: FMI 2 section 2.2.8 lists every
        # output (and, as they are calculated, as initial unknowns)
        outputs=outputs, initialUnknowns=list(outputs))
    config = Configuration(parallelDoStep=False, modelDescription=md,
                           components=list(comps.values()), connections=connections,
                           variableMappings=mappings)
    with tempfile.TemporaryDirectory(prefix="mrm-container-") as tmp:
        work = Path(tmp) / "container"
        work.mkdir()  # (1) create_container_fmu removes and recreates it
        raw = Path(tmp) / "raw.fmu"
        create_container_fmu(config, work, raw)
        path.parent.mkdir(parents=True, exist_ok=True)
        part = path.with_name(path.name + ".part")
        try:
            with zipfile.ZipFile(raw) as zin, zipfile.ZipFile(part, "w",
                                                             zipfile.ZIP_DEFLATED) as zout:
                for info in zin.infolist():
                    if info.filename == "Container.zip":  # (3) the stray self-archive
                        continue
                    data = zin.read(info.filename)
                    if info.filename == "resources/container.json":
                        conf = json.loads(data)
                        for con in conf["connections"]:  # (2) the binary's type names
                            con["variableType"] = {"Real": "Float64", "Integer": "Int32"}.get(
                                con["variableType"], con["variableType"])
                        data = json.dumps(conf, indent=4).encode()
                    zout.writestr(info, data)
            part.replace(path)
        except BaseException:
            part.unlink(missing_ok=True)
            raise
    return path


def container_description(sc: Scenario, *, algorithm: str | None = None) -> dict:
    """fmu-manipulation-toolbox's JSON container description of ``sc`` (its ``fmucontainer
    -container FILE.json``): one embedded FMU per instance (``instance.fmu``, its file under
    ``path``), the connections as links, the recorded variables as outputs named
    ``instance_variable``, the scenario's values as start values, no automatic wiring, at the
    scenario's step.

    ``algorithm`` (default the scenario's): ``"jacobi"`` steps every FMU from the values of the
    previous point (``sequential = false``); ``"gauss-seidel"`` steps them one after the other
    in our master's order (the scenario's ``order``, else
    :func:`~mrm_cosim.cosim.master.gauss_seidel_order`), each from the latest values
    (``sequential = true``, the FMUs listed in that order). Both measured equal to our master
    with the same algorithm (docs/fmi_tools.md). The FMU files are named by their base names:
    :func:`write_container_description` puts them next to the description."""
    from collections import Counter

    from mrm_cosim.cosim.master import gauss_seidel_order

    algorithm = algorithm or sc.algorithm
    infos = _check_container(sc, algorithm, gauss_seidel=True)
    emb = {name: f"{name}.fmu" for name in sc.components}
    order = list(sc.components)
    if algorithm == "gauss-seidel":
        order = list(sc.order) if sc.order else gauss_seidel_order(
            order, Counter((c.src, c.dst) for c in sc.connections))
    return {
        "name": f"{sc.name}.fmu",
        "step_size": sc.step,
        "mt": False,
        "sequential": algorithm == "gauss-seidel",
        "auto_link": False,
        "auto_input": False,
        "auto_output": False,
        "auto_parameter": False,
        "auto_local": False,
        "fmu": [emb[name] for name in order],
        "path": {emb[name]: Path(c.fmu).name for name, c in sc.components.items()},
        "link": [[emb[c.src], c.out, emb[c.dst], c.inp] for c in sc.connections],
        "output": [[emb[inst], var, system_connector(inst, var)] for inst, var in sc.record],
        "start": [[emb[name], pname, _start_text(v, infos[name].variables[pname].type)]
                  for name, c in sc.components.items() for pname, v in c.parameters.items()],
    }


def write_container_description(sc: Scenario, folder: str | Path, *,
                                algorithm: str | None = None) -> Path:
    """Write :func:`container_description` as ``folder/<scenario name>.json`` with copies of
    the scenario's FMU files beside it; returns the JSON's path. Then ``fmucontainer
    -container NAME.json -fmu-directory FOLDER`` builds ``FOLDER/NAME.fmu``."""
    desc = container_description(sc, algorithm=algorithm)  # checks the file names too
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for src in {Path(c.fmu).resolve() for c in sc.components.values()}:
        if src.parent != folder.resolve():
            shutil.copyfile(src, folder / src.name)
    out = folder / f"{sc.name}.json"
    out.write_text(json.dumps(desc, indent=2) + "\n", encoding="utf-8")
    return out


def fmutool_container(sc: Scenario, path: str | Path, *, algorithm: str | None = None) -> Path:
    """Build the container FMU of :func:`container_description` with fmu-manipulation-toolbox
    (its Python API, what ``fmucontainer`` runs) and write it at ``path``; returns ``path``."""
    try:
        from fmu_manipulation_toolbox.assembly import Assembly
    except ImportError:
        raise ImportError("fmutool_container needs fmu-manipulation-toolbox: pip install "
                          "'fmu-manipulation-toolbox>=2.0'") from None

    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="mrm-fmutool-") as tmp:
        desc = write_container_description(sc, tmp, algorithm=algorithm)
        Assembly(desc.name, fmu_directory=Path(tmp)).make_fmu()
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(tmp) / f"{sc.name}.fmu", path)
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m mrm_cosim.cosim.hosts {libcosim|ecos} FILE.ssp [OUT.csv] [--stop-time T]
    [--no-record]``: prints one JSON line with the wall time (and writes OUT.csv)."""
    import argparse

    from mrm_cosim.cosim.master import Results
    from mrm_cosim.cosim.record import write_csv

    ap = argparse.ArgumentParser(prog="python -m mrm_cosim.cosim.hosts")
    ap.add_argument("host", choices=["libcosim", "ecos"])
    ap.add_argument("ssp")
    ap.add_argument("out", nargs="?")
    ap.add_argument("--stop-time", type=float)
    ap.add_argument("--no-record", action="store_true")
    a = ap.parse_args(argv)
    fn = run_libcosim if a.host == "libcosim" else run_ecos
    t, cols, wall = fn(a.ssp, a.stop_time, record=not a.no_record)
    if a.out:
        write_csv(Results(t, cols), a.out)
    sim = (t[-1] - t[0] + (t[1] - t[0] if len(t) > 1 else 0.0)) if len(t) else (
        (a.stop_time or load_ssp(a.ssp).stop_time) - load_ssp(a.ssp).start_time)
    print(json.dumps({"host": a.host, "wall": wall, "sim_time": float(sim),
                      "rows": int(len(t))}), flush=True)
    # measured: the ecos process sometimes aborts while the native libraries and the
    # pythonfmu interpreters are torn down at exit ("corrupted double-linked list"), after the
    # results are complete; leave without that teardown
    import os

    _cleanup()  # os._exit skips the atexit handler that removes the extracted archives
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
