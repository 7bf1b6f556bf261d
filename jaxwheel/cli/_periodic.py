"""The `jaxwheel critical-speed` and `jaxwheel cycles` subcommands.

[`register`][] adds both to an `argparse` subparsers object; each sets
`func=handler`, where `handler(args) -> int` is the exit status (1 when the shooting
or the continuation fails, a run stopping at `--max-steps`/`--max-events` included).
"""

import argparse
import json

import numpy as np

from ._common import fail as _fail


def _params(args):
    from ._common import make_params

    return make_params(args)


def _shooting(args):
    # the limits of every integration of the shooting (and its transient)
    from .._periodic.orbit import Shooting
    from ._common import limits

    return Shooting(**limits(args))


def _check_transient(args):
    from ._common import CommandError

    if not args.transient >= 0:
        raise CommandError(f"--transient must be >= 0, got {args.transient:g}.")


def _state(text: str) -> np.ndarray:
    from ._common import parse_state

    return parse_state(text)


def _finite(v):
    v = float(v)
    return v if np.isfinite(v) else None


def _pairs(values):
    return [[float(np.real(v)), float(np.imag(v))] for v in np.asarray(values)]


# where the vehicle's search starts on its hunting cycle (README; with the flange the
# start at 80 m/s meets the same fold)
_VEHICLE_START = 75.0


def _run_critical(args) -> int:
    import equinox as eqx

    from .._engine.solution import RESULTS
    from .._periodic.critical import critical_speed
    from .._periodic.critical_result import FoldSearch
    from ._common import refuse_sets

    refuse_sets(args, ("speed",), "critical-speed finds the speed (--start-speed).")
    params = _params(args)
    x0 = _state(args.x0)
    _check_transient(args)
    start_speed, hopf = args.start_speed, not args.no_hopf
    if args.flange and not args.vehicle:
        from ._common import CommandError

        raise CommandError("--flange is a contact of the vehicle: add --vehicle.")
    if args.vehicle:
        from .._systems.flange import Flange
        from .._systems.vehicle import Vehicle

        # the Hopf tools take the wheelset only; the body starts at rest
        params = Vehicle(params, flange=Flange() if args.flange else None)
        x0 = np.r_[x0, 0.0, 0.0]
        start_speed = _VEHICLE_START if start_speed is None else start_speed
        hopf = False
    if not (np.isfinite(args.hunting_amplitude) and args.hunting_amplitude >= 0):
        from ._common import CommandError

        raise CommandError(
            f"--hunting-amplitude must be >= 0, got {args.hunting_amplitude:g}."
        )
    try:
        cs = critical_speed(
            params,
            start_speed=start_speed,
            guess=x0,
            transient=args.transient,
            hopf=hopf,
            search=FoldSearch(
                hunting_amplitude=args.hunting_amplitude, shooting=_shooting(args)
            ),
        )
    except (RuntimeError, eqx.EquinoxRuntimeError) as e:
        return _fail("critical-speed", str(e))
    if cs.result != RESULTS.successful:
        return _fail("critical-speed", RESULTS[cs.result])
    state = np.asarray(cs.state)
    payload = {
        "system": "vehicle" if args.vehicle else "wheelset",
        "flange": bool(args.flange),
        "critical_speed": float(cs.speed),
        "at_hunting_amplitude": bool(cs.at_hunting_amplitude),
        "hopf_speed": _finite(cs.hopf_speed),
        "state": state.tolist(),
        "period": float(cs.period),
        "multipliers": _pairs(cs.map_multipliers),
        "stick_time": float(cs.stick_time),
        "crossing_sliding_speed": _finite(cs.crossing_sliding_speed),
    }
    if args.json:
        print(json.dumps(payload))
        return 0
    system = ""
    if args.vehicle:
        system = " of the vehicle" + (" with a flange" if args.flange else "")
    print(f"Nonlinear critical speed{system} (fold of the hunting-cycle branch)")
    print(f"  critical speed V*    {float(cs.speed):.6f} m/s")
    if payload["at_hunting_amplitude"]:
        print(
            f"                       (the cycle of {1e3 * args.hunting_amplitude:g} mm,"
            " lower than any fold above it)"
        )
    if payload["hopf_speed"] is not None:
        print(f"  Hopf speed B(V) = 0  {float(cs.hopf_speed):.6f} m/s")
    where = "at V*    " if payload["at_hunting_amplitude"] else "at the fold"
    print(
        f"  cycle {where}    y = {state[0]:.6e} m, psi = {state[2]:.6e} rad, "
        f"psidot = {state[3]:.6e} rad/s "
        + ("(section ydot = ydot_c)" if args.vehicle else "(section ydot = 0)")
    )
    print(
        f"  period               {float(cs.period):.6f} s, "
        f"stick time {1e3 * float(cs.stick_time):.4f} ms per period"
    )
    if payload["crossing_sliding_speed"] is not None:
        print(
            "  stick phases appear below "
            f"{payload['crossing_sliding_speed']:.6f} m/s (crossing-sliding)"
        )
    return 0


def _run_cycles(args) -> int:
    import equinox as eqx

    from .._continuation.types import bifurcation_name
    from .._periodic.cycle_continuation import continue_cycles
    from .._periodic.cycle_types import CycleContinuation
    from .._periodic.orbit import periodic_orbit
    from ._common import CommandError, prepare_output, refuse_sets, save_figure

    if args.start == args.stop:
        raise CommandError("need --from and --to to differ.")
    refuse_sets(args, ("speed",), "cycles start at --from and continue to --to.")
    params = _params(args).replace(speed=args.start)
    x0 = _state(args.x0)
    _check_transient(args)
    plot = prepare_output(args.plot, "--plot", kind="figure")  # before the work
    shooting = _shooting(args)
    try:
        orbit = periodic_orbit(params, x0, transient=args.transient, shooting=shooting)
        algorithm = CycleContinuation(ds_max=args.ds_max, shooting=shooting)
        branch = continue_cycles(
            orbit,
            algorithm=algorithm,
            parameter_bounds=(min(args.start, args.stop), max(args.start, args.stop)),
            direction=1 if args.stop > args.start else -1,
            max_points=args.max_points,
        )
    except (RuntimeError, eqx.EquinoxRuntimeError) as e:
        return _fail("cycles", str(e))
    specials = [
        {
            "type": bifurcation_name(s.kind),
            "speed": float(s.parameter),
            "multipliers": _pairs(s.orbit.map_multipliers),
            "state": np.asarray(s.orbit.states[0]).tolist(),
            "period": float(s.orbit.period),
            "rotation_number": _finite(s.rotation_number),
            "trustworthy": bool(s.trustworthy),
        }
        for s in branch.special
    ]
    points = np.asarray(branch.points[:, 0])
    payload = {
        "bifurcations": specials,
        "branch": {
            "speed": np.asarray(branch.parameter).tolist(),
            "y": points[:, 0].tolist(),
            "psi": points[:, 1].tolist(),
            "psidot": points[:, 2].tolist(),
            "period": np.asarray(branch.period).tolist(),
            "stable": np.asarray(branch.stable).tolist(),
            "symmetric": np.asarray(branch.symmetric).tolist(),
            "num_stick": np.asarray(branch.num_stick).tolist(),
            "max_multiplier": np.max(np.abs(branch.map_multipliers), axis=1).tolist(),
        },
        "stop": branch.stop._enumeration[branch.stop],
    }
    if plot is not None:
        from ..plot import plot_cycle_branch

        save_figure(plot_cycle_branch(branch), plot)
    if args.json:
        print(json.dumps(payload))
        return 0
    print(
        f"Cycle branch from {args.start:g} toward {args.stop:g} m/s: "
        f"{branch.num_points} points ({payload['stop']})"
    )
    print(f"{'V [m/s]':>10} {'y [m]':>12} {'T [s]':>9} {'|mu|max':>9} stable sticks")
    for v, y, t, m, s, k in zip(
        payload["branch"]["speed"],
        payload["branch"]["y"],
        payload["branch"]["period"],
        payload["branch"]["max_multiplier"],
        payload["branch"]["stable"],
        payload["branch"]["num_stick"],
    ):
        print(f"{v:10.5f} {y:12.5e} {t:9.6f} {m:9.5f} {'yes' if s else 'no':>6} {k:6d}")
    for s in specials:
        extra = ""
        if s["rotation_number"] is not None:
            extra = f", rotation number {s['rotation_number']:.5f}"
        if not s["trustworthy"]:
            extra += " (multipliers not trustworthy)"
        print(f"{s['type']:>18} at V = {s['speed']:.6f} m/s{extra}")
    if plot is not None:
        print(f"plot written to {plot}")
    return 0


def _common(parser: argparse.ArgumentParser) -> None:
    from ._common import add_limits, finite_float

    parser.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="override a WheelsetParams field (repeatable), e.g. --set "
        "static_friction=1000",
    )
    parser.add_argument(
        "--x0",
        default="0.01,0,0,0",
        help="initial state y,ydot,psi,psidot simulated to reach the hunting cycle",
    )
    parser.add_argument(
        "--transient", type=finite_float, default=20.0, help="simulated time before [s]"
    )
    add_limits(parser, 1_000_000, 4096, "per integration of the shooting")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def register(subparsers) -> None:
    """Add the `critical-speed` (alias `critical`) and `cycles` subcommands to an
    `argparse` subparsers object."""
    crit = subparsers.add_parser(
        "critical-speed",
        aliases=["critical"],
        help="nonlinear critical speed: the fold of the hunting-cycle branch",
        description="Simulate to the hunting cycle at --start-speed, continue it "
        "down in amplitude to the fold of the branch (the lowest speed at which "
        "hunting exists), locate the fold by its defining system and report it with "
        "the cycle there and the Hopf speed B(V) = 0. With --hunting-amplitude the "
        "search goes on through every fold down to a cycle of that amplitude and "
        "reports the lowest speed of the branch's cycles at least that large.",
    )
    crit.add_argument(
        "--start-speed",
        type=float,
        default=None,
        metavar="V",
        help="speed where the hunting cycle is first found by simulation [m/s] "
        "(default: 1.125 times the Hopf speed, 50 m/s at the default parameters; "
        f"{_VEHICLE_START:g} m/s with --vehicle)",
    )
    crit.add_argument(
        "--vehicle",
        action="store_true",
        help="the wheelset under a car body (jw.systems.Vehicle, on a perfect "
        "track; --set changes its wheelset); no Hopf speed",
    )
    crit.add_argument(
        "--flange",
        action="store_true",
        help="with --vehicle: the flange contact jw.systems.Flange() (9.1 mm "
        "clearance, 14.6 MN/m)",
    )
    crit.add_argument(
        "--hunting-amplitude",
        type=float,
        default=0.0,
        metavar="A",
        help="smallest cycle counted as hunting [m, section amplitude of y]; 0: "
        "the first fold met",
    )
    crit.add_argument("--no-hopf", action="store_true", help="skip B(V) = 0")
    _common(crit)
    crit.set_defaults(func=_run_critical)

    cyc = subparsers.add_parser(
        "cycles",
        help="continue the cycle branch in speed and list its bifurcations",
        description="Find the cycle at --from by simulation and shooting, continue "
        "it toward --to, and report folds, period doublings, Neimark-Sacker, "
        "symmetry-breaking and crossing-sliding bifurcations.",
    )
    cyc.add_argument(
        "--from",
        dest="start",
        type=float,
        default=50.0,
        metavar="A",
        help="speed of the first cycle [m/s]",
    )
    cyc.add_argument(
        "--to",
        dest="stop",
        type=float,
        default=44.0,
        metavar="B",
        help="continue toward this speed [m/s]",
    )
    cyc.add_argument(
        "--max-points",
        type=int,
        default=200,
        metavar="N",
        help="most points of the branch",
    )
    cyc.add_argument(
        "--ds-max",
        type=float,
        default=0.5,
        metavar="DS",
        help="largest continuation step (arclength)",
    )
    cyc.add_argument("--plot", default=None, metavar="FILE", help="save a figure")
    _common(cyc)
    cyc.set_defaults(func=_run_cycles)
