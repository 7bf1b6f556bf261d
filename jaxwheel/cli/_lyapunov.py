"""The `jaxwheel lyapunov` and `jaxwheel classify` subcommands.

[`register`][] adds both to an `argparse` subparsers object, each with
`func=handler`; a handler prints its result (one JSON object with `--json`) and
returns 0, or 1 when a run failed (stopped at `--max-steps`/`--max-events` or
diverged).
"""

import time

import numpy as np

from ._common import (
    _add_tolerances,
    _emit,
    accepted,
    add_common,
    add_limits,
    CommandError,
    FAILED,
    failed_codes,
    failure_hint,
    finite_float,
    limits,
    make_params,
    parse_state,
    positive_int,
    result_names,
)


def _finite_or_none(values):
    return [float(v) if np.isfinite(v) else None for v in np.ravel(values)]


def _run_lyapunov(args) -> int:
    from .._analysis.lyapunov import lyapunov_spectrum

    params = make_params(args)
    x0 = parse_state(args.x0)
    _check_times(args)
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
        **limits(args),
    )
    elapsed = time.perf_counter() - start
    exponents = np.asarray(spec.exponents)
    stderr = np.asarray(spec.stderr)
    resolved = np.asarray(spec.resolved)
    message = spec.result._enumeration[spec.result]
    name = result_names()[int(spec.result._value)]
    failed = bool(failed_codes(int(spec.result._value)))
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
        "result": name,
        "failed": failed,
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
    if failed:
        lines.append(
            f"failed: an interval's run stopped ({name}): {failure_hint(name)}; the "
            "exponents above are not the attractor's"
        )
    elif message:
        lines.append(f"note: {message}")
    _emit(args, payload, "\n".join(lines))
    return FAILED if failed else 0


def _check_times(args) -> None:
    for option in ("transient", "time", "interval"):
        value = getattr(args, option, None)
        if value is None:  # an interval chosen from the spectrum
            continue
        if not value >= 0 or (option != "transient" and value == 0):
            relation = ">= 0" if option == "transient" else "> 0"
            raise CommandError(f"--{option} must be {relation}, got {value:g}.")


def _run_classify(args) -> int:
    from .._analysis.attractor import classify_attractor
    from .._analysis.classification import AttractorKind, Symmetry

    params = make_params(args)
    x0 = parse_state(args.x0)
    _check_times(args)
    extra = accepted(classify_attractor, limits(args), "classify")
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
        **extra,
    )
    elapsed = time.perf_counter() - start
    kind = AttractorKind(int(c.kind))
    # a run stopped at a limit or diverged (newer classifications say so)
    failed = kind.name == "FAILED"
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
        "failed": failed,
    }
    text = (
        f"V = {float(params.speed):g} m/s from x0 = {x0.tolist()}: {c.describe()} "
        f"({int(c.num_points)} section points after {args.transient:g} s; "
        f"{elapsed:.1f} s wall)"
    )
    if failed:
        text += (
            "\nfailed: the run stopped at a limit or diverged: raise --max-steps/"
            "--max-events (or loosen --rtol/--atol)"
        )
    elif not np.isfinite(lam):
        text += "\n(no exponent needed: the section points decide)"
    _emit(args, payload, text)
    return FAILED if failed else 0


def _add_interval(p) -> None:
    p.add_argument(
        "--interval",
        type=finite_float,
        default=None,
        help="renormalisation interval [s] (default: chosen from a pilot run so "
        "that every exponent is resolved)",
    )


def register(subparsers) -> None:
    """Add the `lyapunov` and `classify` subcommands to `subparsers`."""
    p = subparsers.add_parser(
        "lyapunov", help="Lyapunov spectrum of the nonsmooth flow (QR method)"
    )
    add_common(p, speed_default=50.0)
    p.add_argument("--x0", default="0.01,0,0,0", help="initial state y,ydot,psi,psidot")
    p.add_argument(
        "--time", type=finite_float, default=100.0, help="averaging time [s]"
    )
    p.add_argument(
        "--transient", type=finite_float, default=100.0, help="time before [s]"
    )
    _add_interval(p)
    _add_tolerances(p)
    add_limits(p, 1_000_000, 4096, "per renormalisation interval")
    p.set_defaults(func=_run_lyapunov)

    p = subparsers.add_parser(
        "classify",
        help="attractor type (stationary, period-k, quasi-periodic, chaotic), "
        "symmetry and largest exponent",
    )
    add_common(p, speed_default=50.0)
    p.add_argument("--x0", default="0.01,0,0,0", help="initial state y,ydot,psi,psidot")
    p.add_argument(
        "--transient", type=finite_float, default=100.0, help="time before [s]"
    )
    p.add_argument(
        "--points", type=positive_int, default=100, help="section points to use"
    )
    p.add_argument(
        "--time",
        type=finite_float,
        default=100.0,
        help="averaging time of the exponent [s]",
    )
    _add_interval(p)
    _add_tolerances(p)
    add_limits(p, 10_000_000, 10_000_000, "of the section run")
    p.set_defaults(func=_run_classify)
