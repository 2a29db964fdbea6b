"""Every FMU in a native host: a C program of the project's own (``tests/native/host.c``) with no
Python in it, loading the FMU's binary with ``dlopen(RTLD_NOW | RTLD_LOCAL)`` as C tools do, with
no ``LD_PRELOAD``. It instantiates with the resources URI, initializes, does 1000 steps, reads
every Real output, terminates, frees and returns from ``main``; the process must exit with 0
(it exits through every library's destructors) and the outputs must equal fmpy's run of the same
FMU. See ``docs/native_hosts.md``.
"""

from __future__ import annotations

import math
import os
import subprocess
import zipfile
from pathlib import Path

import fmpy
import pytest

from mrm_cosim.fmi.build import FMU_SCRIPTS
from mrm_cosim.fmi.native import c_compiler, fmi2_header_dir

REPO = Path(__file__).resolve().parents[1]
STEPS, H = 1000, 1e-3


def _compile(name: str, out: Path) -> Path:
    cc = c_compiler()
    assert cc, "no C compiler (cc, gcc or clang, or $CC): the native host cannot be built"
    exe = out / name
    r = subprocess.run([*cc.split(), "-O1", "-Wall", "-I", str(fmi2_header_dir()), "-o", str(exe),
                        str(REPO / "tests" / "native" / f"{name}.c"), "-ldl"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    return exe


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    return _compile("host", tmp_path_factory.mktemp("native"))


def _native_env() -> dict[str, str]:
    """The environment of a user's shell: no preload. PYTHONPATH puts this checkout first, for
    the interpreter the FMU starts (a host's PYTHONPATH is its users')."""
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONHOME")}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    return env


def test_the_fmu_binary_is_the_shim(fmu_dir):
    for ident in FMU_SCRIPTS.values():
        with zipfile.ZipFile(fmu_dir / f"{ident}.fmu") as z:
            names = set(z.namelist())
        assert {f"binaries/linux64/{ident}.so",
                f"binaries/linux64/{ident}_pythonfmu.so"} <= names, ident


@pytest.mark.parametrize("ident", list(FMU_SCRIPTS.values()))
def test_native_host_loads_steps_and_exits_cleanly(ident, host, fmu_dir, tmp_path):
    fmu = str(fmu_dir / f"{ident}.fmu")
    md = fmpy.read_model_description(fmu)
    outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    assert outputs, ident
    d = Path(fmpy.extract(fmu, unzipdir=tmp_path / "fmu"))
    so = d / "binaries" / "linux64" / f"{ident}.so"
    r = subprocess.run([str(host), str(so), md.guid, (d / "resources").as_uri(), str(STEPS),
                        repr(H), *(str(v.valueReference) for v in outputs)],
                       capture_output=True, text=True, timeout=600, env=_native_env())
    assert r.returncode == 0, f"rc {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    assert r.stdout.splitlines()[-1] == "done", r.stdout[-3000:]
    got = {int(w[1]): float(w[2]) for w in (x.split() for x in r.stdout.splitlines())
           if w[:1] == ["value"]}
    assert len(got) == len(outputs)

    ref = fmpy.simulate_fmu(fmu, stop_time=STEPS * H, output_interval=H)
    assert len(ref) == STEPS + 1
    for v in outputs:
        want = float(ref[v.name][-1])
        assert math.isfinite(got[v.valueReference]), v.name
        assert got[v.valueReference] == pytest.approx(want, rel=1e-12, abs=1e-12), v.name


def test_every_fmu_in_one_native_process(fmu_dir, tmp_path):
    """The four FMUs in one native host, as a C master has them: the first starts Python, the
    others find it; 500 steps each, then a clean exit."""
    exe = _compile("multi_host", tmp_path)
    args = []
    for ident in FMU_SCRIPTS.values():
        fmu = str(fmu_dir / f"{ident}.fmu")
        d = Path(fmpy.extract(fmu, unzipdir=tmp_path / ident))
        args += [str(d / "binaries" / "linux64" / f"{ident}.so"),
                 fmpy.read_model_description(fmu).guid, (d / "resources").as_uri()]
    r = subprocess.run([str(exe), "500", repr(H), *args], capture_output=True, text=True,
                       timeout=600, env=_native_env())
    assert r.returncode == 0, f"rc {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    assert r.stdout.splitlines()[-1] == "done", r.stdout[-3000:]


def test_native_host_is_told_when_libpython_is_missing(host, fmu_dir, tmp_path):
    """A wrong libpython path (MRM_COSIM_LIBPYTHON) fails fmi2Instantiate with a log naming it
    and the variable, instead of an undefined symbol at dlopen."""
    ident = "TrajectoryGenerator"
    fmu = str(fmu_dir / f"{ident}.fmu")
    md = fmpy.read_model_description(fmu)
    d = Path(fmpy.extract(fmu, unzipdir=tmp_path / "fmu"))
    env = _native_env() | {"MRM_COSIM_LIBPYTHON": "/nonexistent/libpython3.so"}
    r = subprocess.run([str(host), str(d / "binaries" / "linux64" / f"{ident}.so"), md.guid,
                        (d / "resources").as_uri(), "1", repr(H), "0"],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 4, r.stdout + r.stderr  # instantiate failed
    assert "cannot load libpython /nonexistent/libpython3.so" in r.stdout, r.stdout
    assert "MRM_COSIM_LIBPYTHON" in r.stdout, r.stdout


def test_without_a_c_compiler_the_build_keeps_pythonfmus_binary_and_says_so(monkeypatch,
                                                                             tmp_path):
    from mrm_cosim.fmi import native
    from mrm_cosim.fmi.build import build_fmu

    monkeypatch.setattr(native, "c_compiler", lambda: None)
    with pytest.warns(UserWarning, match="no native-host shim .*no C compiler"):
        fmu = build_fmu("trajectory_generator.py", tmp_path)
    with zipfile.ZipFile(fmu) as z:
        names = set(z.namelist())
        binary = z.read("binaries/linux64/TrajectoryGenerator.so")
    assert "binaries/linux64/TrajectoryGenerator_pythonfmu.so" not in names
    assert b"_Py_NoneStruct" in binary  # pythonfmu's own, which needs libpython's symbols
