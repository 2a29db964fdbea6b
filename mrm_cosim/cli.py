"""``mrm-cosim``: a thin command line over the library (fmpy's cli.py is the model).

Every command refuses bad input with one line on stderr and exit status 2; nothing is written
before the input has been checked.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""


def _write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    tmp = path.with_suffix(path.suffix + ".part")
    names = list(cols)
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for row in zip(*(cols[n] for n in names), strict=True):
            w.writerow([repr(float(v)) for v in row])
    tmp.replace(path)


def cmd_build(args: argparse.Namespace) -> int:
    from mrm_cosim.fmi.build import build_all

    for p in build_all(args.out):
        print(p)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Drive the plant from rest with a file's tau_cmd columns and compare with its encoders."""
    from mrm_cosim.measurements import MeasurementError, load_measurements
    from mrm_cosim.plant import simulate_open_loop

    try:
        data = load_measurements(args.data)
    except MeasurementError as exc:
        raise UserError(str(exc)) from None
    h = float(data["time"][1] - data["time"][0])
    n = len(data["time"]) if args.stop_time is None else int(round(args.stop_time / h)) + 1
    if n < 2:
        raise UserError(f"--stop-time {args.stop_time} is shorter than one sample ({h} s)")
    n = min(n, len(data["time"]))
    from mrm_cosim.params import ArmParams

    arm = ArmParams(h_s=h).validate()
    tau = np.column_stack([data["tau_cmd_1"], data["tau_cmd_2"]])[:n]
    sim = simulate_open_loop(tau, arm=arm)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cols = {"time": data["time"][:n]}
    for j in (1, 2):
        for k in ("q", "theta", "tau_f", "theta_meas", "q_meas"):
            cols[f"model.{k}_{j}"] = sim[f"{k}_{j}"]
        cols[f"data.theta_meas_{j}"] = data[f"theta_meas_{j}"][:n]
        cols[f"data.q_meas_{j}"] = data[f"q_meas_{j}"][:n]
    _write_csv(out / "results.csv", cols)
    print(f"replayed {n} samples ({(n - 1) * h:g} s) open loop from rest -> {out / 'results.csv'}")
    for j in (1, 2):
        e = sim[f"q_{j}"] - data[f"q_meas_{j}"][:n]
        print(f"joint {j}: link angle model - encoder: RMS {np.sqrt(np.mean(e**2)):.3g} rad, "
              f"max {np.abs(e).max():.3g} rad")
    print("note: open-loop replays drift within 1-2 s on this arm (Stribeck negative damping)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mrm-cosim", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build every FMU of the project")
    b.add_argument("--out", default="build/fmus", help="output folder (default build/fmus)")
    b.set_defaults(func=cmd_build)
    r = sub.add_parser("replay", help="drive the plant with a measurement file's tau_cmd")
    r.add_argument("data", help="measurement file (.csv or .csv.gz, MEASUREMENTS.md)")
    r.add_argument("--stop-time", type=float, default=None, help="seconds to replay (all)")
    r.add_argument("--out", default="out/replay", help="output folder (default out/replay)")
    r.set_defaults(func=cmd_replay)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"mrm-cosim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mrm-cosim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
