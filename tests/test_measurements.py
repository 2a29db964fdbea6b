"""The measurement-file reader: format, every refusal rule (column and line named), robustness.

Line numbers in messages are 1-based lines of the file: the header is line 1, the first sample
line 2.
"""

from __future__ import annotations

import gzip
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from refdata import REFERENCE

from mrm_cosim.measurements.io import (
    OPTIONAL,
    REQUIRED,
    MeasurementError,
    _fast,
    _header,
    _read_text,
    _scan,
    extra_columns,
    load_measurements,
    required_columns,
)

_EXAMPLE_3JOINT = Path(__file__).parents[1] / "mrm_cosim" / "data" / "arms" / "example_3joint.toml"
N = 6  # data rows of the small file: lines 2..7
H = 1e-3


def small_rows(n: int = N, extra: tuple[str, ...] = ()) -> list[list[str]]:
    """Header + n rows of a valid file, as strings (column j of row k holds k + j / 10)."""
    names = list(REQUIRED) + list(extra)
    rows = [names]
    for k in range(n):
        rows.append([repr(k * H)] + [repr(k + j / 10) for j in range(1, len(names))])
    return rows


def text_of(rows: list[list[str]], eol: str = "\n") -> str:
    return eol.join(",".join(r) for r in rows) + eol


def write(tmp_path, text: str | bytes, name: str = "m.csv"):
    p = tmp_path / name
    data = text.encode() if isinstance(text, str) else text
    if name.endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    p.write_bytes(data)
    return p


def check_valid(d: dict[str, np.ndarray]) -> None:
    """What a returned dict must satisfy."""
    assert set(REQUIRED) <= set(d) <= set(REQUIRED) | set(OPTIONAL)
    n = len(d["time"])
    assert n >= 2
    for v in d.values():
        assert v.dtype == float and v.shape == (n,) and np.isfinite(v).all()
    t = d["time"]
    dt = np.diff(t)
    assert (dt > 0).all()
    h = (t[-1] - t[0]) / (n - 1)
    assert abs(t[0]) <= 1e-6 * h
    assert np.all(np.abs(dt - h) <= 1e-6 * h + 1e-12)


def refused(path, *fragments: str) -> str:
    with pytest.raises(MeasurementError) as ei:
        load_measurements(path)
    msg = str(ei.value)
    assert "\n" not in msg and "\r" not in msg and msg.isprintable(), msg
    for f in fragments:
        assert f in msg, (f, msg)
    return msg


# ---------------------------------------------------------------- files that load


def test_reference_file_loads_with_all_columns():
    d = load_measurements(REFERENCE)
    check_valid(d)
    assert set(d) == set(REQUIRED)
    assert len(d["time"]) == 20001
    assert d["time"][1] == pytest.approx(1e-3)
    extra = extra_columns(REFERENCE)
    assert "q_1" in extra and "tau_f_2" in extra and not set(extra) & set(REQUIRED)


def test_plain_and_gz_give_the_same_data(tmp_path):
    text = text_of(small_rows())
    a = load_measurements(write(tmp_path, text, "m.csv"))
    b = load_measurements(write(tmp_path, text, "m.csv.gz"))
    check_valid(a)
    assert list(a) == list(REQUIRED)
    for c in REQUIRED:
        np.testing.assert_array_equal(a[c], b[c])
    np.testing.assert_array_equal(a["q_ref_2"], np.arange(N) + 0.2)


@pytest.mark.parametrize("variant", ["crlf", "cr", "bom", "bom_crlf", "trailing_blank",
                                     "quoted", "spaces", "blank_fields_trailing"])
def test_accepted_variants(tmp_path, variant):
    rows = small_rows()
    text = text_of(rows)
    if variant == "crlf":
        text = text_of(rows, "\r\n")
    elif variant == "cr":
        text = text_of(rows, "\r")
    elif variant == "bom":
        text = "\ufeff" + text
    elif variant == "bom_crlf":
        text = "\ufeff" + text_of(rows, "\r\n")
    elif variant == "trailing_blank":
        text = text + "\n\n  \n\r\n"
    elif variant == "quoted":
        text = text_of([[f'"{v}"' for v in r] for r in rows])
    elif variant == "spaces":
        text = text_of([[f" {v}\t" for v in r] for r in rows])
    elif variant == "blank_fields_trailing":
        text = text + "," * (len(REQUIRED) - 1) + "\n"
    d = load_measurements(write(tmp_path, text))
    check_valid(d)
    np.testing.assert_array_equal(d["time"], np.arange(N) * H)
    np.testing.assert_array_equal(d["q_meas_2"], np.arange(N) + 1.0)


def test_optional_and_extra_columns(tmp_path):
    rows = small_rows(extra=("tau_sensor_1", "comment", "temperature"))
    for r in rows[1:]:
        r[-2] = "free text; ignored"  # a non-numeric value in an ignored column is fine
    p = write(tmp_path, text_of(rows))
    d = load_measurements(p)
    check_valid(d)
    assert "tau_sensor_1" in d and "comment" not in d and "temperature" not in d
    assert extra_columns(p) == ["comment", "temperature"]
    assert extra_columns(write(tmp_path, text_of(small_rows()), "plain.csv")) == []


def test_period_tolerance_is_relative_1e6(tmp_path):
    rows = small_rows()
    rows[3][0] = repr(2 * H * (1 + 2e-7))  # within 1e-6 of the mean period
    check_valid(load_measurements(write(tmp_path, text_of(rows), "ok.csv")))
    rows[3][0] = repr(2 * H * (1 + 1e-5))
    refused(write(tmp_path, text_of(rows), "bad.csv"), "line 4", "column time", "irregular")


def test_ten_digit_time_of_a_long_file_loads(tmp_path):
    n = 60001
    t = np.arange(n) * 1e-3
    lines = ["time," + ",".join(REQUIRED[1:])]
    zeros = "," + ",".join(["0"] * (len(REQUIRED) - 1))
    lines += [f"{v:.10g}{zeros}" for v in t]
    d = load_measurements(write(tmp_path, "\n".join(lines) + "\n"))
    assert len(d["time"]) == n and d["time"][-1] == 60.0


def test_a_60s_1khz_file_with_21_columns_loads(tmp_path):
    n = 60001
    names = list(REQUIRED) + [f"x_{i}" for i in range(21 - len(REQUIRED))]
    rng = np.random.default_rng(0)
    data = np.column_stack([np.arange(n) * 1e-3] + [rng.standard_normal(n)
                                                    for _ in names[1:]])
    body = "\n".join(",".join(f"{v:.10g}" for v in row) for row in data)
    p = write(tmp_path, ",".join(names) + "\n" + body + "\n")
    d = load_measurements(p)  # its speed is measured by benchmarks, not here
    assert len(d["time"]) == n
    np.testing.assert_allclose(d["q_meas_2"], data[:, names.index("q_meas_2")], rtol=1e-9)


# ---------------------------------------------------------------- refusals, one per rule


def test_missing_required_column(tmp_path):
    rows = [[v for j, v in enumerate(r) if j != 4] for r in small_rows()]  # drop tau_cmd_2
    msg = refused(write(tmp_path, text_of(rows)), "line 1", "missing required column tau_cmd_2")
    assert re.search(r"\btau_cmd_2\b", msg)


def _joint_file(tmp_path, names, name="n.csv"):
    rows = [list(names)] + [[repr(k * H)] + ["0.5"] * (len(names) - 1) for k in range(N)]
    return write(tmp_path, text_of(rows), name)


def test_joint_count_is_inferred_from_the_header(tmp_path):
    """A file with columns _1.._3 is a 3-joint file; one with _1 only a 1-joint file."""
    from mrm_cosim.arm import load_arm

    arm3 = load_arm(_EXAMPLE_3JOINT)
    for n in (1, 3, 7):
        names = list(required_columns(n)) + ["tau_sensor_1", "note"]
        d = load_measurements(_joint_file(tmp_path, names))
        assert list(d) == names[:-1]
    d = load_measurements(_joint_file(tmp_path, required_columns(3)), arm=arm3)
    assert {f"q_meas_{i}" for i in (1, 2, 3)} <= set(d)
    assert extra_columns(_joint_file(tmp_path, list(required_columns(3)) + ["x"])) == ["x"]


@pytest.mark.parametrize("drop, what", [
    ("q_meas_3", "missing required column q_meas_3"),
    ("current_2", "missing required column current_2"),  # not contiguous: joint 2 incomplete
])
def test_every_joint_needs_every_required_column(tmp_path, drop, what):
    names = [c for c in required_columns(3) if c != drop]
    hint = r" \(the file has columns for joints 1\.\.3\)$"
    with pytest.raises(MeasurementError, match=rf"n\.csv: line 1 \(header\): {what}{hint}"):
        load_measurements(_joint_file(tmp_path, names))


def test_joint_count_is_checked_against_the_arm(tmp_path):
    from mrm_cosim.arm import load_arm
    from mrm_cosim.params import ArmParams

    three = _joint_file(tmp_path, required_columns(3), "three.csv")
    with pytest.raises(MeasurementError, match=r"three\.csv: line 1 \(header\): column "
                                               r"'q_ref_3' is for joint 3, but the arm has 2 "
                                               r"joints"):
        load_measurements(three, arm=ArmParams())
    two = _joint_file(tmp_path, required_columns(2), "two.csv")
    with pytest.raises(MeasurementError, match=r"two\.csv: line 1 \(header\): missing "
                                               r"required columns q_ref_3, tau_cmd_3, "
                                               r"current_3, theta_meas_3, q_meas_3$"):
        load_measurements(two, arm=load_arm(_EXAMPLE_3JOINT))
    eight = _joint_file(tmp_path, required_columns(8), "eight.csv")
    with pytest.raises(MeasurementError, match=r"column 'q_ref_8' is for joint 8; an arm has "
                                               r"at most 7 joints"):
        load_measurements(eight)


def test_bounds_follow_each_joints_module(tmp_path):
    """Joint 3 of the example arm is a wrist module (tau_max 0.05 Nm): a torque command of
    6 Nm is beyond 100 x its tau_max, though within the reference module's bound."""
    from mrm_cosim.arm import load_arm

    names = list(required_columns(3))
    rows = [names] + [[repr(k * H)] + ["0.5"] * (len(names) - 1) for k in range(N)]
    rows[3][names.index("tau_cmd_3")] = "6.0"
    rows[3][names.index("tau_cmd_1")] = "6.0"
    p = write(tmp_path, text_of(rows), "w.csv")
    with pytest.raises(MeasurementError, match=r"w\.csv: line 4, column tau_cmd_3: 6\.0 N\.m is "
                                               r"beyond what the arm can produce"):
        load_measurements(p, arm=load_arm(_EXAMPLE_3JOINT))
    assert load_measurements(p)["tau_cmd_3"][2] == 6.0


def test_semicolon_file_gets_a_delimiter_hint(tmp_path):
    text = "\n".join(";".join(r) for r in small_rows()) + "\n"
    refused(write(tmp_path, text), "missing required column", "time", "comma-separated", "';'")


def test_case_of_a_name_is_hinted(tmp_path):
    rows = small_rows()
    rows[0][3] = "TAU_CMD_1"
    refused(write(tmp_path, text_of(rows)), "missing required column tau_cmd_1",
            "case-sensitive")


@pytest.mark.parametrize("value, what", [
    ("abc", "non-numeric value 'abc'"),
    ("", "empty value"),
    ("1,5", "fields"),  # an unquoted decimal comma adds a field
    ("1_0", "non-numeric value '1_0'"),  # Python's float would take it
    ("\u0661", "non-numeric"),  # an Arabic-Indic digit one: float() would take it too
    ("0x10", "non-numeric"),
    ("1.2.3", "non-numeric"),
    ("nan", "NaN or infinite"),
    ("NaN", "NaN or infinite"),
    ("inf", "NaN or infinite"),
    ("-Infinity", "NaN or infinite"),
    ("1e400", "not a finite number"),
    ("-1e999", "not a finite number"),
])
def test_bad_value_names_column_and_line(tmp_path, value, what):
    rows = small_rows()
    rows[4][5] = value  # line 5, column current_1
    col = "" if what == "fields" else "column current_1"
    refused(write(tmp_path, text_of(rows)), "line 5", col, what)


def test_bad_value_in_time_and_first_error_in_file_order(tmp_path):
    rows = small_rows()
    rows[2][0] = "x"  # line 3, column time
    rows[5][1] = "y"  # later
    refused(write(tmp_path, text_of(rows)), "line 3, column time", "'x'")


def test_odd_characters_and_long_values_stay_on_one_line(tmp_path):
    rows = small_rows()
    rows[2][7] = '"1\n2\r3\x00\x1b[31m\u2028"'  # quoted: newline inside a value
    msg = refused(write(tmp_path, text_of(rows), "odd.csv"), "line 3", "column theta_meas_1")
    assert "\\x1b" in msg
    rows = small_rows()
    rows[3][2] = "z" * 10_000
    msg = refused(write(tmp_path, text_of(rows), "long.csv"), "line 4", "column q_ref_2",
                  "10000 characters")
    assert len(msg) < 300


def test_time_not_strictly_increasing(tmp_path):
    rows = small_rows()
    rows[4][0] = rows[3][0]  # line 5 repeats line 4's time
    refused(write(tmp_path, text_of(rows), "eq.csv"), "line 5, column time",
            "strictly increasing")
    rows = small_rows()
    rows[4][0], rows[5][0] = rows[5][0], rows[4][0]
    refused(write(tmp_path, text_of(rows), "swap.csv"), "line 6, column time",
            "strictly increasing")


def test_irregular_sample_period(tmp_path):
    rows = small_rows()
    rows[5][0] = repr(4.5 * H)  # line 6
    refused(write(tmp_path, text_of(rows)), "line 6, column time", "irregular sample period")


def test_time_must_start_at_0(tmp_path):
    rows = small_rows()
    for k, r in enumerate(rows[1:]):
        r[0] = repr((k + 1) * H)
    refused(write(tmp_path, text_of(rows)), "line 2, column time", "start at 0")


def test_time_errors_count_physical_lines(tmp_path):
    rows = small_rows(extra=("note",))
    rows[1][-1] = '"two\nlines"'  # sample 1 spans lines 2-3: later samples are one line further
    rows[4][0] = rows[3][0]  # sample 4 repeats sample 3's time
    refused(write(tmp_path, text_of(rows), "a.csv"), "line 6, column time",
            "strictly increasing")
    rows[4][0] = repr(3 * H)
    rows[5][2] = "?"
    refused(write(tmp_path, text_of(rows), "b.csv"), "line 7, column q_ref_2")


@pytest.mark.parametrize("change, line, what", [
    (lambda rows: rows[3].append("9"), "line 4", "12 fields where the header has 11"),
    (lambda rows: rows[3].pop(), "line 4", "column 'q_meas_2' and after are missing"),
    (lambda rows: rows.insert(3, [""]), "line 4", "empty"),
    (lambda rows: rows[2].__setitem__(4, '"0.2'), "line 3", "unbalanced quote"),
])
def test_field_count_and_structure(tmp_path, change, line, what):
    rows = small_rows()
    change(rows)
    refused(write(tmp_path, text_of(rows)), line, what)


def test_duplicated_header_name(tmp_path):
    rows = small_rows(extra=("q_ref_1",))
    refused(write(tmp_path, text_of(rows)), "line 1", "column 'q_ref_1' appears twice",
            "column 12")
    rows = small_rows(extra=("x", " x "))  # names are compared stripped
    refused(write(tmp_path, text_of(rows), "x.csv"), "'x' appears twice")


def test_header_rules(tmp_path):
    rows = small_rows()
    rows[0][0], rows[0][1] = rows[0][1], rows[0][0]
    refused(write(tmp_path, text_of(rows), "first.csv"), "line 1", "first column must be time",
            "'q_ref_1'")
    rows = small_rows(extra=("",))
    refused(write(tmp_path, text_of(rows), "unnamed.csv"), "line 1", "column 12 has no name")
    refused(write(tmp_path, "\n" + text_of(small_rows()), "lead.csv"), "line 1 is empty")


@pytest.mark.parametrize("content, what", [
    (b"", "empty file"),
    (b"\n\n \r\n", "empty file"),
    (b"\xef\xbb\xbf", "empty file"),
    (",".join(REQUIRED).encode() + b"\n", "nothing follows the header"),
    (",".join(REQUIRED).encode() + b"\n" + b",".join([b"0"] * 11) + b"\n",
     "line 2 is the only one"),
    (b"\x00\x01\x02\xff\xfe binary", "not UTF-8"),
    (b"\xff\xfet\x00i\x00m\x00e\x00", "UTF-16"),
    (b"time,q\n\x80", "line 2: not UTF-8"),
    (b"\x1f\x8b\x08\x00junk", "not a valid gzip file"),
])
def test_unusable_bytes(tmp_path, content, what):
    refused(write(tmp_path, content, "m.bin"), what)


def test_gz_name_and_gzip_content(tmp_path):
    p = tmp_path / "plain.csv.gz"
    p.write_bytes(text_of(small_rows()).encode())
    refused(p, "not gzip-compressed")
    p = tmp_path / "cut.csv.gz"
    p.write_bytes(gzip.compress(text_of(small_rows()).encode())[:-12])
    refused(p, "not a valid gzip file")
    refused(tmp_path / "absent.csv", "cannot read")
    with pytest.raises(MeasurementError, match="empty file"):
        extra_columns(write(tmp_path, b"", "e.csv"))


# ---------------------------------------------------------------- fuzzing

_VALID = text_of(small_rows(4, extra=("tau_sensor_2", "note")))
_FIELD_CHARS = st.characters(codec="utf-8")


@st.composite
def _mutated(draw) -> bytes:
    text = _VALID
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["delete", "insert", "swap", "replace", "line", "bytes"]))
        if kind == "delete" and text:
            i = draw(st.integers(0, len(text) - 1))
            j = draw(st.integers(i, min(len(text), i + 8)))
            text = text[:i] + text[j:]
        elif kind == "insert":
            i = draw(st.integers(0, len(text)))
            ins = draw(st.one_of(st.sampled_from([",", "\n", "\r", '"', ";", " ", "\x00", "e",
                                                  "-", ".", "nan", "1e400", "\ufeff"]),
                                 st.text(_FIELD_CHARS, max_size=5)))
            text = text[:i] + ins + text[i:]
        elif kind in ("swap", "replace"):
            lines = text.split("\n")
            k = draw(st.integers(0, len(lines) - 1))
            fields = lines[k].split(",")
            a = draw(st.integers(0, len(fields) - 1))
            if kind == "swap":
                b = draw(st.integers(0, len(fields) - 1))
                fields[a], fields[b] = fields[b], fields[a]
            else:
                fields[a] = draw(st.one_of(st.text(_FIELD_CHARS, max_size=12),
                                           st.floats().map(repr),
                                           st.sampled_from(["", "inf", "-nan", "1e999", "0"])))
            lines[k] = ",".join(fields)
            text = "\n".join(lines)
        elif kind == "line":
            lines = text.split("\n")
            k = draw(st.integers(0, len(lines) - 1))
            op = draw(st.sampled_from(["dup", "drop", "move"]))
            if op == "dup":
                lines.insert(k, lines[k])
            elif op == "drop":
                del lines[k]
            else:
                lines.insert(draw(st.integers(0, len(lines))), lines.pop(k))
            text = "\n".join(lines)
    raw = text.encode("utf-8", "surrogatepass")
    if draw(st.booleans()) and draw(st.booleans()):
        i = draw(st.integers(0, len(raw)))
        raw = raw[:i] + draw(st.binary(max_size=4)) + raw[i:]
    return raw


def _check_loader(tmp_path, raw: bytes, name: str) -> None:
    p = tmp_path / name
    p.write_bytes(raw)
    try:
        d = load_measurements(p)
    except MeasurementError as exc:
        msg = str(exc)
        assert msg and msg.isprintable() and "\n" not in msg, repr(msg)
        return
    check_valid(d)
    # the fast path and the line-by-line scan agree on every file that loads
    text = _read_text(p)
    header = _header(text, p)
    keep = [i for i, h in enumerate(header) if h in REQUIRED or h in OPTIONAL]
    cols, lines = _scan(text, header, keep, str(p))
    for c, arr in zip(keep, cols, strict=True):
        np.testing.assert_array_equal(d[header[c]], arr)
    assert len(lines) == len(d["time"])


@settings(derandomize=True, max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(raw=_mutated(), gz=st.booleans())
def test_fuzz_mutations_of_a_valid_file(tmp_path, raw, gz):
    if gz:
        _check_loader(tmp_path, gzip.compress(raw, mtime=0), "f.csv.gz")
    else:
        _check_loader(tmp_path, raw, "f.csv")


@settings(derandomize=True, max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(raw=st.one_of(st.binary(max_size=300),
                     st.text(st.sampled_from(list("0123456789.,-+e\n\r\" ;tim")), max_size=300)
                     .map(lambda s: (",".join(REQUIRED) + "\n" + s).encode())))
def test_fuzz_arbitrary_bytes(tmp_path, raw):
    _check_loader(tmp_path, raw, "b.csv")


_BOUNDED = {"q_ref": 100.0, "q_meas": 100.0, "theta_meas": 1e4, "current": 0.12 / 0.035 * 100,
            "tau_cmd": 12.0}


@settings(derandomize=True, max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(column=st.sampled_from([c for c in REQUIRED if c != "time"] + ["tau_sensor_1"]),
       row=st.integers(0, N - 1), factor=st.floats(1.0001, 1e300), negative=st.booleans(),
       quoted_rows=st.booleans())
def test_fuzz_physically_absurd_values(tmp_path, column, row, factor, negative, quoted_rows):
    """Any value beyond what the arm can produce is refused naming its line and column, on
    the fast path and on the line-by-line scan (a quoted field spanning lines before it)."""
    stem = column.rsplit("_", 1)[0]
    bound = _BOUNDED.get(stem, 1200.0)
    rows = small_rows(extra=("tau_sensor_1", "note"))
    for r in rows[1:]:
        for j in range(1, len(r)):
            r[j] = "0.5"
    value = (-1 if negative else 1) * bound * factor
    rows[row + 1][rows[0].index(column)] = repr(value)
    line = row + 2
    if quoted_rows:  # an unused field of line 2 spans two lines: later samples move down
        rows[1][-1] = '"a\nb"'
        line += row > 0
    p = write(tmp_path, text_of(rows), "absurd.csv")
    with pytest.raises(MeasurementError) as ei:
        load_measurements(p)
    msg = str(ei.value)
    assert f"line {line}, column {column}: " in msg and "beyond what the arm" in msg, msg


def test_fast_path_refuses_what_the_scan_refuses():
    text = text_of(small_rows())
    header = _header(text, "x")  # type: ignore[arg-type]
    keep = list(range(len(header)))
    assert _fast(text, len(header), keep) is not None
    for bad in ("1_0", "nan", "1e400", "", "\u0661"):
        assert _fast(text.replace("3.4", bad, 1), len(header), keep) is None
    assert math.isfinite(float(_fast(text, len(header), keep)[0][-1]))


# ---------------------------------------------------------------- command line


@pytest.mark.parametrize("content", [
    b"time;q_ref_1\n0;1\n",
    b"\x00\xff\xfe\x1f junk",
    text_of(small_rows()).replace("2.3", "oops\x1b", 1).encode(),
])
def test_cli_replay_refuses_a_bad_file_with_one_line(tmp_path, content):
    p = write(tmp_path, content, "bad.csv")
    r = subprocess.run([sys.executable, "-m", "mrm_cosim.cli", "replay", str(p), "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert str(p) in r.stderr and "error" in r.stderr
    assert not (tmp_path / "out").exists()
