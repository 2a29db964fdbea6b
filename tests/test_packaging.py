"""The project as a stranger installs it: the package list is complete, and a wheel installed
into a fresh virtual environment builds every FMU (FMI 2 and FMI 3), which fmpy validates and
runs there."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import venv
from pathlib import Path

import pytest

from mrm_cosim.fmi.build import FMU_SCRIPTS

REPO = Path(__file__).resolve().parents[1]


def test_every_package_and_adapter_script_is_in_the_distribution():
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {".".join(p.parent.relative_to(REPO).parts)
               for p in (REPO / "mrm_cosim").rglob("__init__.py")}
    on_disk.add("mrm_cosim.data")  # the reference values, package data only
    assert set(cfg["packages"]) == on_disk | {"mrm_cosim.fmu_scripts"}
    assert cfg["package-dir"]["mrm_cosim.fmu_scripts"] == "fmus"
    assert set(FMU_SCRIPTS) <= {p.name for p in (REPO / "fmus").glob("*.py")}


VALIDATE = """
import sys, fmpy
from fmpy.validation import validate_fmu
from pathlib import Path
import mrm_cosim
assert "site-packages" in mrm_cosim.__file__, mrm_cosim.__file__  # the wheel, not the checkout
for fmu in sorted(Path(sys.argv[1]).glob("*.fmu")):
    problems = validate_fmu(str(fmu))
    assert not problems, (fmu.name, problems)
    r = fmpy.simulate_fmu(str(fmu), stop_time=0.01, output_interval=1e-3)
    print(fmu.name, len(r))
"""


@pytest.mark.slow
def test_wheel_in_a_fresh_venv_builds_and_runs_every_fmu(tmp_path):
    """About 45 s: pip builds the wheel and installs it with its dependencies (from pip's
    cache after the first time) into an empty venv outside the checkout."""
    whl = tmp_path / "wheel"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(whl),
                        str(REPO)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = whl.glob("mrm_cosim-*.whl")
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", str(wheel)], capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    out = tmp_path / "fmus"
    r = subprocess.run([str(env_dir / "bin" / "mrm-cosim"), "build", "--out", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert sorted(p.name for p in out.glob("*.fmu")) == sorted(
        f"{m}.fmu" for m in FMU_SCRIPTS.values())
    r = subprocess.run([str(py), "-c", VALIDATE, str(out)], capture_output=True, text=True,
                       timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    assert len(r.stdout.splitlines()) == len(FMU_SCRIPTS)
    # the FMI 3.0 FMUs too (pythonfmu3 is a dependency of the wheel)
    out3 = tmp_path / "fmus3"
    r = subprocess.run([str(env_dir / "bin" / "mrm-cosim"), "build", "--fmi", "3", "--out",
                        str(out3)], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run([str(py), "-c", VALIDATE, str(out3)], capture_output=True, text=True,
                       timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    assert len(r.stdout.splitlines()) == len(FMU_SCRIPTS)
