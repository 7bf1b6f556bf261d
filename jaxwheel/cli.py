"""The `jaxwheel` command line.

Subcommands print a human-readable summary, or one JSON object with `--json`.
"""

import argparse
import json
import sys
import time

import numpy as np

from ._params import parse_sets as _parse_sets, WheelsetParams


def parse_sets(items: list[str] | None) -> dict[str, float]:
    """Parse `NAME=VALUE` strings into `WheelsetParams.replace` keyword arguments;
    a bad item ends the command with a message naming it."""
    try:
        return _parse_sets(items)
    except ValueError as e:
        raise SystemExit(str(e)) from None


def parse_state(text: str) -> np.ndarray:
    """Parse `a,b,c,d` into a state vector."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"--x0 expects four numbers a,b,c,d, got {text!r}.") from None
    if len(values) != 4:
        raise SystemExit(f"--x0 expects four numbers a,b,c,d, got {text!r}.")
    return np.asarray(values)


def make_params(args) -> WheelsetParams:
    changes = parse_sets(getattr(args, "set", None))
    if getattr(args, "speed", None) is not None:
        changes["speed"] = args.speed
    if getattr(args, "conicity", None) is not None:
        changes["conicity"] = args.conicity
    try:
        return WheelsetParams(**changes)
    except ValueError as e:
        raise SystemExit(str(e)) from None


def fail(command: str, message: str) -> int:
    """Print a subcommand's error and return its exit status, 2."""
    print(f"jaxwheel {command}: error: {message}", file=sys.stderr)
    return 2


def add_common(parser, speed_default=None):
    parser.add_argument(
        "--speed", type=float, default=speed_default, help="speed V [m/s]"
    )
    parser.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="set any WheelsetParams field (repeatable), e.g. static_friction=1000",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _emit(args, payload: dict, text: str):
    if args.json:
        json.dump(payload, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(text)


def _cmd_equilibria(args):
    from ._equilibria import boundary_equilibria

    params = make_params(args)
    x_plus, x_minus = boundary_equilibria(params)
    psi = float(x_plus[2])
    payload = {
        "psi_star": psi,
        "stuck_set": [-psi, psi],
        "boundary_equilibrium_plus": np.asarray(x_plus).tolist(),
        "boundary_equilibrium_minus": np.asarray(x_minus).tolist(),
    }
    text = (
        f"psi* = {psi:.6e} rad (2 F_y = F_s = {float(params.static_friction):g} N)\n"
        f"stuck stationary set: |psi| <= psi*, y = ydot = psidot = 0\n"
        f"boundary equilibria: f+ at (0, 0, +psi*, 0), f- at (0, 0, -psi*, 0)"
    )
    _emit(args, payload, text)


def _cmd_section(args):
    from ._poincare import poincare

    params = make_params(args)
    x0 = parse_state(args.x0)
    start = time.perf_counter()
    sec = poincare(
        params,
        x0,
        transient=args.transient,
        n_points=args.points,
        rtol=args.rtol,
        atol=args.atol,
        throw=False,
    )
    n = int(sec.num_points)
    points = np.asarray(sec.points[:n])
    returns = np.asarray(sec.return_times[:n])
    elapsed = time.perf_counter() - start
    message = sec.result._enumeration[sec.result]
    payload = {
        "points": points.tolist(),
        "return_times": [None if not np.isfinite(r) else float(r) for r in returns],
        "speed": float(params.speed),
        "transient": args.transient,
        "num_points": n,
        "message": message,
    }
    lines = [
        f"V = {float(params.speed):g} m/s, {n} section points after "
        f"{args.transient:g} s ({elapsed:.2f} s wall)",
        "      y [m]        psi [rad]     psidot [rad/s]   return time [s]",
    ]
    for point, r in zip(points, returns):
        lines.append(f"  {point[0]: .8e} {point[2]: .8e} {point[3]: .8e} {r: .8f}")
    if message:
        lines.append(f"note: {message}")
    _emit(args, payload, "\n".join(lines))


# Throughput of the continuation sweep on this project's reference machine (2-core
# CPU, 4 lanes), used only for the estimate printed before a diagram starts.
_SIMULATED_SECONDS_PER_WALL_SECOND = 600.0


def _cmd_diagram(args):
    from ._diagram import BifurcationDiagram, diagram

    params = make_params(args)
    if args.num < 2 or not args.to > getattr(args, "from"):
        raise SystemExit("diagram: need --num >= 2 and --to > --from.")
    values = np.linspace(getattr(args, "from"), args.to, args.num)
    x0 = parse_state(args.x0)
    directions = {
        "both": ("up", "down"),
        "up": ("up",),
        "down": ("down",),
        "independent": ("independent",),
    }[args.direction]
    t_per_value = args.transient + 10.0 + args.samples
    estimate = (
        len(values) * t_per_value * len(directions) / _SIMULATED_SECONDS_PER_WALL_SECOND
    )
    print(
        f"diagram: {args.parameter} from {values[0]:g} to {values[-1]:g} in "
        f"{len(values)} values ({values[1] - values[0]:.3g} apart), "
        f"directions {', '.join(directions)}, x0 = {x0.tolist()} and its mirror; "
        f"{args.transient:g} s transient and {args.samples} section points per value, "
        f"rtol = atol = {args.rtol:g}. Estimated time: about {estimate:.0f} s plus "
        "compilation.",
        file=sys.stderr,
    )
    start = time.perf_counter()
    diag = diagram(
        params,
        values,
        parameter=args.parameter,
        x0=x0[None],
        directions=directions,
        transient=args.transient,
        samples=args.samples,
        rtol=args.rtol,
        atol=args.atol,
        checkpoint=args.resume,
        progress=not args.quiet,
        exponents=args.exponents,
    )
    elapsed = time.perf_counter() - start
    diag.save(args.data)
    BifurcationDiagram.load(args.data)  # fail now, not later, if it does not read
    if args.out:
        from .plot import plot_diagram

        plot_diagram(diag).savefig(args.out, dpi=150)
    print(
        f"wrote {args.data}"
        + (f" and {args.out}" if args.out else "")
        + f" in {elapsed:.1f} s",
        file=sys.stderr,
    )
    for k, direction in enumerate(diag.directions):
        print(f"attractors, sweep {direction} (from x0):")
        for first, last, words in diag.segments(k):
            span = f"{first:g}" if first == last else f"{first:g} to {last:g}"
            print(f"  {span}: {words}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxwheel",
        description="Nonsmooth railway wheelset dynamics (Zhang, True & Dai 2018).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("equilibria", help="boundary equilibria and the stuck set")
    add_common(p)
    p.set_defaults(func=_cmd_equilibria)

    p = sub.add_parser("section", help="Poincare section points {ydot=0, y>=0}")
    add_common(p, speed_default=50.0)
    p.add_argument("--x0", default="0.01,0,0,0", help="initial state y,ydot,psi,psidot")
    p.add_argument("--transient", type=float, default=100.0, help="time before [s]")
    p.add_argument("--points", type=int, default=10, help="number of points")
    p.add_argument("--rtol", type=float, default=1e-7)
    p.add_argument("--atol", type=float, default=1e-7)
    p.set_defaults(func=_cmd_section)

    p = sub.add_parser(
        "diagram", help="bifurcation diagram: section points over a speed sweep"
    )
    add_common(p)
    p.add_argument("--from", type=float, default=35.0, help="first value [35]")
    p.add_argument("--to", type=float, default=65.0, help="last value [65]")
    p.add_argument("--num", type=int, default=241, help="number of values [241]")
    p.add_argument(
        "--parameter", default="speed", help="swept WheelsetParams field [speed]"
    )
    p.add_argument("--transient", type=float, default=20.0, help="per value [s]")
    p.add_argument("--samples", type=int, default=40, help="section points per value")
    p.add_argument(
        "--direction", choices=("both", "up", "down", "independent"), default="both"
    )
    p.add_argument("--x0", default="0.01,0,0,0", help="initial state y,ydot,psi,psidot")
    p.add_argument("--out", default="diagram.png", help="figure file ['' for none]")
    p.add_argument("--data", default="diagram.nc", help="netCDF output file")
    p.add_argument("--resume", default=None, help="checkpoint directory (resumable)")
    p.add_argument("--rtol", type=float, default=1e-7)
    p.add_argument("--atol", type=float, default=1e-7)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--exponents",
        action="store_true",
        help="largest Lyapunov exponent of the aperiodic runs (tells chaos from tori)",
    )
    p.set_defaults(func=_cmd_diagram)

    for register in _extra_commands():
        register(sub)
    return parser


def _extra_commands():
    from . import _cli_hopf, _cli_lyapunov, _cli_periodic, _cli_tuning

    return [
        _cli_hopf.register,
        _cli_periodic.register,
        _cli_lyapunov.register,
        _cli_tuning.register,
    ]


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args) or 0


if __name__ == "__main__":
    raise SystemExit(main())
