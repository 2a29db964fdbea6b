"""Strict reader of measurement files (MEASUREMENTS.md "File format").

A file is refused, with one line naming the column and the (1-based, header = row 1) row, when
it lacks a required column, holds a non-numeric, NaN or infinite value, has a time column that
is not strictly increasing, or an irregular sample period.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
from pathlib import Path

import numpy as np

REQUIRED: tuple[str, ...] = (
    "time", "q_ref_1", "q_ref_2", "tau_cmd_1", "tau_cmd_2", "current_1", "current_2",
    "theta_meas_1", "theta_meas_2", "q_meas_1", "q_meas_2",
)
OPTIONAL: tuple[str, ...] = ("tau_sensor_1", "tau_sensor_2")
#: relative tolerance on the sample period (the file's time is printed with ~10 digits)
PERIOD_RTOL = 1e-6


class MeasurementError(ValueError):
    """A measurement file that breaks a rule of MEASUREMENTS.md (one-line message)."""


def _open_text(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise MeasurementError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if path.name.endswith(".gz"):
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise MeasurementError(f"{path}: not a valid gzip file ({exc})") from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise MeasurementError(f"{path}: not UTF-8 text") from None


def load_measurements(path: str | Path) -> dict[str, np.ndarray]:
    """Read and validate a measurement file; returns column name -> float array.

    Columns beyond the required and optional ones are kept as read (if numeric) and listed
    under the key ``"_ignored"`` is not added: callers use :func:`extra_columns`.
    """
    path = Path(path)
    text = _open_text(path)
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise MeasurementError(f"{path}: empty file, expected a header row") from None
    header = [h.strip() for h in header]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise MeasurementError(f"{path}: missing required column {missing[0]}"
                               + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    if header[0] != "time":
        raise MeasurementError(f"{path}: the first column must be time, found {header[0]!r}")
    dup = {h for h in header if header.count(h) > 1}
    if dup:
        raise MeasurementError(f"{path}: column {sorted(dup)[0]} appears twice in the header")
    keep = [i for i, h in enumerate(header) if h in REQUIRED or h in OPTIONAL]
    rows: list[list[float]] = []
    for r, line in enumerate(reader, start=2):
        if not line or all(not c.strip() for c in line):
            continue
        if len(line) != len(header):
            raise MeasurementError(f"{path}: row {r} has {len(line)} fields, the header has "
                                   f"{len(header)}")
        vals = []
        for i in keep:
            s = line[i].strip()
            try:
                v = float(s)
            except ValueError:
                raise MeasurementError(f"{path}: column {header[i]}, row {r}: non-numeric "
                                       f"value {s!r}") from None
            if not math.isfinite(v):
                raise MeasurementError(f"{path}: column {header[i]}, row {r}: {s} is not a "
                                       "finite number")
            vals.append(v)
        rows.append(vals)
    if len(rows) < 2:
        raise MeasurementError(f"{path}: needs at least 2 data rows, found {len(rows)}")
    data = np.array(rows, dtype=float)
    out = {header[i]: data[:, k] for k, i in enumerate(keep)}
    t = out["time"]
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        raise MeasurementError(f"{path}: column time, row {bad[0] + 3}: not strictly increasing "
                               f"({t[bad[0] + 1]!r} after {t[bad[0]]!r})")
    h = (t[-1] - t[0]) / (len(t) - 1)
    irregular = np.flatnonzero(np.abs(dt - h) > PERIOD_RTOL * h + 1e-12)
    if irregular.size:
        k = irregular[0]
        raise MeasurementError(f"{path}: column time, row {k + 3}: irregular sample period "
                               f"{dt[k]!r} s (the file's mean is {h!r} s)")
    if abs(t[0]) > PERIOD_RTOL * h:
        raise MeasurementError(f"{path}: column time, row 2: the file must start at 0, "
                               f"starts at {t[0]!r}")
    return out


def extra_columns(path: str | Path) -> list[str]:
    """Header names a tool does not use (to say so)."""
    text = _open_text(Path(path))
    header = next(csv.reader(io.StringIO(text)))
    return [h.strip() for h in header if h.strip() not in REQUIRED + OPTIONAL]
