"""Build every FMU of the project with pythonfmu, then add the units of the port tables.

``build_all(out)`` writes ``MRMPlant.fmu`` (and the other components' FMUs) into ``out``. The
FMUs import ``mrm_cosim`` at run time: the host needs a Python with this project installed.
pythonfmu writes no units, so the model description is rewritten with a ``UnitDefinitions``
section and a ``unit`` on every Real variable (taken from the ``[unit]`` that ``declare`` puts at
the end of each description). With a C compiler present, each FMU gets a native-host shim as its
Linux binary (:func:`add_native_shim`, ``mrm_cosim.fmi.native``, ``docs/native_hosts.md``).
``fmi_version=3`` builds FMI 3.0 FMUs with pythonfmu3 instead (:mod:`mrm_cosim.fmi.build3`,
``docs/fmi_versions.md``).
"""

from __future__ import annotations

import importlib.util
import re
import shutil
import tempfile
import warnings
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

#: script in fmus/ -> model identifier (the pythonfmu class name)
FMU_SCRIPTS: dict[str, str] = {
    "mrm_plant.py": "MRMPlant",
    "rarkf_estimator.py": "RarkfEstimator",
    "decentralized_controller.py": "DecentralizedController",
    "trajectory_generator.py": "TrajectoryGenerator",
}


def fmus_dir() -> Path:
    """The FMU adapter scripts: ``fmus/`` of the checkout this package runs from, else the
    copy a plain install carries as ``mrm_cosim.fmu_scripts`` (``pyproject.toml``)."""
    d = Path(__file__).resolve().parents[2] / "fmus"
    if (d / next(iter(FMU_SCRIPTS))).is_file():
        return d
    spec = importlib.util.find_spec("mrm_cosim.fmu_scripts")
    if spec is not None and spec.submodule_search_locations:
        d = Path(next(iter(spec.submodule_search_locations)))
        if all((d / s).is_file() for s in FMU_SCRIPTS):
            return d
    raise FileNotFoundError(f"FMU adapter scripts not found (neither {d} nor the installed "
                            "mrm_cosim.fmu_scripts): reinstall mrm-cosim")


_UNIT_RE = re.compile(r"\s*\[([^\]]+)\]$")


def add_units(fmu: Path) -> None:
    """Rewrite ``modelDescription.xml`` inside ``fmu`` with units (see module doc)."""
    with zipfile.ZipFile(fmu) as z:
        members = {n: z.read(n) for n in z.namelist()}
    root = ET.fromstring(members["modelDescription.xml"])
    units: list[str] = []
    for sv in root.iter("ScalarVariable"):
        m = _UNIT_RE.search(sv.get("description", ""))
        real = sv.find("Real")
        if m and real is not None and m.group(1) not in ("1", ""):
            real.set("unit", m.group(1))
            if m.group(1) not in units:
                units.append(m.group(1))
    if units:
        ud = ET.Element("UnitDefinitions")
        for u in units:
            ET.SubElement(ud, "Unit", name=u)
        children = list(root)
        pos = next((i + 1 for i, c in enumerate(children) if c.tag == "CoSimulation"), 0)
        root.insert(pos, ud)
    members["modelDescription.xml"] = ET.tostring(root, encoding="utf-8", xml_declaration=True)
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    tmp.replace(fmu)


def add_native_shim(fmu: Path) -> bool:
    """Make ``binaries/linux64/<id>.so`` of ``fmu`` the native-host shim of
    :mod:`mrm_cosim.fmi.native`, pythonfmu's binary renamed beside it as ``<id>_pythonfmu.so``.
    Without a C compiler or a shared libpython the FMU keeps pythonfmu's binary, with a warning
    (Python hosts run it as before; native hosts need a preload of libpython). Returns whether
    the shim was added."""
    from mrm_cosim.fmi import native

    with zipfile.ZipFile(fmu) as z:
        members = {n: z.read(n) for n in z.namelist()}
    ident = ET.fromstring(members["modelDescription.xml"]).find("CoSimulation").get(
        "modelIdentifier")
    so, real = f"binaries/linux64/{ident}.so", f"{ident}_pythonfmu.so"
    if so not in members:
        return False
    with tempfile.TemporaryDirectory() as tmp:
        try:
            shim = native.compile_shim(real, Path(tmp) / f"{ident}.so",
                                       model_description=members["modelDescription.xml"])
        except RuntimeError as exc:
            warnings.warn(f"{fmu.name}: no native-host shim ({exc}); the FMU keeps pythonfmu's "
                          "binary, which a host without Python loads only with libpython "
                          "preloaded (docs/native_hosts.md)", stacklevel=2)
            return False
        members[f"binaries/linux64/{real}"] = members[so]
        members[so] = shim.read_bytes()
    tmp_fmu = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    tmp_fmu.replace(fmu)
    return True


#: the FMI versions :func:`build_all` can write (3: pythonfmu3, :mod:`mrm_cosim.fmi.build3`)
FMI_VERSIONS = (2, 3)


def _check_version(fmi_version: object) -> None:
    from mrm_cosim.params import ParameterError

    if fmi_version not in FMI_VERSIONS:
        raise ParameterError(f"fmi_version = {fmi_version!r}: must be one of {FMI_VERSIONS}")


def build_fmu(script: str, out: Path, native_shim: bool = True,
              resources: list[Path] | None = None, fmi_version: int = 2) -> Path:
    """Build one adapter script into ``out``; ``resources`` are files the FMU carries in its
    ``resources/`` folder."""
    from pythonfmu.builder import FmuBuilder

    _check_version(fmi_version)
    src = fmus_dir() / script  # before the folder is made: nothing left behind on failure
    if fmi_version == 3:
        from mrm_cosim.fmi.build3 import build_fmu3

        return build_fmu3(src, FMU_SCRIPTS[script], Path(out), resources or [])
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = FmuBuilder.build_FMU(src, dest=tmp, project_files=resources or [])
        target = out / Path(path).name
        shutil.move(str(path), target)
    add_units(target)
    if native_shim:
        add_native_shim(target)
    return target


#: the adapter scripts whose FMU is built for an arm file (it travels in their resources)
ARM_SCRIPTS: tuple[str, ...] = ("mrm_plant.py", "trajectory_generator.py")


def _build_for_arm(script: str, arm_file: str | Path, out: str | Path, native_shim: bool,
                   fmi_version: int) -> Path:
    """Build ``script`` with ``arm_file`` in its resources as ``arm.toml`` (checked first)."""
    from mrm_cosim.arm import load_arm
    from mrm_cosim.plant.arm_stepper import ARM_RESOURCE

    load_arm(arm_file)
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / ARM_RESOURCE
        shutil.copyfile(arm_file, copy)
        return build_fmu(script, Path(out), native_shim, resources=[copy],
                         fmi_version=fmi_version)


def build_plant_for_arm(arm_file: str | Path, out: str | Path = "build/fmus",
                        native_shim: bool = True, fmi_version: int = 2) -> Path:
    """Build ``MRMPlant.fmu`` for the arm of ``arm_file`` (docs/arm_file.md) into ``out``: the
    file goes into the FMU's resources as ``arm.toml``, where the adapter reads it. The file is
    checked first (:func:`mrm_cosim.arm.load_arm` raises ParameterError listing every problem),
    so nothing is built from a bad one."""
    return _build_for_arm("mrm_plant.py", arm_file, out, native_shim, fmi_version)


def build_trajectory_for_arm(arm_file: str | Path, out: str | Path = "build/fmus",
                             native_shim: bool = True, fmi_version: int = 2) -> Path:
    """Build ``TrajectoryGenerator.fmu`` with the joint count of the arm of ``arm_file``
    (``q_d_i, q_d_dot_i, q_d_ddot_i`` and the fields of
    :func:`mrm_cosim.trajectory.trajectory_params` for i = 1..N), as
    :func:`build_plant_for_arm` does for the plant."""
    return _build_for_arm("trajectory_generator.py", arm_file, out, native_shim, fmi_version)


def build_all(out: str | Path = "build/fmus", native_shim: bool = True,
              arm_file: str | Path | None = None, fmi_version: int = 2) -> list[Path]:
    """Build every FMU of :data:`FMU_SCRIPTS` into ``out``; returns their paths. ``native_shim``
    adds the native-host shim (:func:`add_native_shim`) when a C compiler is present (FMI 2
    only). With ``arm_file`` the plant and the trajectory generator are that arm's
    (:data:`ARM_SCRIPTS`, :func:`build_plant_for_arm`, :func:`build_trajectory_for_arm`); the
    estimator and the controller are per joint and do not depend on it.
    ``fmi_version=3`` builds FMI 3.0 FMUs with pythonfmu3 (``docs/fmi_versions.md``)."""
    _check_version(fmi_version)
    out = Path(out)
    if arm_file is not None:
        from mrm_cosim.arm import load_arm

        load_arm(arm_file)  # refused before anything is built
    return [_build_for_arm(script, arm_file, out, native_shim, fmi_version)
            if arm_file is not None and script in ARM_SCRIPTS
            else build_fmu(script, out, native_shim, fmi_version=fmi_version)
            for script in FMU_SCRIPTS]
