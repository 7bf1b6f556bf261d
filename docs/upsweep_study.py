"""Where does the main job's up sweep leave the stuck state, and why (README.md,
"Why the hysteresis is as wide as it is"). Reproduces the numbers stated there:

    python docs/upsweep_study.py transient   # main job at --transient 20/50/100/200
    python docs/upsweep_study.py residual    # the carried final states, one lane too
    python docs/upsweep_study.py basin       # which [A, 0, 0, 0] reach the cycle
    python docs/upsweep_study.py fresh       # [5e-8, 0, 0, 0] near the exit speed

Each part takes minutes on 2 cores (the transient part about 20).
"""

import argparse

import jax.numpy as jnp
import numpy as np

import jaxwheel as jw


VALUES = np.linspace(35.0, 65.0, 241)  # the main job's grid


def leave_speed(diag, direction="up"):
    kinds = diag.kinds()[diag.directions.index(direction)]
    return next(v for v, w in zip(diag.values, kinds) if v > 44.0 and w != "stationary")


def transient():
    for t in (20.0, 50.0, 100.0):
        diag = jw.diagram(jw.WheelsetParams(), VALUES, transient=t, progress=False)
        down = diag.segments(diag.directions.index("down"))
        low = next(a for a, _, w in down if w == "symmetric period-1")
        print(
            f"transient {t:g} s: up leaves at {leave_speed(diag):g} m/s, "
            f"down keeps the cycle to {low:g} m/s"
        )


def residual():
    diag = jw.diagram(jw.WheelsetParams(), VALUES, progress=False)
    up = diag.directions.index("up")
    for v, x, n in zip(VALUES, diag.final_states[up, :, 0], diag.num_points[up, :, 0]):
        if 44.0 <= v <= 50.0:
            print(
                f"{v:7.3f} m/s: y = {float(x[0]): .2e} m, psidot = {float(x[3]): .2e}"
                f" rad/s, {int(n)} section points"
            )
    one = jw.diagram(
        jw.WheelsetParams(),
        VALUES[VALUES <= 56.0],
        directions=("up",),
        mirror=False,
        progress=False,
    )
    print(f"single lane: up leaves at {leave_speed(one):g} m/s")
    tight = jw.diagram(
        jw.WheelsetParams(),
        VALUES[VALUES <= 56.0],
        directions=("up",),
        mirror=False,
        rtol=1e-9,
        atol=1e-9,
        progress=False,
    )
    y = np.abs(np.asarray(tight.final_states[0, :, 0, 0]))
    band = (tight.values >= 44.0) & (tight.values <= 49.0)
    print(
        f"single lane at 1e-9: |y| {y[band].min():.2g} to {y[band].max():.2g} m "
        f"(44-49 m/s), up leaves at {leave_speed(tight):g} m/s"
    )


def final_amplitude(speeds, x0, t1):
    """max |y| over the last 5 s of a run to `t1` from each `x0` at each speed."""
    tr = jw.simulate(
        jw.WheelsetParams(speed=jnp.asarray(speeds)),
        x0,
        t1,
        ts=jnp.linspace(t1 - 5.0, t1, 501),
        max_events=200_000,
        max_steps=20_000_000,
        throw=False,
    )
    return np.nanmax(np.abs(np.asarray(tr.ys[..., 0])), axis=-1)


def basin():
    amps = np.logspace(-8, -2, 25)
    x0 = np.zeros((amps.size, 4))
    x0[:, 0] = amps
    for t1 in (70.0, 270.0):
        for v in (45.0, 46.0, 48.0, 50.0):
            ymax = final_amplitude(np.full(amps.size, v), x0, t1)
            first = amps[np.argmax(ymax > 1e-3)] if np.any(ymax > 1e-3) else None
            print(
                f"V = {v:g} m/s, {t1:g} s: smallest A reaching the cycle {first:.2g} m"
            )


def fresh():
    """A fresh start of the residual's size does not grow near the exit speed."""
    vs = np.array([50.0, 51.0, 52.0, 52.25, 52.5, 52.75, 53.0])
    x0 = np.zeros((vs.size, 4))
    x0[:, 0] = 5e-8
    for v, y in zip(vs, final_amplitude(vs, x0, 100.0)):
        print(f"V = {v:g} m/s from [5e-8, 0, 0, 0]: max |y| at the end {y:.3g} m")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("part", choices=("transient", "residual", "basin", "fresh"))
    {"transient": transient, "residual": residual, "basin": basin, "fresh": fresh}[
        parser.parse_args().part
    ]()
