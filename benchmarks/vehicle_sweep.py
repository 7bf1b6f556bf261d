"""Cost per step per lane of a Poincare sweep: the seed wheelset (4 states, its own
one-contact path) against the vehicle (6 states, the general contact path), and the
vehicle with its body held (the wheelset's equations on the general path); with
`--flange`, also the vehicle with its flange contact (`jw.systems.Flange`).

The issue's criterion: the cost per step per lane grows at most linearly with the
state dimension, i.e. vehicle / wheelset <= 6/4 = 1.5. Compile time is reported
apart (first call minus the best later run). One process, one core.

`--speeds 42 45` runs the three systems where their dampers stick (the wheelset's
stable cycles below the crossing-sliding bifurcation have two stick phases per period;
at the default 50-65 m/s only the vehicle's damper sticks): the like-for-like
comparison of the stick handling.

    python benchmarks/vehicle_sweep.py [--lanes 64] [--time 30] [--n-points 2000]
        [--speeds LO HI] [--flange] [--rounds 5] [--json FILE]
"""

import argparse
import json
import os
import time


os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
os.environ.setdefault("JAXWHEEL_NO_CACHE", "1")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxwheel as jw  # noqa: E402


def _first(run):
    start = time.perf_counter()
    out = jax.block_until_ready(run())
    return out, time.perf_counter() - start


def _rounds(runs, rounds):
    """The least of `rounds` timings of each run, the runs interleaved round by
    round: a slow spell of the machine (this VM's runs differ by 10-20 % between
    minutes) then falls on every job of that round, not on one job's ratio."""
    best = [np.inf] * len(runs)
    for _ in range(rounds):
        for i, run in enumerate(runs):
            start = time.perf_counter()
            jax.block_until_ready(run())
            best[i] = min(best[i], time.perf_counter() - start)
    return best


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lanes", type=int, default=64, help="speeds (--speeds)")
    parser.add_argument("--time", type=float, default=30.0, help="seconds per lane")
    parser.add_argument(
        "--n-points",
        type=int,
        default=2000,
        help="section buffer per lane (the script prints how many a lane used; a "
        "far larger buffer measures its memory traffic, not the integrator)",
    )
    parser.add_argument(
        "--speeds",
        type=float,
        nargs=2,
        default=(50.0, 65.0),
        metavar=("LO", "HI"),
        help="speed range of the lanes [m/s] (default 50 65)",
    )
    parser.add_argument(
        "--flange",
        action="store_true",
        help="add the vehicle with its flange contact",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=5,
        help="timed rounds, each running every job once (the least time counts)",
    )
    parser.add_argument("--json", default=None, help="write the numbers here")
    args = parser.parse_args(argv)
    speeds = jnp.linspace(*args.speeds, args.lanes)
    opts = dict(
        transient=0.0,
        n_points=args.n_points,
        t_max=args.time,
        rtol=1e-7,
        atol=1e-7,
        throw=False,
    )
    x4 = np.array([0.01, 0.0, 0.0, 0.0])
    x6 = np.r_[x4, 0.0, 0.0]

    def wheelset():
        return jw.poincare(jw.WheelsetParams(speed=speeds), x4, **opts)

    def vehicle(**kwargs):
        def run():
            return jax.vmap(
                lambda v: jw.poincare(
                    jw.systems.Vehicle(jw.WheelsetParams(speed=v), **kwargs), x6, **opts
                )
            )(speeds)

        return run

    jobs = [
        ("wheelset (4 states)", wheelset, 4),
        (
            "vehicle, body held, K_psi = 0 (6 states)",
            vehicle(body_fixed=True, yaw_stiffness=0.0),
            6,
        ),
        ("vehicle (6 states)", vehicle(), 6),
    ]
    if args.flange:
        jobs.append(
            ("vehicle with flange (6 states)", vehicle(flange=jw.systems.Flange()), 6)
        )
    firsts = [_first(run) for _, run, _ in jobs]
    best = _rounds([run for _, run, _ in jobs], args.rounds)
    rows = {}
    for (name, run, dim), (sec, first), run_s in zip(jobs, firsts, best):
        compile_s = first - run_s
        steps = float(np.sum(np.asarray(sec.stats.num_steps)))
        rows[name] = dict(
            dim=dim,
            compile_s=compile_s,
            run_s=run_s,
            steps=steps,
            max_points=int(np.max(np.asarray(sec.num_points))),
            events_per_step=float(np.sum(np.asarray(sec.stats.num_events))) / steps,
            us_per_step_lane=1e6 * run_s / steps,
        )
    base = rows["wheelset (4 states)"]["us_per_step_lane"]
    print(
        f"{args.lanes} lanes in {args.speeds[0]:g}-{args.speeds[1]:g} m/s x "
        f"{args.time:g} s, one core, section buffer "
        f"{args.n_points} points (at most "
        f"{max(r['max_points'] for r in rows.values())} used)"
    )
    print(
        f"{'job':45s} {'compile s':>9s} {'run s':>7s} {'us/step/lane':>12s} "
        f"{'events/step':>11s} ratio"
    )
    for name, r in rows.items():
        r["ratio"] = r["us_per_step_lane"] / base
        print(
            f"{name:45s} {r['compile_s']:9.2f} {r['run_s']:7.3f} "
            f"{r['us_per_step_lane']:12.4f} {r['events_per_step']:11.4f} "
            f"{r['ratio']:.2f} "
            f"(dimension ratio {r['dim'] / 4:.2f})"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
