"""The `jaxwheel sensitivity` and `jaxwheel tune` subcommands.

[`register`][] adds both to an `argparse` subparsers object; each sets
`func=handler`, where `handler(args) -> int` is the exit status.
"""

import argparse
import json
import math

import numpy as np

from ._common import (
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
    from .._tuning.objectives import objective_by_name

    if args.objective in _SPEEDLESS:
        if args.speed is not None:
            raise CommandError(
                f"--speed is not used by --objective {args.objective} (it finds a "
                "speed; params.speed is ignored)."
            )
        args.speed_default = None
    return objective_by_name(args.objective), make_params(args)


def _run_sensitivity(args) -> int:
    from .._tuning.sensitivity import sensitivity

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
        from ..plot import plot_sensitivity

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


_OPERATORS = (">=", "<=", "==")


def _parse_constraints(items):
    """`--constraint NAME>=VALUE` (or `<=`, `==`): NAME an objective (`critical`,
    `hopf`, ...), a field, or a difference of two fields (`static_friction-
    kinetic_friction`)."""
    from .._tuning.objectives import objective_by_name
    from .._tuning.tune_types import Constraint
    from .._wheelset.params import field_names

    out = []
    for item in items or []:
        for op in _OPERATORS:
            name, sep, value = item.partition(op)
            if sep:
                break
        else:
            raise CommandError(
                f"--constraint expects NAME>=VALUE, NAME<=VALUE or NAME==VALUE, got "
                f"{item!r}."
            )
        name = name.strip()
        try:
            bound = float(value)
        except ValueError:
            raise CommandError(
                f"--constraint expects a number after {op}, got {item!r}."
            ) from None
        if not math.isfinite(bound):
            raise CommandError(f"--constraint needs a finite bound, got {item!r}.")
        fields = field_names()
        if name in _OBJECTIVES:
            function = objective_by_name(name)
        elif name in fields:
            function = _field(name)
        elif "-" in name and all(f.strip() in fields for f in name.split("-", 1)):
            a, b = (f.strip() for f in name.split("-", 1))
            function = _difference(a, b)
        else:
            raise CommandError(
                f"--constraint: {name!r} is neither an objective {_OBJECTIVES} nor a "
                "WheelsetParams field (or FIELD-FIELD)."
            )
        lower = bound if op in (">=", "==") else None
        upper = bound if op in ("<=", "==") else None
        out.append(Constraint(function, lower=lower, upper=upper, name=name))
    return out


def _field(name):
    def value(p):
        return getattr(p, name)

    return value


def _difference(a, b):
    def value(p):
        return getattr(p, a) - getattr(p, b)

    return value


def _run_tune(args) -> int:
    from .._tuning.tune import tune

    objective, params = _objective(args)
    free = tuple(args.free)
    bounds = _parse_bounds(args.bounds, free)
    constraints = _parse_constraints(args.constraint)
    maximize = args.maximize
    if args.target is not None:
        if maximize is not None:
            raise CommandError("--target excludes --maximize and --minimize.")
        if not math.isfinite(args.target):
            raise CommandError(f"--target must be finite, got {args.target}.")
        maximize = False
    if maximize is None:
        maximize = args.objective in _MAXIMISED
    import warnings

    try:
        with warnings.catch_warnings():
            # the text output says it (the JSON has "converged" and "reason")
            warnings.simplefilter("ignore", UserWarning)
            res = tune(
                objective,
                params,
                free,
                bounds=bounds,
                maximize=maximize,
                target=args.target,
                constraints=constraints,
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
    if args.target is not None:
        what = f"solve {args.objective} = {args.target:g}"
    else:
        what = ("maximise" if maximize else "minimise") + f" {args.objective}"
    print(f"tune: {what} over {', '.join(free)}")
    best = int(res.best_start)
    print(f"  before  {float(res.initial_value):.8g}")
    print(f"  after   {float(res.value):.8g}  ({int(res.num_steps[best])} steps)")
    active = dict(res.active_bounds)
    for name, value in zip(free, np.asarray(res.optimum)):
        lo, hi = bounds.get(name, (0.0, math.inf))
        on = f"  (on its {active[name]} bound)" if name in active else ""
        print(f"  {name:<24} {value:.8g}   bounds [{lo:g}, {hi:g}]{on}")
    for name, value, act, mul in zip(
        res.constraint_names,
        np.asarray(res.constraint_values),
        np.asarray(res.constraint_active),
        np.asarray(res.constraint_multipliers),
    ):
        state = f"active, multiplier {mul:.6g}" if act else "inactive"
        print(f"  constraint {name:<13} {value:.8g}   {state}")
    pg = float(res.projected_gradient[best])
    last = (
        f"projected gradient {pg:.3g}"
        if math.isfinite(pg)
        else f"residual {float(res.residual[best]):.3g}"
    )
    if bool(res.converged[best]):
        print(f"  converged ({last})")
    else:
        print(f"  warning: not converged: {res.reason[best]}; last {last}")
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
        help="optimise an objective over chosen parameters within bounds and "
        "constraints, or solve objective = target",
        description="Projected quasi-Newton (bounds reached exactly, KKT test) with "
        "an augmented Lagrangian for --constraint; speeds (hopf, critical) are "
        "maximised and the responses minimised unless --maximize or --minimize "
        "says otherwise; --target solves objective = target instead.",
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
        "--target",
        type=float,
        default=None,
        metavar="VALUE",
        help="solve objective = VALUE (Newton for one parameter, least squares for "
        "several) instead of optimising",
    )
    tun.add_argument(
        "--constraint",
        action="append",
        metavar="NAME>=VALUE",
        help="a constraint (repeatable; >=, <= or ==): NAME an objective (e.g. "
        "critical>=50), a field or FIELD-FIELD (static_friction-kinetic_friction>=100)",
    )
    tun.add_argument(
        "--static-at-least-kinetic",
        action="store_true",
        help="keep static_friction >= kinetic_friction",
    )
    tun.add_argument(
        "--max-steps",
        type=positive_int,
        default=100,
        help="most quasi-Newton steps (each with a line search)",
    )
    tun.set_defaults(func=_run_tune)
