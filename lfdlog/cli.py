"""The ``lfdlog`` command line. Each subcommand is a function returning an exit code;
errors of lfdlog (and refused input) are caught once, here at the edge."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np

from . import __version__
from .errors import LfdlogError


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _cmd_demo(args: argparse.Namespace) -> int:
    """Fit a TP-GMM with BIC-chosen K to synthetic reaching demos and report what it did."""
    from learner.synthetic import random_situations, reaching_model, sample_demos
    from learner.tpgmm import select_by_bic

    rng = np.random.default_rng(args.seed)
    t = np.linspace(0.0, 1.0, args.samples)
    truth = reaching_model()
    train = random_situations(args.demos, rng)
    held_out = random_situations(56, rng)
    demos = sample_demos(truth, train, t, noise=args.noise, rng=rng)
    print(
        f"data: {args.demos} synthetic reaching demos x {args.samples} samples, 2 task frames "
        f"(start, rotated target), from a known 4-component TP-GMM + {args.noise * 1000:.1f} mm smooth noise"
    )

    t0 = time.perf_counter()
    model, scores = select_by_bic(demos, train, range(1, args.kmax + 1), reg=args.reg)
    fit_ms = (time.perf_counter() - t0) * 1e3
    print(f"BIC over K = 1..{args.kmax} ({fit_ms:.1f} ms for all fits):")
    for k, b in scores.items():
        mark = "  <- chosen" if k == model.n_components else ""
        print(f"  K={k}: BIC {b:12.1f}{mark}")
    print(f"chosen model: K={model.n_components}, {model.n_iter_} EM steps, converged={model.converged_}")

    for method in ("gmr_then_product", "product_then_gmr"):
        t0 = time.perf_counter()
        mean, _ = model.reproduce_batch(t, held_out, method=method)
        repro_ms = (time.perf_counter() - t0) * 1e3
        ref, _ = truth.reproduce_batch(t, held_out, method=method)
        err = np.linalg.norm(mean - ref, axis=-1) * 100.0
        print(
            f"{method}: 56 held-out situations in {repro_ms:.1f} ms; distance to the known model's "
            f"reproduction: mean {err.mean():.2f} cm, end point mean {err[:, -1].mean():.2f} cm, max {err.max():.2f} cm"
        )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lfdlog", description=__doc__)
    parser.add_argument("--version", action="version", version=f"lfdlog {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="TP-GMM demo: fit synthetic reaching demos, choose K by BIC, reproduce")
    demo.add_argument("--demos", type=_positive_int, default=6, help="number of demonstrations (default 6)")
    demo.add_argument("--samples", type=_positive_int, default=100, help="samples per demonstration (default 100)")
    demo.add_argument("--kmax", type=_positive_int, default=8, help="largest K tried by BIC (default 8)")
    demo.add_argument("--reg", type=float, default=1e-6, help="covariance regularisation in m^2 (default 1e-6)")
    demo.add_argument("--noise", type=float, default=0.002, help="demo noise in metres (default 0.002)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    demo.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (LfdlogError, ValueError) as exc:
        print(f"lfdlog {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
