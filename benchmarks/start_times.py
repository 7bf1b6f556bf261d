"""Start-up times of the README's snippets: first call, second call in the same
process, first call in a new process (which finds the persistent compilation cache
the first process filled).

Each case runs in two fresh processes that share a new, empty cache directory
(`JAXWHEEL_CACHE_DIR`), so the numbers do not depend on what an earlier run left in
the user's cache. Run:

    python benchmarks/start_times.py            # every case
    python benchmarks/start_times.py hunting    # cases whose name contains "hunting"

and it prints one Markdown table row per case (seconds, wall clock).
"""

import json
import os
import subprocess
import sys
import tempfile
import time


# name -> (setup, call): `call` is timed twice in the first process, once in the
# second. The calls are the README's, one per snippet.
CASES = {
    "simulate + poincare (Example)": (
        "p = jw.WheelsetParams(speed=50.0)",
        "jw.simulate(p, [0.01, 0, 0, 0], 5.0, ts=jnp.linspace(0, 5, 501)).ys"
        ".block_until_ready();"
        "jw.poincare(p, [0.01, 0, 0, 0], transient=100.0, n_points=10).points"
        ".block_until_ready()",
    ),
    "poincare (Example)": (
        "p = jw.WheelsetParams(speed=50.0)",
        "jw.poincare(p, [0.01, 0, 0, 0], transient=100.0, n_points=10).points"
        ".block_until_ready()",
    ),
    "jacfwd of return_map (Example)": (
        "p = jw.WheelsetParams(speed=50.0);"
        "z = jnp.array([0.0223797, 0.0026445, -0.461615])",
        "jax.jacfwd(lambda z: jw.return_map(p, z)[0])(z).block_until_ready()",
    ),
    "boundary_hopf + grad (Hopf)": (
        "p = jw.WheelsetParams()",
        "jw.boundary_hopf(p, search=(1.0, 1000.0)).parameter.block_until_ready();"
        "jax.grad(lambda q: jw.boundary_hopf(q, guess=44.0).parameter)(p)"
        ".static_friction.block_until_ready()",
    ),
    "periodic_orbit (Periodic orbits)": (
        "p = jw.WheelsetParams(speed=50.0)",
        "jw.periodic_orbit(p, [0.01, 0, 0, 0], transient=20.0).period"
        ".block_until_ready()",
    ),
    "critical_speed (Periodic orbits)": (
        "p = jw.WheelsetParams()",
        "jw.critical_speed(p).speed.block_until_ready()",
    ),
    "lyapunov_spectrum (Lyapunov)": (
        "p = jw.WheelsetParams(speed=50.0)",
        "jw.lyapunov_spectrum(p, [0.01, 0, 0, 0], time=40.0, transient=5.0,"
        " interval=0.05).exponents.block_until_ready()",
    ),
    "classify_attractor (Lyapunov)": (
        "p = jw.WheelsetParams(speed=56.9)",
        "jw.classify_attractor(p, [0.01, 0, 0, 0]).kind.block_until_ready()",
    ),
    "hunting_cycle (Sensitivities)": (
        "p = jw.WheelsetParams(speed=50.0)",
        "jw.hunting_cycle(p).amplitude.block_until_ready()",
    ),
    "grad of hunting-cycle amplitude (Sensitivities)": (
        "p = jw.WheelsetParams(speed=50.0)",
        "jax.grad(lambda q: jw.hunting_cycle(q).amplitude)(p).conicity"
        ".block_until_ready()",
    ),
    "rms_response (Sensitivities)": (
        "p = jw.WheelsetParams(speed=50.0)",
        "jw.rms_response(p).rms.block_until_ready()",
    ),
    "tune HopfSpeed (Sensitivities)": (
        "p = jw.WheelsetParams()",
        "jw.tune(jw.HopfSpeed(), p, ['static_friction', 'spring_stiffness'],"
        " bounds={'static_friction': (1000.0, 2000.0),"
        " 'spring_stiffness': (5e5, 2e6)}, maximize=True).value.block_until_ready()",
    ),
}

_CHILD = """
import json, sys, time
t0 = time.perf_counter()
import jax, jax.numpy as jnp
import jaxwheel as jw
t_import = time.perf_counter() - t0
{setup}
times = []
for _ in range({repeats}):
    t = time.perf_counter()
    {call}
    times.append(time.perf_counter() - t)
print(json.dumps({{"import": t_import, "times": times, "checkout": jw.__file__}}))
"""


def run_case(case: str, repeats: int, env: dict) -> dict:
    """`CASES[case]`'s call `repeats` times in a fresh process with the environment
    `env`: `{"import": s, "times": [s, ...], "checkout": jaxwheel's __init__.py}`.
    The process starts in an empty directory, so that it imports the jaxwheel that
    `PYTHONPATH` (made absolute here) or the environment names, not a checkout it
    happens to start in."""
    setup, call = CASES[case]
    code = _CHILD.format(setup=setup, call=call, repeats=repeats)
    env = dict(env)
    if env.get("PYTHONPATH"):
        env["PYTHONPATH"] = os.pathsep.join(
            os.path.abspath(p) for p in env["PYTHONPATH"].split(os.pathsep) if p
        )
    with tempfile.TemporaryDirectory() as cwd:
        out = subprocess.run(
            [sys.executable, "-c", code],
            env=env,
            cwd=cwd,
            capture_output=True,
            text=True,
        )
    if out.returncode != 0:
        raise RuntimeError(f"{case} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _child(case: str, repeats: int, cache: str) -> dict:
    env = dict(os.environ, JAXWHEEL_CACHE_DIR=cache)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return run_case(case, repeats, env)


def main(patterns: list[str]) -> None:
    print("| snippet | first call | same process | new process | speed-up |")
    print("|---|---|---|---|---|")
    for case in CASES:
        if patterns and not any(p in case for p in patterns):
            continue
        with tempfile.TemporaryDirectory(prefix="jaxwheel-start-") as cache:
            start = time.perf_counter()
            first = _child(case, 2, cache)
            second = _child(case, 1, cache)
            total = time.perf_counter() - start
        a, b = first["times"]
        c = second["times"][0]
        print(
            f"| {case} | {a:.1f} | {b:.2f} | {c:.1f} | {a / c:.1f}x |"
            f" <!-- import {first['import']:.1f}/{second['import']:.1f} s,"
            f" total {total:.0f} s -->",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:])
