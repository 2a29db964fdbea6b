"""``improve --arm`` and fleets with ``--arm`` (issue 13 part 4): the fit on an N-joint arm of an
arm file, the improved arm file it writes, and the refusals.

The data are short synthetic files of the shipped 3-joint example arm (3 s, 1 ms), made as a
user makes them (``synth --arm``): one with a Coulomb level hidden on joint 2 only (the true arm
is the example with ``fc_delta = 0.003`` Nm in its second ``[[joint]]``), one with the payload of
``synth --effect payload`` (0.25 kg at the tool point, the example says 0.05 kg). The tolerances
are stated per test; the measured values are in the test's comments.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from mrm_cosim.arm import arm_text, load_arm, save_arm
from mrm_cosim.cli import main
from mrm_cosim.diagnosis.residuals import channels
from mrm_cosim.params import read_toml

ARM3 = Path(__file__).parents[1] / "mrm_cosim" / "data" / "arms" / "example_3joint.toml"
#: the Coulomb level hidden on joint 2 (N.m, motor shaft): the effect's medium level, 1.5x
FC_DELTA_2 = 0.003


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The two 3-joint measurement files (see the module doc) and the true arm of the first."""
    d = tmp_path_factory.mktemp("arm3")
    truth = save_arm(d / "truth.toml", load_arm(ARM3).with_joint(1, fc_delta=FC_DELTA_2),
                     base=ARM3)
    fc = d / "fc_joint2.csv"
    assert main(["synth", "--arm", str(truth), "--duration", "3", "--seed", "1",
                 "-o", str(fc)]) == 0
    pl = d / "payload.csv"
    assert main(["synth", "--arm", str(ARM3), "--effect", "payload", "--duration", "3",
                 "--seed", "2", "-o", str(pl)]) == 0
    return {"dir": d, "truth": truth, "fc": fc, "payload": pl}


def _compare(capsys, data: Path, arm: Path, out: Path) -> dict[str, float]:
    """``compare --arm``'s residual RMS per channel, in noise levels."""
    assert main(["compare", str(data), "--arm", str(arm), "--json", str(out)]) == 0
    capsys.readouterr()
    per = json.loads(out.read_text())["equation_error"]["per_channel"]
    return {c: v["rms_noise_units"] for c, v in per.items()}


@pytest.mark.slow
def test_improve_arm_finds_a_friction_level_on_the_joint_that_has_it(files, tmp_path, capsys):
    """``improve --arm ARM3 --add coulomb_viscous`` fits fc_delta, b_delta on every joint:
    joint 2's fc_delta within 5 % of the truth (measured 0.08 %), the other joints' within
    1e-4 N.m of 0 (measured 1.4e-5 at most), the held-out error falls tenfold (measured
    3.68 -> 0.046 noise levels)."""
    out, js = tmp_path / "improved.toml", tmp_path / "imp.json"
    assert main(["improve", str(files["fc"]), "--arm", str(ARM3), "--add", "coulomb_viscous",
                 "--save-model", str(out), "--json", str(js)]) == 0
    text = capsys.readouterr().out
    assert f"wrote arm file {out}" in text, text
    res = json.loads(js.read_text())
    par = res["parameters"]
    assert set(par) == {f"{s}_{j}" for s in ("fc_delta", "b_delta") for j in (1, 2, 3)}
    assert par["fc_delta_2"] == pytest.approx(FC_DELTA_2, rel=0.05)
    assert abs(par["fc_delta_1"]) < 1e-4 and abs(par["fc_delta_3"]) < 1e-4
    assert res["error_after"] < res["error_before"] / 10, res
    assert res["train_error_after"] < res["train_error_before"] / 10, res
    assert list(res["per_channel_before"]) == list(channels(3))
    # the written arm file is the input arm with the fitted fields set in its joints
    written = load_arm(out)
    expected = load_arm(ARM3)
    for j in range(3):
        expected = expected.with_joint(j, fc_delta=par[f"fc_delta_{j + 1}"],
                                       b_delta=par[f"b_delta_{j + 1}"])
    assert written == expected
    assert res["model"]["effects"] == {k: v for k, v in par.items() if v != 0.0}
    body = out.read_text()
    assert body.count('module = "') == 3 and "[module.wrist]" in body  # its layout is kept
    assert len(re.findall(r"^fc_delta = \S+  # fitted$", body, re.M)) == 3
    # compare with the written file gives the fitted model's residuals: joint 2's motor row
    # as with the true arm (within 2 %; measured 2.891 vs 2.892 noise levels), under a tenth
    # of the input arm's (measured 39.2)
    before = _compare(capsys, files["fc"], ARM3, tmp_path / "c0.json")
    after = _compare(capsys, files["fc"], out, tmp_path / "c1.json")
    true = _compare(capsys, files["fc"], files["truth"], tmp_path / "c2.json")
    assert after["motor_2"] == pytest.approx(true["motor_2"], rel=0.02)
    assert after["motor_2"] < before["motor_2"] / 10, (before, after)


@pytest.mark.slow
def test_improve_arm_fits_the_payload_into_the_arm_files_payload(files, tmp_path, capsys):
    """``--add payload`` fits the arm's m_p, written as ``[payload] m``: within 5 % of the
    0.25 kg of the data (measured 0.2504 kg), held-out error down tenfold (measured 16 ->
    0.38 noise levels); the report shows the 9 channels."""
    out, js = tmp_path / "pl.toml", tmp_path / "pl.json"
    assert main(["improve", str(files["payload"]), "--arm", str(ARM3), "--add", "payload",
                 "--save-model", str(out), "--json", str(js), "--report",
                 str(tmp_path / "rep")]) == 0
    capsys.readouterr()
    res = json.loads(js.read_text())
    assert list(res["parameters"]) == ["m_p"]
    assert res["parameters"]["m_p"] == pytest.approx(0.25, rel=0.05)
    assert res["error_after"] < res["error_before"] / 10, res
    assert load_arm(out) == load_arm(ARM3).replace(m_p=res["parameters"]["m_p"])
    assert re.search(r"^\[payload\]\nm = \S+  # fitted$", out.read_text(), re.M)
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "link_3" in page and "Adding payload cut the held-out error" in page
    assert "model: the 3-joint arm file (payload 0.05 kg)" in page  # the model it started from


def test_an_arm_file_written_from_an_arm_reads_back_as_that_arm(tmp_path):
    """With or without the file it came from, the text reads back as the arm exactly (floats
    as repr writes them); module names that are not bare keys are quoted."""
    doc = read_toml(ARM3, "arm file")
    doc["module"] = {"wrist mk.2" if k == "wrist" else k: v for k, v in doc["module"].items()}
    doc["joint"][2]["module"] = "wrist mk.2"
    arm = load_arm(ARM3).with_joint(2, cog_A=1 / 3, cog_n=6.0).replace(m_p=0.1 + 0.2)
    for base in (None, doc):
        p = tmp_path / "a.toml"
        p.write_text(arm_text(arm, base, header=["line one", "with a\nnewline"], mark="fitted"))
        assert load_arm(p) == arm
    assert '[module."wrist mk.2"]' in p.read_text()
    assert "# with a\\u000anewline" in p.read_text()


def _refused(capsys, args, pattern):
    rc = main([str(a) for a in args])
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert rc == 2 and len(err) == 1, err
    assert re.search(pattern, err[0]), err[0]


def test_improve_arm_refuses_bad_input_in_one_line_and_writes_nothing(tmp_path, capsys):
    d = tmp_path / "in"
    d.mkdir()
    f3, f2 = d / "arm3.csv", d / "arm2.csv"
    assert main(["synth", "--arm", str(ARM3), "--duration", "1", "-o", str(f3)]) == 0
    assert main(["synth", "--duration", "1", "-o", str(f2)]) == 0
    arm = d / "arm.toml"
    arm.write_text(ARM3.read_text())
    capsys.readouterr()
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    out = tmp_path / "out"
    cases = [
        (["improve", f3, "--arm", arm, "--add", "frictionn", "--save-model", out / "m.toml"],
         r"--add frictionn: unknown effect; known: hysteresis, "),
        (["improve", f2, "--arm", arm, "--add", "payload", "--save-model", out / "m.toml"],
         r"arm2\.csv: line 1 \(header\): .*missing .*q_ref_3"),
        (["improve", f3, "--add", "payload", "--save-model", out / "m.toml"],
         r"arm3\.csv: line 1 \(header\): column 'q_ref_3' is for joint 3, but the arm has 2"),
        (["improve", f3, "--arm", arm, "--add", "payload", "--save-model", arm],
         r"^mrm-cosim: error: --save-model .*arm\.toml: is the input file .*; refusing"),
        (["improve", f3, "--arm", arm, "--add", "payload", "--save-model", f3],
         r"^mrm-cosim: error: --save-model .*arm3\.csv: is the input file"),
        (["improve", f3, "--arm", arm, "--add", "payload", "--json", out / "x.json",
          "--save-model", out / "x.json"], r"--json and --save-model both name"),
        (["improve", f3, "--arm", arm, "--model", arm, "--add", "payload"],
         r"--arm and --model both give the model"),
        (["improve", f3, "--arm", tmp_path / "none.toml", "--add", "payload",
          "--save-model", out / "m.toml"], r"arm file .*none\.toml: cannot read"),
        # a fleet (several files) checks its inputs alike before any task runs
        (["improve", f3, f"{d}/./arm3.csv", "--arm", arm, "--model", arm, "--add",
          "payload", "--out", out], r"--arm and --model both give the model"),
        (["improve", d, "--arm", tmp_path / "none.toml", "--add", "payload", "--out", out],
         r"arm file .*none\.toml: cannot read"),
        (["diagnose", d, "--arm", arm, "--out", out, "--json", arm],
         r"--json .*arm\.toml: is the input file"),
    ]
    for args, pattern in cases:
        _refused(capsys, args, pattern)
        assert {p.name: p.read_bytes() for p in d.iterdir()} == before
        assert not out.exists(), args


@pytest.mark.slow
def test_fleets_take_the_arm_file(files, tmp_path, capsys):
    """``diagnose`` and ``improve`` of several files with ``--arm``: each file against the arm
    (a file of another joint count is its row's error), ``improve`` writes each file's
    improved arm file, and a row is what the file alone gives (the reports are those of one
    file, tests/test_sweep.py checks them in a fleet)."""
    from distributed import Client, LocalCluster

    from mrm_cosim.diagnosis.improve import fit_model
    from mrm_cosim.diagnosis.inputs import load_case

    two = tmp_path / "two_joints.csv"
    assert main(["synth", "--duration", "2", "-o", str(two)]) == 0
    capsys.readouterr()
    # one worker thread in this process, on TCP: the CLI takes its address as a user's
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        addr = client.scheduler.address
        out = tmp_path / "imp"
        rc = main(["improve", str(files["payload"]), str(two), "--arm", str(ARM3), "--add",
                   "payload", "--out", str(out), "--scheduler", addr, "--no-reports"])
        text = capsys.readouterr().out
        assert rc == 0 and "2 files, 1 done, 1 failed" in text, text
        rows = json.loads((out / "fleet.json").read_text())
        assert rows["arm"] == str(ARM3.resolve())
        ok, bad = rows["rows"]
        assert ok["status"] == "ok" and bad["status"] == "failed"
        assert "column" in bad["error"] and "q_ref_3" in bad["error"]
        data, arm, _ = load_case(files["payload"], arm=load_arm(ARM3))
        alone = fit_model(data, ["payload"], arm)
        assert ok["error_after"] == pytest.approx(alone.error_after, rel=1e-9)
        assert load_arm(ok["model"]) == alone.arm
        assert ok["model"].endswith("models/payload.toml")
        out = tmp_path / "diag"
        rc = main(["diagnose", str(files["payload"]), str(files["fc"]), "--arm", str(ARM3),
                   "--out", str(out), "--scheduler", addr, "--no-reports"])
        text = capsys.readouterr().out
        assert rc == 0 and "2 files, 2 done, 0 failed" in text, text
        rows = {Path(r["file"]).name: r for r in
                json.loads((out / "fleet.json").read_text())["rows"]}
        assert rows["payload.csv"]["missing_effects"].split("+")[0] == "payload"
        assert "coulomb_viscous" in rows["fc_joint2.csv"]["missing_effects"].split("+")
