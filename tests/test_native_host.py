"""Every FMU in a native host: a C program of the project's own (``tests/native/host.c``) with no
Python in it, loading the FMU's binary with ``dlopen(RTLD_NOW | RTLD_LOCAL)`` as C tools do, with
no ``LD_PRELOAD``. It instantiates with the resources URI, initializes, does 1000 steps, reads
every Real output, terminates, frees and returns from ``main``; the process must exit with 0
(it exits through every library's destructors) and the outputs must equal fmpy's run of the same
FMU. See ``docs/native_hosts.md``.

``tests/native/fault_host.c`` runs the FMU error cases of issue 11 in such a host: the shim's
fmi2Error (a NaN input, a bad parameter, with logging on and off), refused sets (S3) and calls
after fmi2FreeInstance (C3); ``docs/fmu_errors.md``.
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


@pytest.mark.parametrize("ident", list(FMU_SCRIPTS.values()) + ["MRMPlant-example_6joint"])
def test_native_host_loads_steps_and_exits_cleanly(ident, host, fmu_dir, tmp_path, request):
    # the plant built from an arm file too (its steps are native steps in the shim)
    arm_fmus = request.getfixturevalue("arm_fmus") if "-" in ident else {}
    fmu = _fmu_of(ident, fmu_dir, arm_fmus)
    ident = ident.split("-")[0]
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


# --- FMU errors in a native host (docs/fmu_errors.md): fmi2Error, S3 and C3 from C ----------


@pytest.fixture(scope="module")
def fault_host(tmp_path_factory) -> Path:
    return _compile("fault_host", tmp_path_factory.mktemp("native_faults"))


def _run_faults(fault_host: Path, fmu_dir: Path, tmp_path: Path, ident: str, logging: bool,
                ops: list[str]) -> tuple[list[tuple[str, int, str]], list[str], str]:
    """Run ``ops`` (variable names in braces, see tests/native/fault_host.c) in the native
    host; returns (op, status, value) per call, the log lines, and stderr. The host must exit 0."""
    fmu = str(fmu_dir / f"{ident}.fmu")
    md = fmpy.read_model_description(fmu)
    d = Path(fmpy.extract(fmu, unzipdir=tmp_path / "fmu"))
    # the resources folder as a path and a URI, and an empty folder, for instat:
    (tmp_path / "empty").mkdir(exist_ok=True)
    vr = {v.name: v.valueReference for v in md.modelVariables} | {
        "_res": str(d / "resources"), "_res_uri": (d / "resources").as_uri(),
        "_empty_uri": (tmp_path / "empty").as_uri()}
    r = subprocess.run([str(fault_host), str(d / "binaries" / "linux64" / f"{ident}.so"),
                        md.guid, (d / "resources").as_uri(), str(int(logging)),
                        *(op.format(**vr) for op in ops)],
                       capture_output=True, text=True, timeout=300, env=_native_env())
    assert r.returncode == 0, f"rc {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    lines = r.stdout.splitlines()
    assert lines[-1] == "done", r.stdout[-3000:]
    calls = [(w[1], int(w[2]), w[3] if len(w) > 3 else "") for w in
             (x.split() for x in lines if x.startswith("call "))]
    assert len(calls) == len(ops), r.stdout
    return calls, [x for x in lines if x.startswith("log ")], r.stderr


def test_native_host_gets_fmi2error_refused_sets_and_survives_free_twice(fault_host, fmu_dir,
                                                                        tmp_path):
    """A NaN input: fmi2Error from doStep, the last outputs kept, fmi2Terminated; S3: setReal
    of m1 and setInteger of n_sub refused with fmi2Error, nothing changed; fmi2Reset leaves the
    error state; C3: a second fmi2FreeInstance and calls after free are refused on stderr."""
    ops = ["inst", "setup", "enter", "exit", "setr:{tau_cmd_1}:0.01", "step:0:0.001",
           "getr:{q_1}", "setr:{tau_cmd_1}:nan", "step:0.001:0.001", "step:0.002:0.001",
           "getr:{q_1}", "terminated", "getr:{m1}", "setr:{m1}:5", "getr:{m1}",
           "seti:{n_sub}:2", "geti:{n_sub}", "term", "reset", "setup", "enter", "exit",
           "step:0:0.001", "free", "free", "step:0.001:0.001", "getr:{q_1}"]
    calls, logs, stderr = _run_faults(fault_host, fmu_dir, tmp_path, "MRMPlant", True, ops)
    assert [s for _, s, _ in calls] == [0] * 8 + [3, 3, 0, 0, 0, 3, 0, 3] + [0] * 9 + [3, 3]
    assert calls[10][2] == calls[6][2] and math.isfinite(float(calls[6][2]))  # last outputs
    assert calls[11][2] == "1"  # fmi2Terminated
    assert calls[14][2] == calls[12][2] != "5"
    errors = [x for x in logs if x.startswith("log [3] logStatusError: ")]
    assert len(errors) == 4 and "input tau_cmd is not finite" in errors[0], logs
    assert "fmi2DoStep at t = 0.002 s in the error state since: input tau_cmd" in errors[1]
    assert "fmi2SetReal refused after initialization: m1 is a fixed parameter" in errors[2]
    assert "fmi2SetInteger refused after initialization: n_sub is a fixed parameter" in errors[3]
    told = [x for x in stderr.splitlines() if "not a live instance" in x]
    assert [x.split(" on ")[0] for x in told] == ["mrm-cosim FMU shim: fmi2FreeInstance",
                                                  "mrm-cosim FMU shim: fmi2DoStep",
                                                  "mrm-cosim FMU shim: fmi2GetReal"], stderr


@pytest.mark.parametrize("logging", [True, False])
def test_native_host_bad_parameter_is_fmi2error_with_or_without_logging(logging, fault_host,
                                                                        fmu_dir, tmp_path):
    """m1 = -1: fmi2ExitInitializationMode returns fmi2Error whether logging is on or off (the
    shim keeps pythonfmu's logger on and passes on only what the host asked for)."""
    ops = ["inst", "setup", "enter", "setr:{m1}:-1", "exit", "step:0:0.001", "terminated",
           "term", "free"]
    calls, logs, _ = _run_faults(fault_host, fmu_dir, tmp_path, "MRMPlant", logging, ops)
    assert [s for _, s, _ in calls] == [0, 0, 0, 0, 3, 3, 0, 0, 0]
    if logging:
        assert len(logs) == 2 and "parameter m1 = -1" in logs[0], logs
    else:
        assert logs == []


def test_native_host_debug_logging_off_after_instantiate(fault_host, fmu_dir, tmp_path):
    """fmi2SetDebugLogging(off) silences the instance; a wrong-type set is still fmi2Error."""
    ops = ["inst", "nolog", "setup", "enter", "setb:{tau_cmd_1}:1", "exit", "step:0:0.001",
           "free"]
    calls, logs, _ = _run_faults(fault_host, fmu_dir, tmp_path, "MRMPlant", True, ops)
    assert [s for _, s, _ in calls] == [0, 0, 0, 0, 3, 0, 3, 0]
    assert logs == []


def test_set_rules_follow_the_fmi_state_machine():
    """The shim's fmi2Set* table (FMI 2.0 co-simulation): inputs always; a variable with
    initial exact before and in initialization mode; approx only before it; tunable parameters
    also after it; constants, calculated variables, the independent variable and outputs (also
    with initial exact: the FMU computes them, D4) never."""
    from mrm_cosim.fmi.native import MAY_INIT, MAY_INSTANTIATED, MAY_STEP, set_rules

    def sv(name, vr, kind="Real", **attrs):
        a = " ".join(f'{k}="{v}"' for k, v in attrs.items())
        return f'<ScalarVariable name="{name}" valueReference="{vr}" {a}><{kind}/></ScalarVariable>'

    md = ("<fmiModelDescription><ModelVariables>"
          + sv("u", 0, causality="input") + sv("y", 1, causality="output", initial="exact")
          + sv("z", 2, causality="output") + sv("p", 3, causality="parameter",
                                                 variability="fixed")
          + sv("k", 4, causality="parameter", variability="tunable")
          + sv("c", 5, causality="parameter", variability="constant")
          + sv("cp", 6, causality="calculatedParameter", variability="fixed")
          + sv("x", 7, causality="local", initial="approx") + sv("t", 8, causality="independent")
          + sv("n", 0, "Integer", causality="parameter", variability="fixed")
          + sv("e", 1, "Enumeration", causality="input")
          + "</ModelVariables></fmiModelDescription>")
    rules = set_rules(md)
    before = MAY_INSTANTIATED | MAY_INIT
    assert [r[:2] for r in rules["Real"]] == [
        (0, before | MAY_STEP), (1, 0), (2, 0), (3, before), (4, before | MAY_STEP),
        (5, 0), (6, 0), (7, MAY_INSTANTIATED), (8, 0)]
    assert [r[2] for r in rules["Real"]][1:4] == ["y is an output", "z is an output",
                                                  "p is a fixed parameter"]
    assert rules["Integer"] == [(0, before, "n is a fixed parameter"),
                                (1, before | MAY_STEP, "e is an input")]
    assert rules["Boolean"] == rules["String"] == []


# --- the hostile pass (B6-B9): bad arguments never crash the host -------------------------------


def test_native_host_bad_resource_location_is_null_with_a_log_line(fault_host, fmu_dir,
                                                                   tmp_path):
    """B6: fmi2Instantiate with a resource location that is not the FMU's resources folder (a
    missing folder, "", http://, a folder without slavemodule.txt, one whose slavemodule.txt
    names a missing module) returns NULL with a line through the host's logger; a plain path of
    the folder works, as a file:// URI does (pythonfmu's parsing); the host goes on."""
    (tmp_path / "nomodule").mkdir()
    (tmp_path / "nomodule" / "slavemodule.txt").write_text("nothere\n")
    bad = ["file:///nonexistent", "", "http://example.com/resources", "{_empty_uri}",
           (tmp_path / "nomodule").as_uri()]
    ops = [f"instat:{b}" for b in bad] + ["instat:{_res}", "setup", "enter", "exit",
                                          "step:0:0.001", "term", "free",
                                          "instat:{_res_uri}", "free"]
    calls, logs, _ = _run_faults(fault_host, fmu_dir, tmp_path, "TrajectoryGenerator", False,
                                 ops)
    assert [s for _, s, _ in calls] == [4] * len(bad) + [0] * 9
    assert len(logs) == len(bad), logs  # logged although loggingOn is false: no instance
    assert all(x.startswith("log [3] logStatusError: mrm-cosim FMU shim: fmi2Instantiate: "
                            "fmuResourceLocation ") for x in logs), logs
    assert '"file:///nonexistent" is not this FMU\'s resources folder (no readable ' \
        "/nonexistent/slavemodule.txt)" in logs[0]
    assert '"" is not' in logs[1] and '"http://example.com/resources" is not' in logs[2]
    assert "slavemodule.txt names no readable module" in logs[4] and "nothere.py" in logs[4]


@pytest.mark.parametrize("what", ["name", "guid", "location"])
def test_native_host_null_instantiate_argument_is_null_with_a_log_line(what, fault_host,
                                                                       fmu_dir, tmp_path):
    """B7: a NULL instanceName, fmuGUID or fmuResourceLocation: NULL and a log line (pythonfmu's
    binary threw std::logic_error: SIGABRT)."""
    ops = [f"inst0:{what}", "inst", "free"]
    calls, logs, _ = _run_faults(fault_host, fmu_dir, tmp_path, "TrajectoryGenerator", True, ops)
    assert [s for _, s, _ in calls] == [4, 0, 0]
    arg = {"name": "instanceName", "guid": "fmuGUID", "location": "fmuResourceLocation"}[what]
    assert logs == [f"log [3] logStatusError: mrm-cosim FMU shim: fmi2Instantiate: {arg} is "
                    "NULL"], logs


_GETSET = [f"fmi2{k}{t}" for k in ("Set", "Get") for t in ("Real", "Integer", "Boolean", "String")]
_STATUS = [f"fmi2Get{t}Status" for t in ("", "Real", "Integer", "Boolean", "String")]


def test_native_host_null_arrays_and_out_pointers_are_fmi2error(fault_host, fmu_dir, tmp_path):
    """B8: every Get/Set with a NULL value-reference array, a NULL value array or both (nvr > 0)
    and every status inquiry with a NULL out-pointer, also in the error state: fmi2Error and a
    log line, nothing forwarded; nvr = 0 with NULL arrays is fine (fmi2OK). A getter's NULL
    leaves the instance stepping, a setter's puts it in the error state."""
    nulls = [f"null:{f}:{n}:{w}" for f in _GETSET for n, w in ((3, "vr"), (1, "value"),
                                                               (2, "both"))]
    ops = (["inst", "setup", "enter", "exit", "step:0:0.001"]
           + [f"null:{f}:1:x" for f in _STATUS] + [f"null:{f}:0:both" for f in _GETSET[4:]]
           + ["step:0.001:0.001"] + [f"null:{f}:0:both" for f in _GETSET[:4]]
           + ["step:0.002:0.001"] + nulls + ["step:0.003:0.001"]
           + [f"null:{f}:1:x" for f in _STATUS] + ["terminated", "term", "free"])
    calls, logs, _ = _run_faults(fault_host, fmu_dir, tmp_path, "TrajectoryGenerator", True, ops)
    got = dict(zip(ops, (s for _, s, _ in calls), strict=True))  # nulls are unique
    status = [s for _, s, _ in calls]
    n_status = len(_STATUS)
    assert status[:5] == [0] * 5
    assert status[5:5 + n_status] == [3] * n_status
    i = 5 + n_status
    assert status[i:i + 10] == [0] * 10  # nvr = 0 with NULLs, and the steps between
    assert all(got[op] == 3 for op in nulls), got
    assert got["step:0.003:0.001"] == 3  # a setter's NULL: the error state
    assert status[-n_status - 3:] == [3] * n_status + [0, 0, 0]
    assert calls[-3][2] == "1"  # fmi2Terminated in the error state
    null_logs = [x for x in logs if " is NULL; nothing " in x and "fmi2DoStep" not in x]
    assert "fmi2DoStep at t = 0.003 s in the error state since: fmi2SetReal: vr is NULL" in \
        "".join(logs)
    assert len(null_logs) == 2 * n_status + len(nulls), logs
    assert all(x.startswith("log [3] logStatusError: ") for x in null_logs), null_logs
    assert "fmi2SetReal: vr is NULL; nothing set" in null_logs[n_status]
    assert "fmi2GetRealStatus: argument 2 (an out-pointer) is NULL; nothing done" in null_logs[1]


def test_native_host_fmu_state_is_refused_and_cancel_step_logs_its_category(fault_host,
                                                                              fmu_dir, tmp_path):
    """B9: the FMU-state functions (canGetAndSetFMUstate = false) return fmi2Error with a log
    line instead of fmi2OK with nothing saved; fmi2CancelStep's "not supported" line has the
    category logStatusError (pythonfmu gives it ""). Neither stops the stepping."""
    funcs = ["get", "set", "free", "size", "serialize", "deserialize"]
    ops = (["inst", "setup", "enter", "exit"] + [f"state:{f}" for f in funcs]
           + ["cancel", "step:0:0.001", "free"])
    calls, logs, _ = _run_faults(fault_host, fmu_dir, tmp_path, "TrajectoryGenerator", True, ops)
    assert [s for _, s, _ in calls] == [0] * 4 + [3] * 7 + [0, 0]
    names = ["fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
             "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate"]
    assert logs[:6] == [f"log [3] logStatusError: {n} is not supported: this FMU declares "
                        "canGetAndSetFMUstate and canSerializeFMUstate false" for n in names]
    assert logs[6:] == ["log [3] logStatusError: FMI function not supported: fmi2CancelStep"]


# The shim's value buffer (docs/native_hosts.md, "The value buffer"): a host must see the same
# values, statuses and log lines whether fmi2GetReal/fmi2SetReal/fmi2DoStep are answered by the
# shim (and, for the controller and the estimator, the step run by the core's native step
# without Python), by the shim with every step in Python (MRM_COSIM_NATIVE_STEP=0), or go
# through pythonfmu (MRM_COSIM_SHIM_BUFFER=0): start values right after instantiation, a mixed
# fmi2SetReal of a parameter and inputs before initialization, steps, a step of another size (the
# native step declines it, Python validates it) and back, a failed step (a NaN input: the error
# state), fmi2LastSuccessfulTime, and fmi2Reset (a new slave, which accepts the buffer again with
# its start values) mid-run.
_BUFFER_CASES = {
    "RarkfEstimator": (["theta_meas", "q_meas", "current", "tau_hat", "tau_meas", "robust_mode"],
                       {"theta_meas": 0.5}, {"q_meas": 0.004, "gamma": 80.0, "current": 0.1},
                       {"theta_meas": 0.52, "q_meas": 0.0051}, "current"),
    "MRMPlant": (["tau_cmd_1", "tau_cmd_2", "q_1", "q_dot_2", "theta_meas_1", "current_2",
                  "tau_f_1"],
                 {"tau_cmd_2": 0.05}, {"q0_1": 0.3, "tau_cmd_1": 0.1, "theta0_1": 30.0},
                 {"tau_cmd_1": 0.2, "tau_cmd_2": -0.1}, "tau_cmd_1"),
    "DecentralizedController": (["theta_meas", "q_meas", "tau_hat", "q_d", "tau_cmd", "r",
                                 "q_fb"],
                                {"q_d": 0.01}, {"theta_meas": 0.3, "lam": 40.0, "tau_hat": 0.2},
                                {"q_meas": 0.004, "q_d_dot": 0.1, "q_d_ddot": -1.0}, "q_d_dot"),
}
# the plant built from arm files (mrm-cosim build --arm): the reference arm and six joints
_BUFFER_CASES["MRMPlant-reference_2dof"] = _BUFFER_CASES["MRMPlant"]
_BUFFER_CASES["MRMPlant-example_6joint"] = (
    ["tau_cmd_1", "tau_cmd_6", "q_1", "q_dot_6", "theta_meas_3", "current_5", "tau_f_6"],
    {"tau_cmd_6": 0.01}, {"q0_2": 0.3, "tau_cmd_1": 0.1, "theta0_2": 30.0},
    {"tau_cmd_1": 0.2, "tau_cmd_4": -0.02}, "tau_cmd_5")
_NATIVE = {"RarkfEstimator": 1, "DecentralizedController": 1, "MRMPlant": 1,
           "MRMPlant-reference_2dof": 1, "MRMPlant-example_6joint": 1}
ARMS = REPO / "mrm_cosim" / "data" / "arms"


@pytest.fixture(scope="module")
def arm_fmus(tmp_path_factory) -> dict[str, Path]:
    """MRMPlant built from the reference arm file and from the 6-joint example."""
    from mrm_cosim.fmi.build import build_plant_for_arm

    out = tmp_path_factory.mktemp("arm_fmus")
    return {f"MRMPlant-{a}": build_plant_for_arm(ARMS / f"{a}.toml", out / a)
            for a in ("reference_2dof", "example_6joint")}


def _fmu_of(case: str, fmu_dir: Path, arm_fmus: dict[str, Path]) -> str:
    return str(arm_fmus[case] if case in arm_fmus else fmu_dir / f"{case}.fmu")


@pytest.mark.parametrize("ident", sorted(_NATIVE))
def test_native_steps_do_not_enter_python(ident, fmu_dir, arm_fmus, monkeypatch):
    # hostile9b: every other test here checks that the native step is armed and changes
    # nothing; one that declined every step would pass them all
    from fmu_helpers import run_sequence

    fmu = _fmu_of(ident, fmu_dir, arm_fmus)
    calls = [["instantiate"], ["setup"], ["enter"], ["exit"], ["count_py"]]
    calls += [["step", k * 1e-3, 1e-3] for k in range(20)] + [["py_steps"], ["free"]]
    counts = {}
    for key, buffer, native in (("native", "1", "1"), ("python", "1", "0"),
                                ("forwarded", "0", "1")):
        monkeypatch.setenv("MRM_COSIM_SHIM_BUFFER", buffer)
        monkeypatch.setenv("MRM_COSIM_NATIVE_STEP", native)
        got = run_sequence(fmu, calls)
        assert got["returncode"] == 0 and all(c["status"] == 0 for c in got["calls"]), got
        counts[key] = got["calls"][-2]["value"]
    # the first step runs in Python: it validates the step size the native step then takes
    assert counts == {"native": [1], "python": [20], "forwarded": [20]}, counts


@pytest.mark.parametrize("ident", sorted(_BUFFER_CASES))
def test_value_buffer_changes_nothing_a_host_sees(ident, fmu_dir, arm_fmus, monkeypatch):
    from fmu_helpers import run_sequence

    names, first, mixed, later, nan_input = _BUFFER_CASES[ident]
    reals = [n for n in names if n != "robust_mode"] + list(mixed)  # ports and parameters
    calls = [["instantiate"], ["buffered"], ["get", names], ["set", first], ["set_many", mixed],
             ["get", names], ["setup"], ["enter"], ["exit"], ["get", names],
             ["step", 0.0, 1e-3], ["get", names], ["set_many", later], ["step", 1e-3, 1e-3],
             ["get", names], ["get_many", reals], ["last_time"],
             ["set", {nan_input: float("nan")}],
             ["step", 2e-3, 1e-3], ["get", names], ["terminated"], ["last_time"], ["reset"],
             ["buffered"], ["last_time"], ["get", names], ["setup"], ["enter"], ["exit"],
             ["native"], ["step", 0.0, 1e-3], ["get", names], ["set_many", later],
             ["step", 1e-3, 2e-3], ["get", names], ["step", 3e-3, 1e-3], ["step", 4e-3, 1e-3],
             ["get", names], ["last_time"], ["set", {nan_input: float("inf")}],
             ["step", 5e-3, 1e-3], ["get", names], ["terminate"], ["free"]]
    if ident.startswith("MRMPlant"):  # the plant's two views of its outputs agree (below)
        calls[32:32] = [["out_views"]]
        calls[-2:-2] = [["out_views"]]
    fmu = _fmu_of(ident, fmu_dir, arm_fmus)
    runs = {}
    for key, buffer, native in (("native", "1", "1"), ("python", "1", "0"),
                                ("forwarded", "0", "1")):
        monkeypatch.setenv("MRM_COSIM_SHIM_BUFFER", buffer)
        monkeypatch.setenv("MRM_COSIM_NATIVE_STEP", native)
        runs[key] = run_sequence(fmu, calls)
    for got in runs.values():
        assert got["returncode"] == 0 and len(got["calls"]) == len(calls), got
    seen = {k: [c["value"] for c in got["calls"] if c["call"] in ("buffered", "native")]
            for k, got in runs.items()}
    n = _NATIVE[ident]
    assert seen == {"native": [[1], [1], [n]], "python": [[1], [1], [0]],
                    "forwarded": [[0], [0], [0]]}, seen
    if ident.startswith("MRMPlant"):  # after native steps, a failed one and Python's steps
        for k, got in runs.items():
            views = [c["value"] for c in got["calls"] if c["call"] == "out_views"]
            assert views == [True, True], (k, views)
            got["calls"] = [c for c in got["calls"] if c["call"] != "out_views"]
    served = runs["native"]
    for key in ("python", "forwarded"):
        assert ([c for c in served["calls"] if c["call"] not in ("buffered", "native")]
                == [c for c in runs[key]["calls"] if c["call"] not in ("buffered", "native")]), key
        assert served["logs"] == runs[key]["logs"], key
    # the case is not vacuous: the NaN step failed into the error state and reset left it, the
    # steps after it (another size, then the first again) succeeded, the infinite input failed
    st = {i: c["status"] for i, c in enumerate(served["calls"])}
    assert st[18] == 3 and served["calls"][20]["value"] is True and st[30] == 0, served
    assert [st[i] for i in (33, 35, 36, 40)] == [0, 0, 0, 3], served
    assert served["calls"][16]["value"] == pytest.approx(2e-3, abs=1e-15)
    # fmi2LastSuccessfulTime after fmi2Reset is the start time (D1), after the steps their end
    assert served["calls"][24]["value"] == 0.0
    assert served["calls"][38]["value"] == pytest.approx(5e-3, abs=1e-15)
    # the outputs moved in the steps the native step made (and the step of 2 ms)
    assert served["calls"][31]["value"] != served["calls"][37]["value"]
    # the mixed getter (ports from the buffer, parameters through pythonfmu) reads what the
    # one-variable getters read
    one = dict(zip(names, served["calls"][14]["value"], strict=True))
    many = dict(zip(reals, served["calls"][15]["value"], strict=True))
    assert {k: many[k] for k in one if k in many} == {k: v for k, v in one.items() if k in many}
    assert {k: many[k] for k in mixed if k not in later} == {
        k: v for k, v in mixed.items() if k not in later}


# A step that fails inside the plant's samples (the state runs away): the plant's native step
# puts the state back and declines, the Python step runs it again and fails as it did without
# the native step; the host sees the same statuses, values and log lines in the three ways.
_DIVERGING = {"b_delta_1": -0.064, "theta_dot0_1": 100.0, "n_sub": 1}


@pytest.mark.parametrize("ident", ["MRMPlant", "MRMPlant-reference_2dof"])
def test_a_failing_plant_step_is_the_same_with_and_without_the_native_step(ident, fmu_dir,
                                                                          arm_fmus, monkeypatch):
    from fmu_helpers import run_sequence

    names = ["q_1", "q_dot_1", "theta_1", "tau_f_1", "current_1", "q_2"]
    steps = [["step", k * 1e-3, 1e-3] for k in range(260)]
    calls = ([["instantiate"], ["set", _DIVERGING], ["setup"], ["enter"], ["exit"], ["native"]]
             + steps + [["get", names], ["last_time"], ["terminated"], ["out_views"],
                        ["step", 0.26, 1e-3], ["reset"], ["setup"], ["enter"], ["exit"],
                        ["step", 0.0, 1e-3], ["get", names], ["terminate"], ["free"]])
    runs = {}
    for key, buffer, native in (("native", "1", "1"), ("python", "1", "0"),
                                ("forwarded", "0", "1")):
        monkeypatch.setenv("MRM_COSIM_SHIM_BUFFER", buffer)
        monkeypatch.setenv("MRM_COSIM_NATIVE_STEP", native)
        runs[key] = run_sequence(_fmu_of(ident, fmu_dir, arm_fmus), calls)
        assert runs[key]["returncode"] == 0 and len(runs[key]["calls"]) == len(calls), runs[key]
    assert [runs[k]["calls"][5]["value"] for k in runs] == [[1], [0], [0]]
    served = runs["native"]
    status = [c["status"] for c in served["calls"][6:6 + len(steps)]]
    failed = status.index(3)  # fmi2Error
    assert 100 < failed < len(steps) and set(status[:failed]) == {0}, status
    assert set(status[failed:]) == {3}
    first = f"plant state diverged in the step from t = {failed * 1e-3:.6g} s (h = 0.001 s)"
    assert served["logs"][0] == [3, first], served["logs"][:2]
    assert all(m.endswith(f"in the error state since: {first}") for _, m in served["logs"][1:])
    assert served["calls"][7 + len(steps)]["value"] == pytest.approx(failed * 1e-3, abs=1e-12)
    assert served["calls"][9 + len(steps)]["value"] is True  # out_views
    for key in ("python", "forwarded"):
        assert [c for c in runs[key]["calls"] if c["call"] != "native"] == [
            c for c in served["calls"] if c["call"] != "native"], key
        assert runs[key]["logs"] == served["logs"], key


# Two plant instances of one FMU stepped in turn (different start values and commands): the
# native steps share the machine code, never the state; the same to the last bit as with every
# step in Python and without the buffer.
INTERLEAVED = """
import json, sys
import fmpy
from fmpy.fmi2 import FMU2Slave
path, n = sys.argv[1], int(sys.argv[2])
md = fmpy.read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
fmus = []
for k in range(2):
    s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"p{k}")
    s.instantiate()
    s.setReal([vr["q0_1"]], [0.2 * (k + 1)])
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    fmus.append(s)
ins = [vr[f"tau_cmd_{i}"] for i in range(1, n + 1)]
outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
rows = []
for step in range(300):
    for k, s in enumerate(fmus):
        y = s.getReal(outs)
        s.setReal(ins, [0.01 * (k + 1) - 0.02 * y[j] for j in range(n)])
        s.doStep(step * 1e-3, 1e-3)
        rows.append(list(s.getReal(outs)))
for s in fmus:
    s.terminate()
    s.freeInstance()
print(json.dumps({"rows": rows}))
"""


@pytest.mark.parametrize("ident", ["MRMPlant", "MRMPlant-example_6joint"])
def test_two_plant_instances_interleaved_are_the_same_with_and_without_the_native_step(
        ident, fmu_dir, arm_fmus, monkeypatch):
    from fmu_helpers import run_isolated

    n = 6 if "6joint" in ident else 2
    runs = {}
    for key, buffer, native in (("native", "1", "1"), ("python", "1", "0"),
                                ("forwarded", "0", "1")):
        monkeypatch.setenv("MRM_COSIM_SHIM_BUFFER", buffer)
        monkeypatch.setenv("MRM_COSIM_NATIVE_STEP", native)
        runs[key] = run_isolated(INTERLEAVED, _fmu_of(ident, fmu_dir, arm_fmus), str(n))["rows"]
    a = runs["native"]
    assert len(a) == 600 and a[-2] != a[-1] and a[0] != a[-2]  # two different instances, moving
    assert runs["python"] == a and runs["forwarded"] == a
