"""The `jaxwheel sensitivity` and `jaxwheel tune` subcommands.

[`register`][] adds both to an `argparse` subparsers object; each sets
`func=handler`, where `handler(args) -> int` is the exit status.
"""

import argparse
import json
import math

import numpy as np

from .cli import (
    add_common,
    CommandError,
    fail as _fail,
    make_params,
    positive_int,
    prepare_output,
    save_figure,
)


_OBJECTIVES = ("hopf", "critical", "amplitude", "period", "stick_time", "rms")
_MAXIMISED = ("hopf", "critical")  # the speeds: higher is safer


_SPEEDLESS = ("hopf", "critical")  # objectives that do not depend on params.speed


def _objective(args):
    """The objective, and its parameters (`--speed` in them, not in the objective:
    an objective built with `speed=` pins it, and its derivative in the speed
    would be 0)."""
    from ._objectives import objective_by_name

    if args.objective in _SPEEDLESS:
        if args.speed is not None:
            raise CommandError(
                f"--speed is not used by --objective {args.objective} (it finds a "
                "speed; params.speed is ignored)."
            )
        args.speed_default = None
    return objective_by_name(args.objective), make_params(args)


def _run_sensitivity(args) -> int:
    from ._sensitivity import sensitivity

    objective, params = _objective(args)
    plot = prepare_output(args.plot, "--plot", kind="figure")  # before the work
    try:
        s = sensitivity(objective, params)
    except RuntimeError as e:
        return _fail("sensitivity", str(e))
    payload = s.as_dict()
    if args.objective not in _SPEEDLESS:
        payload["speed"] = float(params.speed)
    if plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        from .plot import plot_sensitivity

        save_figure(plot_sensitivity(s), plot, dpi=120, bbox_inches="tight")
    if args.json:
        print(json.dumps(payload))
    else:
        print(s.table())
    return 0


def _parse_bounds(items, free) -> dict:
    bounds = {}
    for item in items or []:
        name, sep, rng = item.partition("=")
        lo, sep2, hi = rng.partition(":")
        if not sep or not sep2:
            raise CommandError(f"--bounds expects NAME=LO:HI, got {item!r}.")
        try:
            bounds[name.strip()] = (
                float(lo) if lo.strip() else 0.0,
                float(hi) if hi.strip() else math.inf,
            )
        except ValueError:
            raise CommandError(
                f"--bounds expects numbers in NAME=LO:HI, got {item!r}."
            ) from None
    for name in bounds:
        if name not in free:
            raise CommandError(
                f"--bounds names {name!r}, which is not in --parameter {free}."
            )
    return bounds


def _run_tune(args) -> int:
    from ._tune import tune

    objective, params = _objective(args)
    free = tuple(args.free)
    bounds = _parse_bounds(args.bounds, free)
    maximize = args.maximize
    if maximize is None:
        maximize = args.objective in _MAXIMISED
    try:
        res = tune(
            objective,
            params,
            free,
            bounds=bounds,
            maximize=maximize,
            static_at_least_kinetic=args.static_at_least_kinetic,
            max_steps=args.max_steps,
            progress=not args.json,
        )
    except RuntimeError as e:
        return _fail("tune", str(e))
    payload = {"objective": args.objective, **res.as_dict()}
    if args.json:
        print(json.dumps(payload))
        return 0
    what = "maximise" if maximize else "minimise"
    print(f"tune: {what} {args.objective} over {', '.join(free)}")
    print(f"  before  {float(res.initial_value):.8g}")
    print(f"  after   {float(res.value):.8g}  ({int(res.num_steps)} BFGS steps)")
    for name, value in zip(free, np.asarray(res.optimum)):
        lo, hi = bounds.get(name, (0.0, math.inf))
        print(f"  {name:<24} {value:.8g}   bounds [{lo:g}, {hi:g}]")
    if not bool(res.differentiable):
        print("  warning: the objective is not differentiable at the optimum")
    return 0


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--objective",
        choices=_OBJECTIVES,
        default="hopf",
        help="hopf: B(V) = 0 speed; critical: fold of the hunting cycle; amplitude, "
        "period, stick_time: of the hunting cycle at --speed; rms: RMS lateral "
        "acceleration over 5-10 s at --speed",
    )
    # --speed (of the cycle and rms objectives: the speed in the parameters, so that
    # d/d(speed) is reported), --set, --json
    add_common(parser, speed_default=50.0)


def register(subparsers) -> None:
    """Add the `sensitivity` and `tune` subcommands."""
    sens = subparsers.add_parser(
        "sensitivity",
        help="gradient and elasticities of an objective in every parameter",
        description="Differentiate the objective with respect to every "
        "WheelsetParams field; print the gradient and the elasticities "
        "dlnJ/dlnp.",
    )
    _common(sens)
    sens.add_argument("--plot", default=None, metavar="FILE", help="bar plot file")
    sens.set_defaults(func=_run_sensitivity)

    tun = subparsers.add_parser(
        "tune",
        help="optimise an objective over chosen parameters within bounds",
        description="BFGS on the objective in bounded coordinates; speeds (hopf, "
        "critical) are maximised and the responses minimised unless --maximize "
        "or --minimize says otherwise.",
    )
    _common(tun)
    tun.add_argument(
        "--parameter",
        "--free",
        dest="free",
        nargs="+",
        required=True,
        metavar="NAME",
        help="the WheelsetParams fields to optimise over (as diagram's --parameter; "
        "--free is the old spelling)",
    )
    tun.add_argument(
        "--bounds",
        action="append",
        metavar="NAME=LO:HI",
        help="bounds of a free parameter (repeatable; HI may be empty for inf)",
    )
    group = tun.add_mutually_exclusive_group()
    group.add_argument(
        "--maximize",
        dest="maximize",
        action="store_true",
        default=None,
        help="maximise [default: for hopf and critical]",
    )
    group.add_argument(
        "--minimize",
        dest="maximize",
        action="store_false",
        help="minimise [default: for amplitude, period, stick_time, rms]",
    )
    tun.add_argument(
        "--static-at-least-kinetic",
        action="store_true",
        help="keep static_friction >= kinetic_friction",
    )
    tun.add_argument(
        "--max-steps",
        type=positive_int,
        default=30,
        help="most BFGS steps (not solver steps)",
    )
    tun.set_defaults(func=_run_tune)
