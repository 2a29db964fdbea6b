"""A native-host shim for the FMUs: a small C library of each FMU's own, in front of pythonfmu's.

pythonfmu's ``binaries/linux64/<id>.so`` does not link libpython. A host with Python (fmpy,
libcosimpy, ecospy) provides its symbols; a native host loading the library with local symbols,
as C tools do, gets "undefined symbol: _Py_NoneStruct". :func:`install_shim` renames pythonfmu's
binary to ``<id>_pythonfmu.so`` and puts in its place a library compiled from ``shim.c.in`` with
the system C compiler: it starts the Python that built the FMU when the host has none (see the
comment at the top of ``shim.c.in``), loads pythonfmu's binary, and forwards every FMI 2.0
co-simulation function to it.

The shim also gives the FMUs the FMI 2.0 error semantics that pythonfmu's binary cannot
(``docs/fmu_errors.md``): it keeps a registry of its live instances (a call on a freed or unknown
instance gets fmi2Error instead of a use-after-free), each instance's state (instantiated,
initialization mode, initialized, terminated, error), and a table of every variable's causality,
variability and ``initial`` taken from the FMU's ``modelDescription.xml`` at build time
(:func:`set_rules`), by which it refuses a forbidden ``fmi2Set*`` with fmi2Error before it reaches
Python. It hands pythonfmu a logger of its own: a message the Python slave logs with status
fmi2Error (``MrmSlave.fail``) turns the status of that call into fmi2Error and the instance into
the error state, in which ``fmi2DoStep`` returns fmi2Error without calling Python.

The forwarders are generated from the typedefs of ``fmi2FunctionTypes.h`` (the copy fmpy ships
in ``fmpy/c-code``); the shim includes ``fmi2Functions.h``, so the compiler checks every generated
definition against the standard's declaration.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

_TEMPLATE = Path(__file__).with_name("shim.c.in")

#: environment variables read by the shim at run time
ENV_LIBPYTHON = "MRM_COSIM_LIBPYTHON"
ENV_PYTHON = "MRM_COSIM_PYTHON"

#: the sections of fmi2FunctionTypes.h whose functions pythonfmu's binary exports
_SECTIONS = ("Types for Common Functions", "Types for Functions for FMI2 for Co-Simulation")
#: written by hand in the template (no instance, the function that loads the binary, or one
#: that changes the instance's state)
_HANDWRITTEN = {"fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2Instantiate", "fmi2FreeInstance",
                "fmi2SetDebugLogging", "fmi2EnterInitializationMode",
                "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset", "fmi2DoStep",
                "fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString",
                "fmi2GetReal", "fmi2GetBooleanStatus", "fmi2GetRealStatus",
                "fmi2SetupExperiment"}

#: the FMU-state functions: refused with fmi2Error (the FMUs declare canGetAndSetFMUstate and
#: canSerializeFMUstate false; pythonfmu's binary returns fmi2OK from them and restores nothing)
_FMU_STATE = {"fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
              "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate"}

_TYPEDEF = re.compile(r"typedef\s+([\w\s\*]+?)\s*\b(fmi2\w+)TYPE\s*\(([^)]*)\)\s*;", re.S)
_PARAM = re.compile(r"^(?P<type>.*?)(?P<name>\b[A-Za-z_]\w*)?\s*(?P<array>\[\s*\])?$", re.S)


@dataclass(frozen=True)
class Function:
    name: str  # e.g. fmi2DoStep
    result: str  # e.g. fmi2Status
    params: tuple[tuple[str, str], ...]  # (type, array suffix "" or "[]") for a0, a1, ...

    def definition(self) -> str:
        """A forwarder: the instance looked up in the registry (``enter``), NULL arrays and
        out-pointers refused (``null_argument``), the call made on pythonfmu's component, its
        status raised to fmi2Error if the slave logged an error (``leave``; these functions,
        getters and inquiries, do not enter the error state). An FMU-state function is refused
        (``not_supported``)."""
        if self.result != "fmi2Status" or not self.params or self.params[0][0] != "fmi2Component":
            raise ValueError(f"{self.name}: a forwarder needs an fmi2Component and an fmi2Status")
        args = ", ".join(f"{t} a{i}{arr}" for i, (t, arr) in enumerate(self.params))
        if self.name in _FMU_STATE:
            return (f"{self.result} {self.name}({args}) {{\n"
                    + "".join(f"  (void)a{i};\n" for i in range(1, len(self.params)))
                    + f"  return not_supported(a0, \"{self.name}\");\n}}\n")
        names = ", ".join(["r->c", *(f"a{i}" for i in range(1, len(self.params)))])
        return (f"{self.result} {self.name}({args}) {{\n"
                f"  inst *r = enter(a0, \"{self.name}\");\n"
                f"  if (!r || !p_{self.name}) return fmi2Error;\n"
                + self._null_checks()
                + f"  return leave(r, p_{self.name}({names}), \"{self.name}\", 0);\n}}\n")

    def _null_checks(self) -> str:
        """The tests that keep a NULL argument from pythonfmu's binary, which dereferences it:
        an out-pointer (``fmi2Real*``) always, an array when a size of the call is not 0 (FMI
        allows NULL arrays with nvr = 0). One branch per argument, not taken on the hot path."""
        sizes = [f"a{i}" for i, (t, arr) in enumerate(self.params) if t == "size_t" and not arr]
        any_size = " || ".join(sizes) or "1"
        out = []
        for i, (t, arr) in enumerate(self.params[1:], 1):
            if arr:
                cond = f"({any_size}) && !a{i}" if sizes else f"!a{i}"
            elif t.endswith("*"):
                cond = f"!a{i}"
            else:
                continue
            what = "an array" if arr else "an out-pointer"
            out.append(f"  if (__builtin_expect({cond}, 0))\n"
                       f"    return null_argument(r, \"{self.name}\", "
                       f"\"argument {i} ({what})\", 0);\n")
        return "".join(out)


def fmi2_header_dir() -> Path:
    """fmpy's ``c-code`` folder, with the FMI 2.0 headers."""
    import fmpy

    d = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (d / "fmi2FunctionTypes.h").is_file():
        raise FileNotFoundError(f"fmi2FunctionTypes.h not found in {d}")
    return d


def _param(text: str) -> tuple[str, str]:
    m = _PARAM.match(" ".join(text.split()))
    if m is None:
        raise ValueError(f"unparsed parameter {text!r}")
    typ, name, arr = m.group("type").strip(), m.group("name"), m.group("array") or ""
    if name and not typ.replace("const", "").replace("*", "").strip():
        typ = f"{typ} {name}".strip()  # a parameter without a name, such as "fmi2Byte[]"
    if not typ:
        raise ValueError(f"parameter without a type: {text!r}")
    return typ, "[]" if arr else ""


def parse_functions(header: Path) -> list[Function]:
    """The common and co-simulation functions declared in ``fmi2FunctionTypes.h``."""
    out: list[Function] = []
    for chunk in header.read_text().split("Types for ")[1:]:
        title, _, body = chunk.partition("\n")
        if f"Types for {title.strip()}" not in _SECTIONS:
            continue
        for result, name, params in _TYPEDEF.findall(re.sub(r"/\*.*?\*/", " ", body, flags=re.S)):
            ps = [] if params.strip() in ("", "void") else [_param(p) for p in params.split(",")]
            out.append(Function(name, " ".join(result.split()), tuple(ps)))
    if not {"fmi2Instantiate", "fmi2DoStep", "fmi2GetReal"} <= {f.name for f in out}:
        raise ValueError(f"{header}: the FMI 2.0 common and co-simulation typedefs not found")
    return out


def libpython() -> str | None:
    """The shared libpython of the running Python (the one that builds the FMUs), or None if
    this Python has none (a statically linked interpreter)."""
    libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    if not libdir or not soname or not soname.endswith(tuple(f".so{s}" for s in ("", ".1.0"))):
        return None
    for d in (libdir, sysconfig.get_config_var("LIBPL") or "", "/usr/lib64", "/usr/lib"):
        if d and (Path(d) / soname).is_file():
            return str(Path(d) / soname)
    return None


# when a variable may be set (FMI 2.0, 4.2.4, the table of the co-simulation state machine)
MAY_INSTANTIATED, MAY_INIT, MAY_STEP = 1, 2, 4
_TYPES = ("Real", "Integer", "Boolean", "String")
_WHAT = {"output": "an output", "local": "a local variable", "independent": "the independent "
         "variable", "calculatedParameter": "a calculated parameter"}


def set_rules(model_description: bytes | str) -> dict[str, list[tuple[int, int, str]]]:
    """When the host may set each variable of ``modelDescription.xml``: for each FMI type,
    ``(value reference, MAY_* flags, "<name> is <what>")`` (FMI 2.0 co-simulation: before and
    in initialization mode a non-constant variable with ``initial`` exact, and approx before it;
    an input at any time; after initialization only inputs and tunable parameters), except that
    an output is never set (it is the FMU's to compute, whatever its ``initial``).
    Enumerations are Integers."""
    from xml.etree import ElementTree as ET

    root = ET.fromstring(model_description)
    out: dict[str, list[tuple[int, int, str]]] = {t: [] for t in _TYPES}
    for sv in root.iter("ScalarVariable"):
        kind = next((c.tag for c in sv if c.tag in (*_TYPES, "Enumeration")), None)
        if kind is None:
            continue
        name, vr = sv.get("name", "?"), int(sv.get("valueReference", "-1"))
        causality = sv.get("causality", "local")
        variability = sv.get("variability", "continuous")
        default = "exact" if causality == "parameter" else "calculated"
        initial = sv.get("initial", default)
        if variability == "constant":
            flags, what = 0, "a constant"
        elif causality == "input":
            flags, what = MAY_INSTANTIATED | MAY_INIT | MAY_STEP, "an input"
        elif causality in ("independent", "output"):
            # an output is computed by the FMU: its value is never the host's to set (the
            # project's outputs are declared initial="exact" only for fmpy's validation,
            # pythonfmu issue 193; their start values are not inputs of the models, a set
            # value would be dropped: docs/fmu_errors.md)
            flags, what = 0, _WHAT[causality]
        else:
            flags = {"exact": MAY_INSTANTIATED | MAY_INIT, "approx": MAY_INSTANTIATED}.get(
                initial, 0)
            if causality == "parameter" and variability == "tunable":
                flags |= MAY_STEP
            what = (f"a {variability} parameter" if causality == "parameter"
                    else _WHAT.get(causality, f"a {causality} variable"))
            if not flags & MAY_INIT:
                what += f" (initial = {initial})"
        if vr >= 0:
            kind = "Integer" if kind == "Enumeration" else kind
            out[kind].append((vr, flags, f"{name} is {what}"))
    return out


#: above this value reference a type's table is left out (the shim then lets Python decide)
_MAX_TABLE_VR = 1 << 16


def _c_tables(rules: dict[str, list[tuple[int, int, str]]], c_str: Callable[[str], str]) -> str:
    lines = []
    for kind in _TYPES:
        rows = [r for r in rules.get(kind, []) if r[0] < _MAX_TABLE_VR]
        n = max((r[0] for r in rows), default=-1) + 1
        if not rows:
            lines.append(f"static const var_rule *const RULES_{kind.upper()} = NULL;")
        else:
            body = ",\n".join(f'  [{vr}] = {{{flags | 8}, "{c_str(why)}"}}'
                               for vr, flags, why in sorted(rows))
            lines.append(f"static const var_rule RULES_{kind.upper()}[{n}] = {{\n{body}\n}};")
        lines.append(f"#define N_{kind.upper()} {n}u")
    return "\n".join(lines)


def buffer_layout(model_description: bytes | str) -> list[tuple[int, bool]]:
    """The Real ports the shim serves from its value buffer (``docs/native_hosts.md``, "The
    value buffer"): ``(value reference, is an input)`` of every Real variable with causality
    input or output, sorted by value reference; slot ``i`` of the buffer holds the ``i``-th.
    The Python slave (:func:`mrm_cosim.fmi.slave.attach_buffer`) checks the same list before it
    accepts the buffer."""
    from xml.etree import ElementTree as ET

    out = []
    for sv in ET.fromstring(model_description).iter("ScalarVariable"):
        causality = sv.get("causality", "local")
        vr = int(sv.get("valueReference", "-1"))
        if (causality in ("input", "output") and any(c.tag == "Real" for c in sv)
                and 0 <= vr < _MAX_TABLE_VR):
            out.append((vr, causality == "input"))
    return sorted(out)


def _c_buffer(layout: list[tuple[int, bool]]) -> str:
    """The buffer's tables: its size, the value reference and direction of each slot, and the
    slot of each Real value reference (``BUF_SLOT[vr] - 1``; 0: not in the buffer)."""
    n = len(layout)
    if not n:
        return ("#define N_BUF 0u\n#define N_BUF_SLOT 0u\n"
                "static const fmi2ValueReference *const BUF_VRS = NULL;\n"
                "static const unsigned char *const BUF_INPUT = NULL;\n"
                "static const unsigned int *const BUF_SLOT = NULL;")
    top = layout[-1][0] + 1
    vrs = ", ".join(str(vr) for vr, _ in layout)
    ins = ", ".join("1" if is_in else "0" for _, is_in in layout)
    slots = ", ".join(f"[{vr}] = {i + 1}" for i, (vr, _) in enumerate(layout))
    return (f"#define N_BUF {n}u\n#define N_BUF_SLOT {top}u\n"
            f"static const fmi2ValueReference BUF_VRS[{n}] = {{{vrs}}};\n"
            f"static const unsigned char BUF_INPUT[{n}] = {{{ins}}};\n"
            f"static const unsigned int BUF_SLOT[{top}] = {{{slots}}};")


def generate(real_library: str, libpython_path: str, python_executable: str,
             header_dir: Path | None = None, model_description: bytes | str | None = None) -> str:
    """The C source of the shim of one FMU (``model_description``: the FMU's
    ``modelDescription.xml``, for the rules of ``fmi2Set*``; None: no variable is refused)."""
    header_dir = header_dir or fmi2_header_dir()
    funcs = parse_functions(header_dir / "fmi2FunctionTypes.h")
    template = _TEMPLATE.read_text()

    def c_str(s: str) -> str:
        out = []
        for b in s.encode("utf-8", "surrogateescape"):
            ch = chr(b)
            out.append("\\" + ch if ch in '\\"' else ch if 32 <= b < 127 else f"\\{b:03o}")
        return "".join(out)

    def c_msg(s: str) -> str:
        return c_str(s.replace("%", "_"))  # the shim's messages are the logger's format

    subs = {
        "@POINTERS@": "\n".join(f"static {f.name}TYPE *p_{f.name};" for f in funcs),
        "@RESOLVE@": "\n".join(f'  p_{f.name} = ({f.name}TYPE *)dlsym(real, "{f.name}");'
                               for f in funcs),
        "@FORWARDERS@": "\n".join(f.definition() for f in funcs if f.name not in _HANDWRITTEN),
        "@SET_RULES@": _c_tables(set_rules(model_description) if model_description else {},
                                 c_msg),
        "@BUFFER@": _c_buffer(buffer_layout(model_description) if model_description else []),
        "@REAL_LIBRARY@": c_str(real_library),
        "@LIBPYTHON@": c_str(libpython_path),
        "@PYTHON_EXECUTABLE@": c_str(python_executable),
        "@ENV_LIBPYTHON@": ENV_LIBPYTHON,
        "@ENV_PYTHON@": ENV_PYTHON,
    }
    for k, v in subs.items():
        template = template.replace(k, v)
    return template


def c_compiler() -> str | None:
    """``$CC``, else ``cc``, ``gcc`` or ``clang`` on the PATH; None if there is none."""
    cc = os.environ.get("CC")
    if cc and shutil.which(cc.split()[0]):
        return cc
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return name
    return None


def compile_shim(real_library: str, out: Path, cc: str | None = None,
                 model_description: bytes | str | None = None) -> Path:
    """Compile the shim that forwards to ``real_library`` (a file name in the same folder) into
    ``out``, with the ``fmi2Set*`` rules of ``model_description`` (see :func:`generate`).
    Raises RuntimeError without a compiler or a shared libpython, or if compilation fails."""
    cc = cc or c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler (set CC, or install cc/gcc/clang)")
    lib = libpython()
    if lib is None:
        raise RuntimeError(f"{sys.executable} has no shared libpython (LIBDIR/INSTSONAME)")
    try:
        header_dir = fmi2_header_dir()
    except (ImportError, FileNotFoundError) as exc:
        raise RuntimeError(f"the FMI 2.0 headers are missing: {exc}") from exc
    if not _TEMPLATE.is_file():
        raise RuntimeError(f"the shim source {_TEMPLATE} is missing: reinstall mrm-cosim")
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "shim.c"
        src.write_text(generate(real_library, lib, sys.executable, header_dir, model_description))
        cmd = [*cc.split(), "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-Wall",
               "-I", str(header_dir), "-o", str(out), str(src), "-ldl", "-lpthread", "-lm"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stdout}{r.stderr}")
    return out
