"""SSP 1.0 export and import.

:func:`export_ssp` writes a scenario as a standard SSP archive: ``SystemStructure.ssd`` (one
``ssd:Component`` per instance, with the scenario's instance names, an ``ssd:Connector`` for
every input and output of its FMU, the parameter values inline as an ``ssv:ParameterSet`` named
``initial``, the connections, and every recorded variable as an output connector of the
system, connected from its component), the FMUs under ``resources/``, and in
``ssd:DefaultExperiment`` the start and stop time with the communication step as the Open
Simulation Platform annotation ``osp:FixedStepAlgorithm baseStepSize`` (libcosim reads it;
ecos takes the step as an argument). A component stepping every ``n``-th point gets an
``osp:StepSizeHint``. An ``mrm-cosim`` annotation keeps what SSP has no place for (algorithm,
Gauss-Seidel order, recorded variables); other tools ignore it.

:func:`load_ssp` reads such an archive (or any SSP whose components are FMUs with inline or
``.ssv`` parameter values) back as a :class:`~mrm_cosim.cosim.scenario.Scenario`. Connections to
and from the system's own connectors (SSPs written by other tools have them) are read as what
to record and as unconnected inputs. Unlike ``fmpy.simulate_ssp``, inputs that are neither
connected nor given a value simply keep their FMU start values.
"""

from __future__ import annotations

import atexit
import math
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from mrm_cosim.cosim.scenario import (
    Component,
    Connection,
    Scenario,
    ScenarioError,
    check_stop_time,
    check_wiring,
)

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "mrm": "https://github.com/mrm-cosim/annotations",
}
OSP_TYPE = "com.opensimulationplatform"
MRM_TYPE = "org.mrm-cosim"
PARAMETER_SET = "initial"
for _p, _u in NS.items():
    ET.register_namespace(_p, _u)


def _q(tag: str) -> str:
    p, t = tag.split(":")
    return f"{{{NS[p]}}}{t}"


def _num(v: float) -> str:
    return repr(float(v))


def _with_start_values(fmu: Path, values: dict) -> bytes:
    """The bytes of a copy of ``fmu`` whose start values are ``values`` (see export_ssp)."""
    import io
    import json

    from mrm_cosim.fmi.slave import START_VALUES

    with zipfile.ZipFile(fmu) as z:
        members = {i: z.read(i.filename) for i in z.infolist()}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as out:
        for info, data in members.items():
            if info.filename == "modelDescription.xml":
                root = ET.fromstring(data)
                for sv in root.iter("ScalarVariable"):
                    if sv.get("name") in values and sv.get("causality") != "output":
                        for t in sv:
                            if t.tag in ("Real", "Integer", "Boolean"):
                                v = values[sv.get("name")]
                                t.set("start", str(int(v)) if t.tag == "Integer"
                                      else str(bool(v)).lower() if t.tag == "Boolean"
                                      else _num(v))
                data = ET.tostring(root, encoding="utf-8", xml_declaration=True)
            out.writestr(info, data)
        out.writestr(f"resources/{START_VALUES}",
                     json.dumps({k: v for k, v in values.items()}, allow_nan=False))
    return buf.getvalue()


def system_connector(instance: str, variable: str) -> str:
    """Name of the system-level output connector of a recorded ``instance.variable``."""
    return f"{instance}_{variable}"


def build_ssd(sc: Scenario, sources: dict[str, str], *, algorithm: str | None = None,
              stop_time: float | None = None, system_outputs: bool = True) -> bytes:
    """The ``SystemStructure.ssd`` of ``sc``; ``sources`` maps instance -> path in the archive.

    ``system_outputs=False`` leaves out the system's output connectors and their connections:
    libcosim's SSP reader needs both ends of every connection to be components ("No such node
    (<xmlattr>.endElement)", libcosimpy 0.0.x), and refuses the standard form."""
    infos = check_wiring(sc)
    root = ET.Element(_q("ssd:SystemStructureDescription"), {"version": "1.0",
                                                             "name": sc.name})
    system = ET.SubElement(root, _q("ssd:System"), {"name": sc.name})
    if sc.description:
        system.set("description", sc.description)
    # the recorded variables as the system's outputs: tools that read only System, Component
    # and Connection see the results through them
    sys_out = {rec: system_connector(*rec) for rec in sc.record} if system_outputs else {}
    if sys_out:
        sconns = ET.SubElement(system, _q("ssd:Connectors"))
        for (inst, var), cname in sys_out.items():
            t = infos[inst].variables[var].type
            cn = ET.SubElement(sconns, _q("ssd:Connector"), {"name": cname, "kind": "output"})
            ET.SubElement(cn, _q(f"ssc:{t}"))
    elements = ET.SubElement(system, _q("ssd:Elements"))
    for name, c in sc.components.items():
        info = infos[name]
        comp = ET.SubElement(elements, _q("ssd:Component"), {
            "name": name, "type": "application/x-fmu-sharedlibrary", "source": sources[name]})
        conns = ET.SubElement(comp, _q("ssd:Connectors"))
        for v in info.variables.values():
            if v.causality in ("input", "output") and v.type in ("Real", "Integer"):
                cn = ET.SubElement(conns, _q("ssd:Connector"), {"name": v.name,
                                                                 "kind": v.causality})
                ET.SubElement(cn, _q(f"ssc:{v.type}"))
        if c.parameters:
            pb = ET.SubElement(ET.SubElement(comp, _q("ssd:ParameterBindings")),
                               _q("ssd:ParameterBinding"))
            pv = ET.SubElement(pb, _q("ssd:ParameterValues"))
            ps = ET.SubElement(pv, _q("ssv:ParameterSet"), {"version": "1.0",
                                                            "name": PARAMETER_SET})
            params = ET.SubElement(ps, _q("ssv:Parameters"))
            for pname, val in c.parameters.items():
                t = info.variables[pname].type
                p = ET.SubElement(params, _q("ssv:Parameter"), {"name": pname})
                if t == "Integer":
                    ET.SubElement(p, _q("ssv:Integer"), {"value": str(int(val))})
                elif t == "Boolean":
                    ET.SubElement(p, _q("ssv:Boolean"), {"value": str(bool(val)).lower()})
                else:
                    ET.SubElement(p, _q("ssv:Real"), {"value": _num(val)})
        if c.every != 1:
            an = ET.SubElement(ET.SubElement(comp, _q("ssd:Annotations")),
                               _q("ssc:Annotation"), {"type": OSP_TYPE})
            ET.SubElement(an, _q("osp:StepSizeHint"), {"value": _num(c.every * sc.step)})
    cons = ET.SubElement(system, _q("ssd:Connections"))
    for c in sc.connections:
        ET.SubElement(cons, _q("ssd:Connection"), {
            "startElement": c.src, "startConnector": c.out,
            "endElement": c.dst, "endConnector": c.inp})
    for (inst, var), cname in sys_out.items():  # no endElement: the system itself
        ET.SubElement(cons, _q("ssd:Connection"), {
            "startElement": inst, "startConnector": var, "endConnector": cname})
    stop = sc.stop_time if stop_time is None else stop_time
    de = ET.SubElement(root, _q("ssd:DefaultExperiment"), {"startTime": _num(sc.start_time),
                                                           "stopTime": _num(stop)})
    anns = ET.SubElement(de, _q("ssd:Annotations"))
    osp = ET.SubElement(anns, _q("ssc:Annotation"), {"type": OSP_TYPE})
    ET.SubElement(ET.SubElement(osp, _q("osp:Algorithm")), _q("osp:FixedStepAlgorithm"),
                  {"baseStepSize": _num(sc.step)})
    mrm = ET.SubElement(anns, _q("ssc:Annotation"), {"type": MRM_TYPE})
    attrs = {"algorithm": algorithm or sc.algorithm, "step": _num(sc.step),
             "recordEvery": str(sc.record_every)}
    if sc.order:
        attrs["order"] = " ".join(sc.order)
    # an ssc:Annotation holds exactly one element (SSP 1.0 schema): the record goes inside
    exp = ET.SubElement(mrm, _q("mrm:Experiment"), attrs)
    rec = ET.SubElement(exp, _q("mrm:Record"))
    for inst, var in sc.record:
        ET.SubElement(rec, _q("mrm:Variable"), {"name": f"{inst}.{var}"})
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def export_ssp(sc: Scenario, path: str | Path, *, algorithm: str | None = None,
               stop_time: float | None = None, system_outputs: bool = True,
               per_instance: bool = True) -> Path:
    """Write ``sc`` as an SSP 1.0 archive at ``path`` (see the module doc and
    :func:`build_ssd` for ``system_outputs``); returns the path.

    ``per_instance``: each instance of a project FMU that has parameters gets its own FMU,
    whose start values are those parameters (the model description's ``start`` and
    ``resources/start_values.json``, which the adapters read): tools that ignore SSP parameter
    bindings (fmpy's ``simulate_ssp``, container builders) then still run the scenario. The
    bindings are written as well."""
    path = Path(path)
    if stop_time is not None:
        problems = check_stop_time(sc.start_time, stop_time, sc.step)
        if problems:
            raise ScenarioError(sc.source, problems)
    # one copy of each FMU file under resources/, names made unique if two differ; a project
    # FMU with parameters gets a copy of its own that starts from them (resources/<instance>.fmu)
    from mrm_cosim.cosim.scenario import _project_fmu_names

    project = _project_fmu_names()
    sources: dict[str, str] = {}
    files: dict[Path, str] = {}
    own: dict[str, tuple[Path, dict]] = {}  # archive name -> (FMU, start values)
    for name, c in sc.components.items():
        p = Path(c.fmu).resolve()
        if per_instance and c.parameters and p.name in project:
            arc = f"resources/{name}.fmu"
            own[arc] = (p, c.parameters)
            sources[name] = arc
            continue
        if p not in files:
            arc = f"resources/{p.name}"
            n = 2
            while arc in files.values() or arc in own:
                arc = f"resources/{p.stem}_{n}{p.suffix}"
                n += 1
            files[p] = arc
        sources[name] = files[p]
    ssd = build_ssd(sc, sources, algorithm=algorithm, stop_time=stop_time,
                    system_outputs=system_outputs)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".part")
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", ssd)
            for p, arc in files.items():
                z.write(p, arc, compress_type=zipfile.ZIP_STORED)
            for arc, (p, values) in own.items():
                z.writestr(zipfile.ZipInfo(arc), _with_start_values(p, values),
                           compress_type=zipfile.ZIP_STORED)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # never a stray .part
        raise
    return path


# ------------------------------------------------------------------ import


_EXTRACTED: list[str] = []


def cleanup_extracted() -> None:
    """Remove every temporary folder :func:`extract_ssp` made. Registered with :mod:`atexit`;
    a host that leaves through ``os._exit`` (which skips atexit) calls it first."""
    while _EXTRACTED:
        shutil.rmtree(_EXTRACTED.pop(), ignore_errors=True)


_cleanup = cleanup_extracted  # the former name
atexit.register(cleanup_extracted)


def extract_ssp(path: str | Path, dest: str | Path | None = None) -> Path:
    """Unpack an SSP archive (into a temporary folder removed at exit unless ``dest``);
    returns the folder holding ``SystemStructure.ssd``."""
    if dest is None:
        dest = tempfile.mkdtemp(prefix="mrm-ssp-")
        _EXTRACTED.append(dest)
    dest = Path(dest)
    with zipfile.ZipFile(path) as z:
        z.extractall(dest)
    return dest


def drop_system_connections(ssd: Path) -> None:
    """Rewrite an extracted ``SystemStructure.ssd`` without connections to or from the
    system's own connectors, for libcosim (see :func:`build_ssd`)."""
    tree = ET.parse(ssd)
    for cons in tree.getroot().iter(_q("ssd:Connections")):
        for c in list(cons):
            if not c.get("startElement") or not c.get("endElement"):
                cons.remove(c)
    tree.write(ssd, encoding="utf-8", xml_declaration=True)


def _drop(folder: Path) -> None:
    """Remove ``folder`` now if :func:`extract_ssp` made it (a refused archive)."""
    if str(folder) in _EXTRACTED:
        _EXTRACTED.remove(str(folder))
        shutil.rmtree(folder, ignore_errors=True)


def _float(text: str | None, what: str, problems: list[str]) -> float | None:
    """``text`` as a finite float, or None with a problem naming ``what``."""
    try:
        v = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        problems.append(f"{what} = {text!r} is not a number")
        return None
    if not math.isfinite(v):
        problems.append(f"{what} = {text!r} is not a finite number")
        return None
    return v


def _params(pset: ET.Element, where: str, problems: list[str]) -> dict[str, float | int | bool]:
    out: dict[str, float | int | bool] = {}
    for p in pset.iter(_q("ssv:Parameter")):
        name = p.get("name", "")
        what = f"{where} parameter {name}"
        e = p.find(_q("ssv:Real"))
        if e is not None:
            v = _float(e.get("value"), what, problems)
            if v is not None:
                out[name] = v
        e = p.find(_q("ssv:Integer"))
        if e is not None:
            try:
                out[name] = int(e.get("value", "").strip())
            except ValueError:
                problems.append(f"{what} = {e.get('value')!r} is not an integer")
        e = p.find(_q("ssv:Boolean"))
        if e is not None:
            b = (e.get("value") or "").strip().lower()
            if b not in ("true", "false", "1", "0"):
                problems.append(f"{what} = {e.get('value')!r} is not a boolean")
            else:
                out[name] = b in ("true", "1")
    return out


def load_ssp(path: str | Path, *, step: float | None = None) -> Scenario:
    """A :class:`Scenario` from an SSP archive (``.ssp``) or an extracted folder.

    The step comes from ``step``, else the OSP ``FixedStepAlgorithm`` annotation, else the
    ``mrm-cosim`` annotation; what is recorded from the ``mrm-cosim`` annotation, else every
    connected output. Inputs without connection or value keep their start values."""
    src = Path(path)
    if not src.exists():
        raise ScenarioError(str(src), [f"no SSP at {src}"])
    if not src.is_dir():
        # the archive's own problems are named here, not as a missing file in a temp folder
        try:
            with zipfile.ZipFile(src) as z:
                names = set(z.namelist())
                bad = z.testzip()
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            raise ScenarioError(str(src), [f"not a readable SSP (zip) archive, truncated or "
                                           f"damaged? ({exc})"]) from None
        if bad is not None:
            raise ScenarioError(str(src), [f"damaged SSP archive: member {bad!r} fails its "
                                           "CRC check (truncated?)"])
        if "SystemStructure.ssd" not in names:
            raise ScenarioError(str(src), ["the archive has no SystemStructure.ssd at its top "
                                           "level: not an SSP"])
    elif not (src / "SystemStructure.ssd").is_file():
        raise ScenarioError(str(src), ["the folder has no SystemStructure.ssd: not an SSP"])
    folder = src if src.is_dir() else None
    try:
        folder = src if src.is_dir() else extract_ssp(src)
        sc = _read_ssd(src, folder, step)
        sc.extracted = None if src.is_dir() else folder
    except ScenarioError:
        if folder is not None:
            _drop(folder)
        raise
    except (zipfile.BadZipFile, ET.ParseError, OSError, EOFError) as exc:
        if folder is not None:
            _drop(folder)
        raise ScenarioError(str(src), [f"not a readable SSP archive: {exc}"]) from None
    return sc


def _read_ssd(src: Path, folder: Path, step: float | None) -> Scenario:
    problems: list[str] = []
    root = ET.parse(folder / "SystemStructure.ssd").getroot()
    system = root.find(_q("ssd:System"))
    if system is None:
        raise ScenarioError(str(src), ["SystemStructure.ssd has no ssd:System"])
    comps: dict[str, Component] = {}
    every_hint: dict[str, float] = {}
    for c in system.iter(_q("ssd:Component")):
        name = c.get("name", "")
        source = c.get("source", "")
        fmu = (folder / source) if source else None
        if fmu is None or not fmu.is_file():
            problems.append(f"component {name}: FMU {source!r} not found in the archive")
            continue
        params: dict[str, float | int | bool] = {}
        for pb in c.iter(_q("ssd:ParameterBinding")):
            ref = pb.get("source")
            if ref:
                f = folder / ref
                if not f.is_file():
                    problems.append(f"component {name}: parameter file {ref!r} not found")
                    continue
                params.update(_params(ET.parse(f).getroot(), f"component {name}:", problems))
            else:
                for ps in pb.iter(_q("ssv:ParameterSet")):
                    params.update(_params(ps, f"component {name}:", problems))
                    break
        for an in c.iter(_q("ssc:Annotation")):
            hint = an.find(_q("osp:StepSizeHint"))
            if an.get("type") == OSP_TYPE and hint is not None:
                v = _float(hint.get("value"), f"component {name}: osp:StepSizeHint",
                           problems)
                if v is not None and v > 0:
                    every_hint[name] = v
                elif v is not None:
                    problems.append(f"component {name}: osp:StepSizeHint = {v!r} is not > 0")
        comps[name] = Component(name, fmu, params)
    conns = []
    to_system: list[tuple[str, str]] = []
    for c in system.iter(_q("ssd:Connection")):
        # (not ``src``: that is the archive's path, which the error messages name)
        start_el, dst = c.get("startElement", ""), c.get("endElement", "")
        if not dst:  # to a connector of the system: an output of the whole system
            if start_el:
                to_system.append((start_el, c.get("startConnector", "")))
            continue
        if not start_el:  # from a system input: nothing drives it, the FMU's start value holds
            continue
        conns.append(Connection(start_el, c.get("startConnector", ""), dst,
                                c.get("endConnector", "")))
    de = root.find(_q("ssd:DefaultExperiment"))
    start = 0.0
    if de is not None and de.get("startTime") is not None:
        start = _float(de.get("startTime"), "ssd:DefaultExperiment startTime", problems)
        start = 0.0 if start is None else start
    stop_text = de.get("stopTime") if de is not None else None
    osp_step = None
    mrm_exp = None
    record: list[tuple[str, str]] = []
    for an in root.iter(_q("ssc:Annotation")):
        if an.get("type") == OSP_TYPE:
            fs = an.find(f"{_q('osp:Algorithm')}/{_q('osp:FixedStepAlgorithm')}")
            if fs is not None:
                osp_step = _float(fs.get("baseStepSize"), "osp:FixedStepAlgorithm "
                                  "baseStepSize", problems)
                if osp_step is not None and not osp_step > 0:
                    problems.append(f"osp:FixedStepAlgorithm baseStepSize = {osp_step!r} is "
                                    "not a positive number of seconds")
                    osp_step = None
        elif an.get("type") == MRM_TYPE:
            mrm_exp = an.find(_q("mrm:Experiment"))
            for v in an.iter(_q("mrm:Variable")):
                ref = v.get("name") or ""
                if "." not in ref:
                    problems.append(f"mrm:Variable {ref!r} is not of the form instance.variable")
                    continue
                inst, var = ref.split(".", 1)
                record.append((inst, var))
    mrm_step = None
    if mrm_exp is not None and mrm_exp.get("step") is not None:
        mrm_step = _float(mrm_exp.get("step"), "mrm:Experiment step", problems)
    h = step or osp_step or mrm_step
    if h is None or not h > 0:
        if not any("baseStepSize" in q or "mrm:Experiment step" in q for q in problems):
            problems.append("no communication step: the SSP has no osp:FixedStepAlgorithm "
                            "baseStepSize (give one)")
        h = math.nan
    stop = start
    if stop_text is None:
        problems.append("ssd:DefaultExperiment has no stopTime")
    else:
        v = _float(stop_text, "ssd:DefaultExperiment stopTime", problems)
        if v is not None:
            stop = v
            problems += check_stop_time(start, stop, h, what="ssd:DefaultExperiment stopTime")
    for name, hint in every_hint.items():
        if name in comps:
            comps[name].every = max(1, round(hint / h)) if h > 0 else 1
    if not record:
        record = to_system or list(dict.fromkeys((c.src, c.out) for c in conns))
    algorithm = mrm_exp.get("algorithm", "jacobi") if mrm_exp is not None else "jacobi"
    order = (mrm_exp.get("order").split() if mrm_exp is not None and mrm_exp.get("order")
             else None)
    rec_every = 1
    if mrm_exp is not None:
        try:
            rec_every = int(mrm_exp.get("recordEvery", "1"))
        except ValueError:
            rec_every = 0
        if rec_every < 1:
            problems.append(f"mrm:Experiment recordEvery = {mrm_exp.get('recordEvery')!r} "
                            "must be an integer >= 1")
            rec_every = 1
    if problems:
        raise ScenarioError(str(src), problems)
    return Scenario(name=root.get("name") or src.stem, source=str(src), components=comps,
                    connections=conns, step=h, stop_time=float(stop), start_time=start,
                    algorithm=algorithm, order=order, record=record, record_every=rec_every,
                    description=system.get("description", ""), allow_unconnected=True)
