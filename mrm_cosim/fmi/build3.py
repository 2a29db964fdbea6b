"""Build the FMI 3.0 co-simulation FMUs with pythonfmu3 (``mrm-cosim build --fmi 3``).

The adapter scripts of ``fmus/`` are the FMI 2 ones: :func:`fmi3_script` derives each FMI 3.0
script from its FMI 2 source at build time (two lines change), so that the ports, the
adapters' code and their docstrings exist once. pythonfmu3 writes units itself
(:func:`mrm_cosim.fmi.slave3.declare`), so no rewrite of the model description follows; the
native-host shim of the FMI 2 build (``mrm_cosim.fmi.native``) is FMI 2 only and not added.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

_FMI2_IMPORT = "from mrm_cosim.fmi.slave import MrmSlave, declare\n"
_FMI3_IMPORT = "from mrm_cosim.fmi.slave3 import Fmi3Slave, MrmSlave3 as MrmSlave, declare\n"


def fmi3_script(source: str, class_name: str) -> str:
    """The FMI 3.0 adapter script of the FMI 2 adapter script ``source`` defining ``class_name``.

    Two lines change: the import of ``MrmSlave`` and ``declare`` (now
    :class:`mrm_cosim.fmi.slave3.MrmSlave3` and :func:`mrm_cosim.fmi.slave3.declare`), and the
    class line, which also names ``Fmi3Slave`` because pythonfmu3's builder and binary find the
    class by a regular expression on the source text (``class X(... Fmi3Slave ...):``).
    Everything else an adapter calls on its base exists in both base classes. ValueError if
    the script does not have exactly one of each line.
    """
    head = f"class {class_name}(MrmSlave):\n"
    if source.count(_FMI2_IMPORT) != 1 or source.count(head) != 1:
        raise ValueError(f"{class_name}: an adapter script must contain "
                         f"{_FMI2_IMPORT.strip()!r} and {head.strip()!r} once each to be built "
                         "as FMI 3.0")
    out = source.replace(_FMI2_IMPORT, _FMI3_IMPORT).replace(
        head, f"class {class_name}(MrmSlave, Fmi3Slave):\n")
    return f"# FMI 3.0 adapter generated from the FMI 2 one by {__name__}.fmi3_script\n{out}"


def build_fmu3(src: Path, class_name: str, out: Path,
               resources: list[Path] | None = None) -> Path:
    """Build the FMI 3.0 FMU of the FMI 2 adapter script ``src`` into ``out``; ``resources``
    are files the FMU carries in its ``resources/`` folder (the arm file of ``--arm``)."""
    from pythonfmu3 import FmuBuilder

    script = fmi3_script(src.read_text(encoding="utf-8"), class_name)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        # a module name of its own: pythonfmu's and pythonfmu3's binaries import the script by
        # its module name, and a host that loads the FMI 2 and the FMI 3 FMU of a component in
        # one process would otherwise get the first one's module (sys.modules) for both
        gen = Path(tmp) / "src" / f"{src.stem}_fmi3.py"
        gen.parent.mkdir()
        gen.write_text(script, encoding="utf-8")
        # pythonfmu3 0.3.4 writes canHandleVariableCommunicationStepSize="false" unless it is
        # given (its to_xml takes the value of another option); the FMI 2 FMUs declare true
        path = FmuBuilder.build_FMU(gen, dest=Path(tmp) / "fmu",
                                    project_files=resources or [],
                                    canHandleVariableCommunicationStepSize=True)
        target = out / Path(path).name
        shutil.move(str(path), target)
    return target
