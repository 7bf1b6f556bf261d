"""Benchmark: reverse mode through the event loop, `jax.grad` of a function of a
`simulate`, against forward mode and against central differences of scipy.

Job: the loss L(p) = sum_i y(t_i)^2 over 101 save times in [0, t1] (a least-squares
fit's shape) at 50 m/s from x0 = [0.01, 0, 0, 0], rtol = atol = 1e-7, differentiated
in all 14 parameters of `WheelsetParams`. One process on one core, XLA
single-threaded, no persistent compilation cache. Rows:

- `simulate`: the primal alone;
- `jax.jacfwd`: forward mode, 14 tangents through the loop;
- `jax.grad`, eager and under `jax.jit`: the loop entry runs the loop with one
  tangent per parameter and JAX transposes the contraction
  (`jaxwheel._engine.batching`);
- the baseline: a central-difference gradient from scipy's hybrid loop (the test
  suite's independent reference, `solve_ivp(RK45)` with terminal events) needs 2 x 14
  runs; one run is timed and multiplied by 28.

Each row gives its first call (compile included) and the best of `--repeats` later
calls. Each gradient is compared with forward mode's compiled the same way (eager
with `jax.jacfwd`, jitted with `jax.jit(jax.jacfwd)`).

Run: `python benchmarks/reverse_mode.py [--t1 10] [--repeats 5] [--json FILE]`.
"""

import os


os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)
os.environ.setdefault("JAXWHEEL_NO_CACHE", "1")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import argparse  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxwheel as jw  # noqa: E402


sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
import scipy_reference as ref  # noqa: E402


jax.config.update("jax_enable_x64", True)
X0 = jnp.array([0.01, 0.0, 0.0, 0.0])
TOL = 1e-7


def _timed(fn, repeats):
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t
    later = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        later.append(time.perf_counter() - t)
    return out, first, min(later)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--t1", type=float, default=10.0, help="end time [s]")
    parser.add_argument("--repeats", type=int, default=5, help="later calls timed")
    parser.add_argument("--json", type=pathlib.Path, help="write the rows here")
    args = parser.parse_args(argv)

    p = jw.WheelsetParams(speed=50.0)
    ts = jnp.linspace(0.0, args.t1, 101)

    def loss(q):
        ys = jw.simulate(q, X0, args.t1, ts=ts, rtol=TOL, atol=TOL).ys
        return jnp.sum(ys[:, 0] ** 2)

    grad_jit, jacfwd_jit = jax.jit(jax.grad(loss)), jax.jit(jax.jacfwd(loss))
    rows = {}
    jobs = {
        "simulate": lambda: loss(p),
        "jax.jacfwd": lambda: jax.jacfwd(loss)(p),
        "jax.grad": lambda: jax.grad(loss)(p),
        "jax.jit(jax.jacfwd)": lambda: jacfwd_jit(p),
        "jax.jit(jax.grad)": lambda: grad_jit(p),
    }
    outs = {}
    for name, job in jobs.items():
        outs[name], first, later = _timed(job, args.repeats)
        rows[name] = {"first_s": first, "later_s": later}
    # each against forward mode compiled the same way: an eager one-lane call and
    # one under jax.jit are different programs, which take other steps and agree to
    # the tolerance's accuracy (1e-4 relative and worse for small entries), not to
    # rounding
    for name, twin in (
        ("jax.grad", "jax.jacfwd"),
        ("jax.jit(jax.grad)", "jax.jit(jax.jacfwd)"),
    ):
        forward = np.array(jax.tree.leaves(outs[twin]))
        got = np.array(jax.tree.leaves(outs[name]))
        scale = np.maximum(np.abs(forward), 1e-300)
        rows[name]["max_rel_diff_to_forward"] = float(
            np.max(np.abs(got - forward) / scale)
        )

    t = time.perf_counter()
    ref.simulate_hybrid(
        np.asarray(X0),
        args.t1,
        ref.default_params(V=50.0),
        method="RK45",
        rtol=TOL,
        atol=TOL,
        section=None,
    )
    one = time.perf_counter() - t
    rows["scipy central differences (28 runs)"] = {
        "first_s": 28 * one,
        "later_s": 28 * one,
    }

    base = rows["scipy central differences (28 runs)"]["later_s"]
    print(f"loss over {args.t1:g} s, 14 parameters; later = best of {args.repeats}")
    print("| | first call [s] | later call [s] | later / scipy CD | later / simulate |")
    print("|---|---|---|---|---|")
    primal = rows["simulate"]["later_s"]
    for name, row in rows.items():
        later = row["later_s"]
        print(
            f"| {name} | {row['first_s']:.2f} | {later:.4f} | "
            f"{later / base:.4f} | {later / primal:.1f} |"
        )
    for name in ("jax.grad", "jax.jit(jax.grad)"):
        diff = rows[name]["max_rel_diff_to_forward"]
        print(f"{name} against forward mode compiled alike: {diff:.1e} relative")
    if args.json:
        args.json.write_text(json.dumps({"t1": args.t1, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
