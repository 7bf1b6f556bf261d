"""The `jaxwheel lyapunov` and `jaxwheel classify` subcommands.

[`register`][] adds both to an `argparse` subparsers object, each with
`func=handler`; a handler prints its result (one JSON object with `--json`) and
returns 0.
"""

import time

import numpy as np

from .cli import _emit, add_common, make_params, parse_state


def _finite_or_none(values):
    return [float(v) if np.isfinite(v) else None for v in np.ravel(values)]


def _run_lyapunov(args) -> int:
    from ._lyapunov import lyapunov_spectrum

    params = make_params(args)
    x0 = parse_state(args.x0)
    start = time.perf_counter()
    spec = lyapunov_spectrum(
        params,
        x0,
        time=args.time,
        transient=args.transient,
        interval=args.interval,
        rtol=args.rtol,
        atol=args.atol,
        throw=False,
    )
    elapsed = time.perf_counter() - start
    exponents = np.asarray(spec.exponents)
    stderr = np.asarray(spec.stderr)
    resolved = np.asarray(spec.resolved)
    message = spec.result._enumeration[spec.result]
    # an unresolved exponent's value is only a bound near rounding: null, flagged
    shown = np.where(resolved, exponents, np.nan)
    payload = {
        "exponents": _finite_or_none(shown),
        "stderr": _finite_or_none(np.where(resolved, stderr, np.nan)),
        "resolved": [bool(r) for r in resolved],
        "sum": float(np.sum(exponents)) if np.all(resolved) else None,
        "speed": float(params.speed),
        "x0": x0.tolist(),
        "time": args.time,
        "transient": args.transient,
        "interval": spec.interval,
        "rtol": args.rtol,
        "atol": args.atol,
        "message": message,
    }
    chosen = " (chosen from the spectrum)" if args.interval is None else ""
    lines = [
        f"V = {float(params.speed):g} m/s: Lyapunov spectrum (QR method) over "
        f"{args.time:g} s after {args.transient:g} s, renormalised every "
        f"{spec.interval:g} s{chosen} ({elapsed:.1f} s wall)",
    ]
    for i, (lam, err, ok) in enumerate(zip(exponents, stderr, resolved)):
        if ok:
            lines.append(f"  lambda_{i + 1} = {lam: .6g} +- {err:.2g} 1/s")
        else:
            lines.append(
                f"  lambda_{i + 1}: not resolved at this interval (below rounding; "
                "shorten --interval or leave it to its default)"
            )
    if message:
        lines.append(f"note: {message}")
    _emit(args, payload, "\n".join(lines))
    return 0


def _run_classify(args) -> int:
    from ._classify import AttractorKind, classify_attractor, Symmetry

    params = make_params(args)
    x0 = parse_state(args.x0)
    start = time.perf_counter()
    c = classify_attractor(
        params,
        x0,
        transient=args.transient,
        n_points=args.points,
        exponent_time=args.time,
        interval=args.interval,
        rtol=args.rtol,
        atol=args.atol,
    )
    elapsed = time.perf_counter() - start
    kind = AttractorKind(int(c.kind))
    period = int(c.period)
    lam = float(c.largest_exponent)
    payload = {
        "attractor": kind.name.lower(),
        "period": period if kind == AttractorKind.PERIODIC else None,
        "symmetry": Symmetry(int(c.symmetry)).name.lower(),
        "largest_exponent": lam if np.isfinite(lam) else None,
        "exponent_stderr": _finite_or_none([c.exponent_stderr])[0],
        "confidence": _finite_or_none([c.confidence])[0],
        "num_points": int(c.num_points),
        "num_clusters": int(c.num_clusters),
        "speed": float(params.speed),
        "x0": x0.tolist(),
        "transient": args.transient,
    }
    text = (
        f"V = {float(params.speed):g} m/s from x0 = {x0.tolist()}: {c.describe()} "
        f"({int(c.num_points)} section points after {args.transient:g} s; "
        f"{elapsed:.1f} s wall)"
    )
    if not np.isfinite(lam):
        text += "\n(no exponent needed: the section points decide)"
    _emit(args, payload, text)
    return 0


def register(subparsers) -> None:
    """Add the `lyapunov` and `classify` subcommands to `subparsers`."""
    p = subparsers.add_parser(
        "lyapunov", help="Lyapunov spectrum of the nonsmooth flow (QR method)"
    )
    add_common(p, speed_default=50.0)
    p.add_argument("--x0", default="0.01,0,0,0", help="initial state y,ydot,psi,psidot")
    p.add_argument("--time", type=float, default=100.0, help="averaging time [s]")
    p.add_argument("--transient", type=float, default=100.0, help="time before [s]")
    p.add_argument(
        "--interval",
        type=float,
        default=None,
        help="renormalisation interval [s] (default: chosen from a pilot run so "
        "that every exponent is resolved)",
    )
    p.add_argument("--rtol", type=float, default=1e-7)
    p.add_argument("--atol", type=float, default=1e-7)
    p.set_defaults(func=_run_lyapunov)

    p = subparsers.add_parser(
        "classify",
        help="attractor type (stationary, period-k, quasi-periodic, chaotic), "
        "symmetry and largest exponent",
    )
    add_common(p, speed_default=50.0)
    p.add_argument("--x0", default="0.01,0,0,0", help="initial state y,ydot,psi,psidot")
    p.add_argument("--transient", type=float, default=100.0, help="time before [s]")
    p.add_argument("--points", type=int, default=100, help="section points to use")
    p.add_argument(
        "--time", type=float, default=100.0, help="averaging time of the exponent [s]"
    )
    p.add_argument(
        "--interval", type=float, default=0.5, help="renormalisation interval [s]"
    )
    p.add_argument("--rtol", type=float, default=1e-7)
    p.add_argument("--atol", type=float, default=1e-7)
    p.set_defaults(func=_run_classify)
