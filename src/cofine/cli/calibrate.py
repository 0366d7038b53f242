"""`cofine calibrate CAL_SCORES --alpha 0.05 --out CALIB.json`: Algorithm 1 on a calibration scores file."""

from __future__ import annotations

import argparse
import sys

from cofine.conformal import calibrate, calibration_record, check_alpha, full_sets_message, write_calibration
from cofine.errors import CofineError
from cofine.io import check_output_file
from cofine.scores_file import as_arrays, read_scores


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="compute the conformal threshold delta from calibration scores (Algorithm 1)",
        description="Nonconformity r_i = 1 - min_t g(tau_i(t)|l_i(t)) (eq. 2), q = the ceil((D+1)(1-alpha))-th "
        "smallest r_i, delta = 1 - q; prediction sets are C(t) = {a : g(a|l(t)) >= delta} (eq. 1).",
    )
    p.add_argument(
        "scores", metavar="CAL_SCORES", help="scores file of the calibration set (from `cofine score`)"
    )
    p.add_argument(
        "--alpha", type=float, default=0.05, help="miscoverage level alpha in (0, 1) (default 0.05)"
    )
    p.add_argument("--out", required=True, metavar="CALIB.json", help="calibration file to write")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    alpha = check_alpha(args.alpha)
    out = check_output_file(args.out, "--out", args.overwrite, inputs=[args.scores])
    header, records = read_scores(args.scores)
    if not records:
        raise CofineError(
            f"calibration scores {args.scores} contain no scenarios; score a non-empty calibration set"
        )
    probs, actions, _ = as_arrays(records)
    cal = calibrate(probs, actions, alpha)
    if cal.full_sets:
        print(f"cofine: warning: {full_sets_message(cal)}", file=sys.stderr)
    write_calibration(out, calibration_record(cal, header, args.scores), overwrite=args.overwrite)
    print(
        f"calibrated on D={cal.n} scenarios at 1-alpha={1 - alpha:g}: k={cal.k}, qhat={cal.qhat:.6g}, "
        f"delta={cal.delta:.6g}{' (full sets)' if cal.full_sets else ''}"
    )
    print(f"model: {header.get('model')}  adapter: {header.get('adapter')}  -> {out}")
    return 0
