"""Strict reader of measurement files (docs/measurements.md section 1).

A file is plain CSV or gzip-compressed CSV (``.csv.gz``), UTF-8 (a byte-order mark is accepted),
comma separated, with one header row; LF, CRLF and CR line endings, quoted fields (as the
:mod:`csv` module reads them) and empty lines at the end of the file are accepted.

A file is refused with :class:`MeasurementError` when it lacks a required column, holds a
non-numeric, empty, NaN or infinite value (``1e400`` overflows to infinity) in a column the tools
use, has a time column that does not start at 0, is not strictly increasing or has an irregular
sample period, or is not well-formed (duplicated or empty header names, a line with too many or
too few fields, an empty line between data lines, bytes that are not UTF-8 text).

Every message is one line and names the file, the **line** and, where one applies, the column.
Line numbers are 1-based physical lines of the (decompressed) file as a text editor shows them:
the header is line 1, so the first sample is line 2 (a record whose quoted field spans several
lines is named by the line it starts on). Offending values are quoted with ``repr`` and cut to
a few dozen characters, so no byte of the file can break a message over lines.

Values no sensor of the arm can produce are refused too, naming the line and column
(:func:`physical_limits`): a link angle (``q_ref_i``, ``q_meas_i``) beyond +-100 rad, a motor
angle beyond ``gamma`` times that, a current beyond 100 x ``tau_max / K_t``, a torque command
beyond 100 x ``tau_max``, a joint torque beyond 100 x ``gamma tau_max``, and a sample period
under 1 us. The factor 100 leaves room for any real arm of the model's family while keeping
out values (``1e300``) that would turn every later result into NaN.

Values of columns the tools do not use are not checked (only the field count of their rows is);
:func:`extra_columns` lists them so a tool can say it ignores them.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import re
import zlib
from pathlib import Path

import numpy as np

#: stems of the columns every joint i needs (``q_ref_i``, ...) and of the optional ones
REQUIRED_STEMS: tuple[str, ...] = ("q_ref", "tau_cmd", "current", "theta_meas", "q_meas")
OPTIONAL_STEMS: tuple[str, ...] = ("tau_sensor",)
#: a column of joint i: one of the stems above, then ``_i`` (i = 1, 2, ...)
_JOINT_COLUMN = re.compile(r"(" + "|".join(REQUIRED_STEMS + OPTIONAL_STEMS) + r")_([1-9][0-9]*)")
#: the most joints a file may describe (as an arm file, mrm_cosim.arm.MAX_JOINTS)
MAX_FILE_JOINTS = 7


def required_columns(n: int) -> tuple[str, ...]:
    """The required columns of an ``n``-joint file, in the order ``synth`` writes them:
    ``time``, then each stem of :data:`REQUIRED_STEMS` for joints 1..n."""
    return ("time",) + tuple(f"{s}_{i}" for s in REQUIRED_STEMS for i in range(1, n + 1))


def optional_columns(n: int) -> tuple[str, ...]:
    """The optional columns of an ``n``-joint file (joint torque sensors)."""
    return tuple(f"{s}_{i}" for s in OPTIONAL_STEMS for i in range(1, n + 1))


#: the columns of a file of the reference 2-DOF arm
REQUIRED: tuple[str, ...] = required_columns(2)
OPTIONAL: tuple[str, ...] = optional_columns(2)
#: relative tolerance on the sample period: every ``time[k+1] - time[k]`` must be within
#: ``PERIOD_RTOL`` of the file's mean period (files print time with ~10 significant digits)
PERIOD_RTOL = 1e-6

#: a decimal number, ASCII only (``float`` alone would also take ``1_0``, Unicode digits, nan)
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
#: characters outside a number's alphabet (plus the blanks ``float`` strips), for the fast path
_NOT_NUMBER_CHARS = re.compile(r"[^0-9eE+\-. \t]")
_SHOW_MAX = 40
#: largest link angle a file may hold (rad): about 16 turns, far beyond any joint's travel
LINK_ANGLE_MAX = 100.0
#: factor between the motor's range (current, torque) and the largest value a file may hold
RANGE_FACTOR = 100.0
#: shortest sample period (s) a file may have; the arm's sensors sample at about 1 kHz
MIN_PERIOD = 1e-6
#: the diagnosis (compare, diagnose, improve) needs this much data, in seconds, whatever the
#: sample period: its windows and noise estimates are set in seconds
DIAGNOSIS_MIN_DURATION = 2.0
#: and samples at least this often (s): its smoothing windows (21 and 41 samples) are tuned at
#: 1 kHz; at 2 ms they span 0.08 s, beyond that they blur the joints' 50-100 Hz vibration
DIAGNOSIS_MAX_PERIOD = 0.002


class MeasurementError(ValueError):
    """A file that breaks a rule of docs/measurements.md section 3 (one-line message)."""

    def __init__(self, message: str) -> None:
        # a safety net: every value is repr'd where it is put into a message, but no message
        # may ever span lines whatever the file holds
        if not message.isprintable():
            message = "".join(c if c.isprintable() else repr(c)[1:-1] for c in message)
        super().__init__(message)


def _show(s: str) -> str:
    """A value of the file for a message: repr'd (one line) and cut when long."""
    if len(s) > _SHOW_MAX:
        return f"{s[:_SHOW_MAX]!r}... ({len(s)} characters)"
    return repr(s)


def _name(path: Path) -> str:
    s = str(path)
    return s if s.isprintable() else repr(s)


def _read_text(path: Path) -> str:
    p = _name(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise MeasurementError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as exc:
            raise MeasurementError(f"{p}: not a valid gzip file ({exc})") from None
    elif path.name.lower().endswith(".gz"):
        raise MeasurementError(f"{p}: the name ends in .gz but the file is not gzip-compressed")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        hint = " (UTF-16? save the file as UTF-8)" if raw[:2] in (b"\xff\xfe", b"\xfe\xff") else ""
        raise MeasurementError(f"{p}: line {line}: not UTF-8 text (byte 0x{raw[exc.start]:02x} "
                               f"at offset {exc.start}){hint}") from None
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def _blank(rec: list[str]) -> bool:
    return not any(f.strip() for f in rec)


def file_joints(header: list[str]) -> int:
    """The joint count a header describes: the highest ``i`` of its joint columns
    (``q_ref_i``, ..., ``tau_sensor_i``), 0 when it has none."""
    idx = [int(m.group(2)) for m in map(_JOINT_COLUMN.fullmatch, header) if m]
    return max(idx, default=0)


def _arm_joints(arm) -> int | None:
    """Joints of the arm a file is checked against: an :class:`mrm_cosim.arm.Arm`'s ``n``,
    2 for :class:`mrm_cosim.params.ArmParams`, None (any count) for no arm."""
    if arm is None:
        return None
    return int(getattr(arm, "n", 2))


def _header(text: str, path: Path, n_arm: int | None = None) -> list[str]:
    """The checked header (line 1), names stripped of surrounding blanks.

    The file's joint count N is the highest ``i`` of its joint columns; every required column
    of joints 1..N must be there (and of joints 1..``n_arm`` when an arm is given, which must
    not have fewer joints than the file).
    """
    p = _name(path)
    if not text.strip():
        raise MeasurementError(f"{p}: empty file, expected a header row starting with time")
    reader = csv.reader(io.StringIO(text))
    try:
        rec = next(reader)
    except csv.Error as exc:
        raise MeasurementError(f"{p}: line 1 (header): not valid CSV ({exc})") from None
    if _blank(rec):
        raise MeasurementError(f"{p}: line 1 is empty, expected the header row (time,...)")
    header = [h.strip() for h in rec]
    n_file = file_joints(header)
    if n_file > MAX_FILE_JOINTS:
        col = next(h for h in header if (m := _JOINT_COLUMN.fullmatch(h))
                   and int(m.group(2)) == n_file)
        raise MeasurementError(f"{p}: line 1 (header): column {_show(col)} is for joint "
                               f"{n_file}; an arm has at most {MAX_FILE_JOINTS} joints")
    if n_arm is not None and n_file > n_arm:
        col = next(h for h in header if (m := _JOINT_COLUMN.fullmatch(h))
                   and int(m.group(2)) == n_file)
        raise MeasurementError(f"{p}: line 1 (header): column {_show(col)} is for joint "
                               f"{n_file}, but the arm has {n_arm} joint"
                               f"{'s' if n_arm != 1 else ''} (columns _1.._{n_arm})")
    n = max(n_file, n_arm or 0, 1)
    missing = [c for c in required_columns(n) if c not in header]
    if missing:
        msg = (f"{p}: line 1 (header): missing required column{'s' if len(missing) > 1 else ''} "
               + ", ".join(missing))
        seps = [s for s in (";", "\t", "|") if s in rec[0]]
        if len(rec) == 1 and seps:
            msg += (f"; the header is a single field holding {seps[0]!r}: the file may not be "
                    "comma-separated (it must be)")
        elif len(rec) == 1:
            msg += "; the header is a single field: the file may not be comma-separated"
        else:
            folded = {h.lower(): h for h in header}
            near = [folded[c] for c in missing if c in folded]
            if near:
                msg += f" (found {_show(near[0])}: names are case-sensitive)"
            elif n_arm is None and n_file > 1:
                msg += f" (the file has columns for joints 1..{n_file})"
        raise MeasurementError(msg)
    if header[0] != "time":
        raise MeasurementError(f"{p}: line 1 (header): the first column must be time, found "
                               f"{_show(header[0])}")
    seen: set[str] = set()
    for i, h in enumerate(header):
        if not h:
            raise MeasurementError(f"{p}: line 1 (header): column {i + 1} has no name")
        if h in seen:
            raise MeasurementError(f"{p}: line 1 (header): column {_show(h)} appears twice "
                                   f"(again as column {i + 1})")
        seen.add(h)
    return header


def _number(field: str, column: str, line: int, p: str) -> float:
    s = field.strip(" \t")
    where = f"{p}: line {line}, column {column}"
    if _NUMBER.fullmatch(s):
        v = float(s)
        if not math.isfinite(v):
            raise MeasurementError(f"{where}: {_show(field)} is not a finite number (it "
                                   "overflows to infinity)")
        return v
    if s.lower().lstrip("+-") in ("nan", "inf", "infinity"):
        raise MeasurementError(f"{where}: {_show(field)}: NaN or infinite values are refused")
    if not s:
        raise MeasurementError(f"{where}: empty value")
    raise MeasurementError(f"{where}: non-numeric value {_show(field)}")


def _fast(text: str, ncol: int, keep: list[int]) -> list[np.ndarray] | None:
    """The kept columns if every rule of the cells holds, else None (then :func:`_scan` tells
    what is wrong and where). Accepts exactly what :func:`_scan` accepts, only faster."""
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error:
        return None
    body = rows[1:]
    while body and _blank(body[-1]):
        body.pop()
    if len(body) < 2 or any(len(r) != ncol for r in body):
        return None
    out = []
    for i in keep:
        col = [r[i] for r in body]
        # with only these characters, float() takes exactly the _NUMBER grammar (plus blanks)
        if _NOT_NUMBER_CHARS.search("".join(col)):
            return None
        try:
            arr = np.fromiter(map(float, col), dtype=float, count=len(col))
        except ValueError:
            return None
        if not np.isfinite(arr).all():
            return None
        out.append(arr)
    return out


def _scan(text: str, header: list[str], keep: list[int], p: str) -> tuple[list[np.ndarray],
                                                                          list[int]]:
    """Row by row, with line numbers: the kept columns and the line of each sample; raises
    :class:`MeasurementError` at the first broken rule (in file order)."""
    ncol = len(header)
    cols: list[list[float]] = [[] for _ in keep]
    lines: list[int] = []
    reader = csv.reader(io.StringIO(text))
    prev = 0
    blank_at = None
    try:
        for k, rec in enumerate(reader):
            start, prev = prev + 1, reader.line_num
            if k == 0:
                continue
            if _blank(rec):
                if blank_at is None:
                    blank_at = start
                continue
            if blank_at is not None:
                raise MeasurementError(f"{p}: line {blank_at} is empty; empty lines are allowed "
                                       "only at the end of the file")
            if len(rec) != ncol:
                n = len(rec)
                detail = (f"column {_show(header[n])} and after are missing" if n < ncol else
                          f"{n - ncol} extra after the last column {_show(header[-1])}")
                span = (f"; a quoted field runs over lines {start}-{prev} (unbalanced quote?)"
                        if prev > start else "")
                raise MeasurementError(f"{p}: line {start}: {n} field{'s' if n != 1 else ''} "
                                       f"where the header has {ncol} ({detail}){span}")
            for j, i in enumerate(keep):
                cols[j].append(_number(rec[i], header[i], start, p))
            lines.append(start)
    except csv.Error as exc:
        # the record that broke starts on line prev + 1; the reader may have run far past it
        # (a quote that is never closed swallows the lines after it)
        line = prev + 1
        if reader.line_num > line or "field limit" in str(exc):
            raise MeasurementError(f"{p}: line {line}: a quoted field starts here and does not "
                                   f"end (unbalanced quote?); the reader gave up at line "
                                   f"{max(reader.line_num, line)} ({exc})") from None
        raise MeasurementError(f"{p}: line {line}: not valid CSV ({exc})") from None
    if len(lines) < 2:
        where = "nothing follows the header (line 1)" if not lines else \
            f"line {lines[0]} is the only one"
        raise MeasurementError(f"{p}: column time: at least 2 data rows are needed to define the "
                               f"sample period; {where}")
    return [np.array(c, dtype=float) for c in cols], lines


def _time_problem(t: np.ndarray) -> tuple[int, str] | None:
    """(index of the offending sample, message) or None when time is fine."""
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        k = int(bad[0]) + 1
        return k, (f"{float(t[k])!r} is not after the previous sample's {float(t[k - 1])!r}: "
                   "time must be strictly increasing")
    h = (t[-1] - t[0]) / (len(t) - 1)
    if h < MIN_PERIOD:
        return 1, (f"sample period {h:.6g} s is under {MIN_PERIOD:g} s: no sensor of the arm "
                   "samples that fast (is time in seconds?)")
    if abs(t[0]) > PERIOD_RTOL * h:
        return 0, f"time must start at 0, starts at {float(t[0])!r}"
    tol = PERIOD_RTOL * h + 16 * np.finfo(float).eps * max(abs(t[0]), abs(t[-1]))
    irregular = np.flatnonzero(np.abs(dt - h) > tol)
    if irregular.size:
        k = int(irregular[0]) + 1
        return k, (f"irregular sample period: {dt[k - 1]:.10g} s since the previous sample, the "
                   f"file's mean period is {h:.10g} s (relative tolerance {PERIOD_RTOL:g})")
    return None


def physical_limits(arm=None, n: int | None = None) -> dict[str, tuple[float, str, str]]:
    """Column -> (largest magnitude a file may hold, unit, where the bound comes from).

    Parameters
    ----------
    arm : mrm_cosim.arm.Arm or mrm_cosim.params.ArmParams, optional
        The arm the file is compared with (default: the reference arm); the current and
        torque bounds of joint i scale with its module's ``tau_max``, ``K_t`` and ``gamma``.
    n : int, optional
        Joints of the file (default: the arm's); without an arm every joint is the
        reference module.
    """
    from mrm_cosim.params import ArmParams

    if arm is not None and hasattr(arm, "joints"):
        modules = list(arm.joints)
    else:
        modules = [ArmParams() if arm is None else arm] * (2 if n is None else n)
    n = len(modules) if n is None else n
    f = RANGE_FACTOR
    out: dict[str, tuple[float, str, str]] = {}
    for i in range(1, n + 1):
        a = modules[min(i, len(modules)) - 1]
        out.update({
            f"q_ref_{i}": (LINK_ANGLE_MAX, "rad", "a link angle"),
            f"q_meas_{i}": (LINK_ANGLE_MAX, "rad", "a link angle"),
            f"theta_meas_{i}": (LINK_ANGLE_MAX * a.gamma, "rad",
                                f"a motor angle: gamma x {LINK_ANGLE_MAX:g} rad"),
            f"current_{i}": (f * a.tau_max / a.K_t, "A", f"{f:g} x tau_max / K_t"),
            f"tau_cmd_{i}": (f * a.tau_max, "N.m", f"{f:g} x tau_max"),
            f"tau_sensor_{i}": (f * a.tau_max * a.gamma, "N.m", f"{f:g} x gamma x tau_max"),
        })
    return out


def _absurd(cols: dict[str, np.ndarray], limits: dict) -> tuple[int, str, str] | None:
    """(sample index, column, message) of the first value in file order beyond its physical
    bound, or None."""
    first = None
    for name, arr in cols.items():
        if name not in limits:
            continue
        stem = name.rsplit("_", 1)[0]
        bound, unit, why = limits[name]
        bad = np.flatnonzero(~(np.abs(arr) <= bound))
        if bad.size and (first is None or bad[0] < first[0]):
            k = int(bad[0])
            first = (k, name, f"{float(arr[k])!r} {unit} is beyond what the arm can produce "
                              f"(|{stem}| <= {bound:g} {unit}, {why})")
    return first


def load_measurements(path: str | Path, *, arm=None) -> dict[str, np.ndarray]:
    """Read and validate a measurement file; returns column name -> float array.

    The file's joint count N is the highest ``i`` of its joint columns (``q_ref_i``, ...):
    every required column of joints 1..N must be there (docs/measurements.md section 1).
    With ``arm`` (an :class:`mrm_cosim.arm.Arm` of n joints, or
    :class:`mrm_cosim.params.ArmParams`, n = 2) the file must have exactly n joints.

    The dict holds the required columns and those optional ones the file has, in file order;
    other columns are not returned (see :func:`extra_columns`). Raises
    :class:`MeasurementError` (one line naming the file, the line, header = line 1, and the
    column) when the file breaks a rule of docs/measurements.md section 3 or holds a value no
    sensor of ``arm`` (default: the reference module on every joint) can produce
    (:func:`physical_limits`); never any other exception for what the file holds.
    """
    path = Path(path)
    p = _name(path)
    text = _read_text(path)
    header = _header(text, path, _arm_joints(arm))
    n = max(file_joints(header), 1)
    limits = physical_limits(arm, n)
    used = set(required_columns(n) + optional_columns(n))
    keep = [i for i, h in enumerate(header) if h in used]
    cols = _fast(text, len(header), keep)
    if (cols is None or _time_problem(cols[0]) is not None
            or _absurd({header[i]: c for i, c in zip(keep, cols, strict=True)}, limits)):
        # the slow scan knows the line of every sample (a quoted field may span lines)
        cols, lines = _scan(text, header, keep, p)
        problem = _time_problem(cols[0])
        if problem is not None:
            k, msg = problem
            raise MeasurementError(f"{p}: line {lines[k]}, column time: {msg}")
        absurd = _absurd({header[i]: c for i, c in zip(keep, cols, strict=True)}, limits)
        if absurd is not None:
            k, name, msg = absurd
            raise MeasurementError(f"{p}: line {lines[k]}, column {name}: {msg}")
    return {header[i]: c for i, c in zip(keep, cols, strict=True)}


def check_for_diagnosis(data: dict[str, np.ndarray], source: str | Path) -> None:
    """Refuse a loaded file too short or too coarse for the diagnosis tools.

    Raises
    ------
    MeasurementError
        One line naming ``source``: less than :data:`DIAGNOSIS_MIN_DURATION` seconds of data,
        or a sample period above :data:`DIAGNOSIS_MAX_PERIOD`.
    """
    t = data["time"]
    h = float(t[1] - t[0])
    duration = float(t[-1] - t[0])
    p = _name(Path(source))
    if duration < DIAGNOSIS_MIN_DURATION - 0.5 * h:
        raise MeasurementError(f"{p}: {duration:g} s of data ({len(t)} samples every {h:g} s); "
                               f"the diagnosis needs at least {DIAGNOSIS_MIN_DURATION:g} s")
    if h > DIAGNOSIS_MAX_PERIOD * (1 + 1e-9):
        raise MeasurementError(f"{p}: sample period {h:g} s; the diagnosis needs samples at "
                               f"least every {DIAGNOSIS_MAX_PERIOD * 1e3:g} ms (it resolves "
                               "the joints' vibration)")


def extra_columns(path: str | Path) -> list[str]:
    """Header names a tool does not use (to say so); raises :class:`MeasurementError` when the
    file cannot be read or its header breaks a rule."""
    path = Path(path)
    header = _header(_read_text(path), path)
    n = max(file_joints(header), 1)
    return [h for h in header if h not in required_columns(n) + optional_columns(n)]
