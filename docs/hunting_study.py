"""The vehicle's critical speed with a hunting amplitude (issue 18): how far below the
first fold of the cycle branch does hunting of a given amplitude start, over notebook
08's grid of dampers?

    python docs/hunting_study.py           # 5 x 6 grid, h = 0, 1, 2, 3 mm; ~10 min
    python docs/hunting_study.py --quick   # 2 x 3 grid, h = 0, 1 mm
    python docs/hunting_study.py --flange  # the vehicle with jw.systems.Flange()

Writes docs/hunting_study.json (every number the README quotes) and
docs/hunting_study.png (with --flange: docs/hunting_study_flange.{json,png}).

The grid is notebook 08's: F_s = 1.2 F_k with F_k in 300..4000 N, the primary spring
K_s in 0.65..1.45 MN/m, the `jw.systems.Vehicle` on a perfect track. For each point
and each hunting amplitude h, `jw.critical_speed` of the vehicle with the point's
parameters put in (what `jw.NonlinearCriticalSpeed(system=...)` evaluates) and
`jw.FoldSearch(hunting_amplitude=h)`, warm-started from the default vehicle's fold as
notebook 08 does (h = 0: the first fold met, the front's objective); the search is
also started cold from the hunting cycle at 80 m/s (simulated from y = 10 mm), at
every h, and the two are compared: where they differ, the lower is the better bound
on the lowest speed of hunting (each is the lowest point of the branch it follows).
"""

import argparse
import json
import pathlib
import time

import jax
import numpy as np

import jaxwheel as jw


ROOT = pathlib.Path(__file__).resolve().parent
KINETIC = np.linspace(300.0, 4000.0, 5)  # N, F_s = 1.2 F_k
SPRING = np.linspace(0.65e6, 1.45e6, 6)  # N/m
AMPLITUDES = (0.0, 1e-3, 2e-3, 3e-3)  # m
QUICK = (KINETIC[[0, 4]], SPRING[[0, 3, 5]], AMPLITUDES[:2])
COLD_START = 80.0  # m/s


def grid(kinetic, spring):
    p = jw.WheelsetParams()
    points = [
        p.replace(static_friction=1.2 * a, kinetic_friction=a, spring_stiffness=b)
        for a in kinetic
        for b in spring
    ]
    return jw.stack_params(points)


def main(argv=None):
    parser = argparse.ArgumentParser(
        description="The vehicle's critical speed down to a hunting amplitude, over "
        "notebook 08's grid of dampers, warm- and cold-started (writes "
        "docs/hunting_study.json and docs/hunting_study.png)."
    )
    parser.add_argument("--quick", action="store_true", help="a 2 x 3 grid, h <= 1 mm")
    parser.add_argument(
        "--flange",
        action="store_true",
        help="the vehicle with a flange contact (jw.systems.Flange())",
    )
    args = parser.parse_args(argv)
    kinetic, spring, amplitudes = QUICK if args.quick else (KINETIC, SPRING, AMPLITUDES)
    flange = jw.systems.Flange() if args.flange else None
    car = jw.systems.Vehicle(jw.WheelsetParams(), flange=flange)
    start = time.perf_counter()
    default = jw.critical_speed(car, start_speed=75.0, hopf=False)
    stacked = grid(kinetic, spring)
    shape = (len(kinetic), len(spring))
    speeds, at_h = {}, {}
    for h in amplitudes:
        search = jw.FoldSearch(hunting_amplitude=h)

        def warm(p, search=search):
            cs = jw.critical_speed(
                _put(car, p), start=default, hopf=False, search=search
            )
            return cs.speed, cs.at_hunting_amplitude

        v, floor = jax.vmap(warm)(stacked)
        speeds[h] = np.asarray(v).reshape(shape)
        at_h[h] = np.asarray(floor).reshape(shape)
        print(f"h = {1e3 * h:g} mm: done at {time.perf_counter() - start:.0f} s")
        for a, row in zip(kinetic, speeds[h]):
            print(f"  F_k {a:6.0f} N: " + " ".join(f"{x:8.3f}" for x in row))
    colds, agree, lower = {}, {}, {}
    for h in amplitudes:
        search = jw.FoldSearch(hunting_amplitude=h)

        def cold(p, search=search):
            return jw.critical_speed(
                _put(car, p), start_speed=COLD_START, hopf=False, search=search
            ).speed

        colds[h] = np.asarray(jax.vmap(cold)(stacked)).reshape(shape)
        agree[h] = np.abs(colds[h] - speeds[h]) < 1e-6
        lower[h] = colds[h] < speeds[h] - 1e-6
        print(
            f"cold starts at {COLD_START:g} m/s, h = {1e3 * h:g} mm: "
            f"{int(agree[h].sum())} of {agree[h].size} equal to the warm search to "
            f"1e-6 m/s, {int(lower[h].sum())} lower, "
            f"{int(np.isnan(colds[h]).sum())} not found"
        )
        for a, row in zip(kinetic, colds[h]):
            print(f"  F_k {a:6.0f} N: " + " ".join(f"{x:8.3f}" for x in row))
    drop = speeds[0.0] - speeds[1e-3]
    result = {
        "kinetic_friction": kinetic.tolist(),
        "static_friction": (1.2 * kinetic).tolist(),
        "spring_stiffness": spring.tolist(),
        "flange": repr(flange),
        "default_fold": float(default.speed),
        "speed": {f"{1e3 * h:g} mm": _list(speeds[h]) for h in amplitudes},
        "at_hunting_amplitude": {
            f"{1e3 * h:g} mm": at_h[h].tolist() for h in amplitudes
        },
        "cold": {f"{1e3 * h:g} mm": _list(colds[h]) for h in colds},
        "cold_agrees": {f"{1e3 * h:g} mm": agree[h].tolist() for h in colds},
        "cold_lower": {f"{1e3 * h:g} mm": lower[h].tolist() for h in colds},
        "largest_drop_1mm": float(np.nanmax(drop)),
        "seconds": time.perf_counter() - start,
    }
    name = "hunting_study" + ("_quick" if args.quick else "")
    out = ROOT / (name + ("_flange" if flange else ""))
    out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    _figure(kinetic, spring, speeds, colds, out.with_suffix(".png"), flange)
    print(f"largest drop V*(0) - V*(1 mm): {result['largest_drop_1mm']:.2f} m/s")
    print(f"wrote {out.with_suffix('.json')} and {out.with_suffix('.png')}")
    return 0


def _put(car, p):
    import equinox as eqx

    return eqx.tree_at(lambda s: s.params, car, p)


def _list(a):
    return [[None if not np.isfinite(x) else float(x) for x in row] for row in a]


def _figure(kinetic, spring, speeds, colds, path, flange):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        1, len(kinetic), figsize=(2.6 * len(kinetic), 3.2), sharey=True
    )
    axes = np.atleast_1d(axes)
    for ax, a, i in zip(axes, kinetic, range(len(kinetic))):
        for k, (h, v) in enumerate(speeds.items()):
            label = "first fold" if h == 0 else f"h = {1e3 * h:g} mm"
            ax.plot(spring / 1e6, v[i], "o-", ms=3, color=f"C{k}", label=label)
            if h in colds:
                cold = "cold from 80 m/s" if k == 0 else None
                ax.plot(spring / 1e6, colds[h][i], "x", color=f"C{k}", label=cold)
        ax.set_title(f"F_k = {a:.0f} N, F_s = 1.2 F_k", fontsize=8)
        ax.set_xlabel("K_s [MN/m]")
    axes[0].set_ylabel("V* [m/s]")
    axes[0].legend(fontsize=7)
    fig.suptitle(
        ("Vehicle with flange" if flange else "Vehicle")
        + ": lowest speed of cycles of at least h (lines: warm-started as in "
        "notebook 08; crosses: started at 80 m/s)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
