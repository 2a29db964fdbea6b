"""The report and its verdict: one self-contained HTML file, rendered from results computed once,
that states the verdict in words and shows it in a real browser (headless Chromium).

Short synthetic files (8 s) keep this quick: a hidden torque-constant error (its fit is linear,
one start) for the full report, the nominal model for "nothing is missing".
"""

from __future__ import annotations

import base64
import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from mrm_cosim.diagnosis import compare as compare_mod
from mrm_cosim.diagnosis import diagnose as diagnose_mod
from mrm_cosim.diagnosis import improve as improve_mod
from mrm_cosim.diagnosis import residuals as residuals_mod
from mrm_cosim.diagnosis.compare import analyse
from mrm_cosim.diagnosis.diagnose import diagnose
from mrm_cosim.diagnosis.improve import fit_model
from mrm_cosim.diagnosis.report import FINDINGS_FILE, earlier_diagnosis, write_report
from mrm_cosim.diagnosis.synth import synthesize, write_measurements
from mrm_cosim.diagnosis.verdict import Findings, fingerprint, verdict
from mrm_cosim.params import ArmParams, Effects

ROOT = Path(__file__).resolve().parents[1]
DUR = 8.0
FIGURES = {"fit_windows", "fit_zoom", "residual_vs_time", "residual_vs_velocity",
           "residual_vs_motor_angle", "residual_vs_position", "torque_torsion", "regimes",
           "improvement"}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    """A file with a hidden torque-constant error, analysed, diagnosed and improved once."""
    data = synthesize(["torque_constant"], seed=1, duration=DUR)
    path = write_measurements(tmp_path_factory.mktemp("data") / "kt.csv.gz", data)
    arm, eff = ArmParams(), Effects()
    f = Findings(source=str(path), fingerprint=fingerprint(path, arm, eff),
                 analysis=analyse(data, arm, eff), diagnosis=diagnose(data, arm, eff),
                 improvement=fit_model(data, ["torque_constant"], arm, eff))
    return data, f


def _norm(s: str) -> str:
    return " ".join(s.split()).lower()


def test_verdict_names_channels_effect_runners_up_and_improvement(hidden):
    _, f = hidden
    v = verdict(f)
    assert v.fails
    # the torque constant scales the motor torque: the motor rows fail, the link rows do not
    assert "motor_1" in v.where and "motor_2" in v.where and "link_1" not in v.where
    assert v.missing.startswith("torque_constant explains")
    assert "not significant" in v.runners_up or "below" in v.runners_up
    red = f.improvement.reduction
    assert red > 0.7
    assert f"{100 * red:.1f} % less" in v.improvement
    assert 3 <= len(v.lines()) <= 5
    json.dumps(f.to_json())  # JSON-ready, verdict included


def test_nominal_verdict_says_nothing_is_missing():
    data = synthesize([], seed=1, duration=DUR)
    f = Findings(source="nominal", fingerprint="-", analysis=analyse(data),
                 diagnosis=diagnose(data))
    v = verdict(f)
    assert not v.fails
    assert v.where.startswith("the model fits within sensor noise")
    assert v.missing.startswith("nothing is missing beyond sensor noise")
    assert v.improvement is None


def test_failure_everywhere_is_said_in_words(hidden):
    _, f = hidden
    assert f.analysis.result["failures"]["fraction_of_time"] > 0.5
    assert verdict(f).when.startswith("it fails everywhere, not in windows")


def _forbid(*_a, **_k):
    raise AssertionError("the report computed a result again")


def test_report_is_one_file_rendered_from_the_findings(hidden, tmp_path, monkeypatch):
    data, f = hidden
    # nothing may be estimated, packed, analysed or fitted again while rendering
    for mod, name in ((compare_mod, "analyse"), (compare_mod, "estimate_signals"),
                      (compare_mod, "_model_state"), (residuals_mod, "pack"),
                      (residuals_mod, "estimate_signals"), (improve_mod, "_Problem"),
                      (improve_mod, "estimate_signals"), (diagnose_mod, "prepare")):
        monkeypatch.setattr(mod, name, _forbid)
    index = write_report(f, tmp_path / "rep", data)
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == [FINDINGS_FILE, "index.html"]
    page = index.read_text()
    srcs = re.findall(r"<img [^>]*src='([^']*)'", page)
    ids = set(re.findall(r"<figure id='([^']*)'", page))
    assert ids == FIGURES
    assert len(srcs) == len(FIGURES)
    for s in srcs:
        assert s.startswith("data:image/png;base64,")
        assert base64.b64decode(s.split(",", 1)[1])[:8] == PNG_MAGIC
    # the verdict opens the page, before any picture
    assert page.index("id='verdict'") < page.index("<figure")
    assert earlier_diagnosis(tmp_path / "rep", f.fingerprint) == f.diagnosis
    assert earlier_diagnosis(tmp_path / "rep", "another file") is None


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.fail("chromium not found on PATH: the report's browser test needs Debian's "
                    "chromium package (`bash .ci/sysdeps` installs it)")
    return exe


_CHECK = """<script>
window.addEventListener('load', () => {
  const imgs = Array.from(document.images);
  const bad = imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt);
  const out = document.createElement('pre');
  out.id = 'browser-check';
  out.textContent = JSON.stringify({images: imgs.length, bad: bad,
                                    text: document.body.innerText});
  document.body.appendChild(out);
});
</script>
"""


def test_report_renders_in_chromium(hidden, tmp_path):
    """Chromium loads the report: the verdict is in the rendered text and every picture
    decoded (complete, with a width). A screenshot goes to out/report.png."""
    exe = _chromium()
    data, f = hidden
    index = write_report(f, tmp_path / "rep", data)
    # the check runs in a copy, so that the report itself stays as users get it
    probe = tmp_path / "rep" / "probe.html"
    probe.write_text(index.read_text().replace("</body>", _CHECK + "</body>"))
    profile = tmp_path / "profile"
    r = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                        "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
                       capture_output=True, text=True, timeout=120)
    m = re.search(r"<pre id=\"browser-check\">(.*?)</pre>", r.stdout, re.S)
    assert m, f"no check result in chromium's DOM (exit {r.returncode}): {r.stderr[-2000:]}"
    check = json.loads(html.unescape(m.group(1)))
    assert check["images"] == len(FIGURES)
    assert check["bad"] == []
    text = _norm(check["text"])
    v = verdict(f)
    for line in (v.where, v.when, v.missing, v.runners_up, v.improvement):
        assert _norm(line) in text  # lower case: the rendered sentence starts with a capital
    assert text.index("verdict") < text.index("where the model fails")
    shot = ROOT / "out" / "report.png"
    shot.parent.mkdir(exist_ok=True)
    shot.unlink(missing_ok=True)
    r = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                        f"--screenshot={shot}", "--window-size=1280,2000", index.as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert shot.exists() and shot.read_bytes()[:8] == PNG_MAGIC, r.stderr[-2000:]
