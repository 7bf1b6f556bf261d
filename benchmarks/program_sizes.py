"""First calls of the analyses: seconds, and the size of the program XLA compiled.

Each job runs in its own fresh process with no compilation cache, so its first call
is what a new user waits for (tracing and XLA's compile included; the imports and
the setup line are not timed). XLA dumps the
optimised programs to a temporary directory (`--xla_dump_to`), and the job's largest
kernel is counted in optimised HLO instructions, fused computations included. That
count does not depend on the machine's speed or load, which the seconds do (on a
shared 2-core VM by 30 % from one run to the next), so it is the figure to compare
when two versions of the code are measured on different days.

    python benchmarks/program_sizes.py                  # every job
    python benchmarks/program_sizes.py hunting_cycle    # jobs whose name contains it
    python benchmarks/program_sizes.py --json           # one JSON object per job
    python benchmarks/program_sizes.py hunting --keep-dump DIR   # keep the dump

Each row: the first call [s], the least of three later calls [s] (both from a
process that does not dump: dumping takes seconds), and the largest kernel's
instructions and name (from a second process that dumps). Pin the process to one
core (`taskset -c 1`) for comparable seconds; compare versions by running this
script with `PYTHONPATH=CHECKOUT` for each checkout in turn, interleaved (the
`checkout` column says which jaxwheel the job imported).
"""

import argparse
import glob
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile


# name -> (setup, call): the README's calls (a scalar of each result), at 50 m/s
JOBS = {
    "poincare": (
        "p = jw.WheelsetParams(speed=50.0)",
        "jw.poincare(p, [0.01, 0, 0, 0], n_points=100).points[-1, 0]",
    ),
    "jacfwd_return_map": (
        "p = jw.WheelsetParams(speed=50.0); z = jnp.array([0.004, 0.0, 0.0])",
        "jax.jacfwd(lambda z: jw.return_map(p, z)[0])(z)[0, 0]",
    ),
    "hunting_cycle": (
        "p = jw.WheelsetParams(speed=50.0)",
        "jw.hunting_cycle(p).amplitude",
    ),
    "grad_amplitude": (
        "p = jw.WheelsetParams(speed=50.0);"
        "g = jax.grad(lambda q: jw.hunting_cycle(q).amplitude)",
        "g(p).static_friction",
    ),
    "periodic_orbit": (
        "p = jw.WheelsetParams(speed=50.0)",
        "jw.periodic_orbit(p, [0.01, 0, 0, 0], transient=20.0).period",
    ),
    "critical_speed": ("p = jw.WheelsetParams()", "jw.critical_speed(p).speed"),
}

_CHILD = """
import time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import jaxwheel as jw
{setup}
t0 = time.perf_counter()
value = jax.block_until_ready({call})
first = time.perf_counter() - t0
later = [float("nan")]
for _ in range({later}):
    t1 = time.perf_counter()
    jax.block_until_ready({call})
    later.append(time.perf_counter() - t1)
print("RESULT", first, min(later[1:], default=later[0]), repr(float(value)))
print("FROM", jw.__file__)
"""


def _largest_kernel(dump_dir: str) -> tuple[int, str]:
    best = (0, "")
    for path in glob.glob(os.path.join(dump_dir, "*after_optimizations.txt")):
        with open(path) as f:
            count = sum(1 for line in f if " = " in line)
        name = pathlib.Path(path).name
        name = re.sub(r"^module_\d+\.|\.cpu_after_optimizations\.txt$", "", name)
        best = max(best, (count, name))
    return best


def _child(name: str, env: dict, later: int) -> list[str]:
    setup, call = JOBS[name]
    # run from an empty directory: a child started in a checkout would import that
    # checkout's jaxwheel before the one PYTHONPATH names
    with tempfile.TemporaryDirectory() as cwd:
        out = subprocess.run(
            [sys.executable, "-c", _CHILD.format(setup=setup, call=call, later=later)],
            env=env,
            cwd=cwd,
            capture_output=True,
            text=True,
        )
    if out.returncode != 0:
        raise RuntimeError(f"job {name} failed:\n{out.stderr[-3000:]}")
    lines = out.stdout.splitlines()
    line = next(x for x in lines if x.startswith("RESULT"))
    origin = next(x for x in lines if x.startswith("FROM")).split(maxsplit=1)[1]
    return [*line.split()[1:], str(pathlib.Path(origin).parents[1])]


def run_job(name: str, sizes: bool = True, keep_dump: str | None = None) -> dict:
    """The job's seconds in one fresh process, and (`sizes`) its largest kernel in
    another that dumps its programs (the dump itself takes seconds, so the timed
    process does not dump) into a temporary directory, or into `keep_dump/name`."""
    env = dict(os.environ, JAXWHEEL_NO_CACHE="1")
    if env.get("PYTHONPATH"):
        # the children run elsewhere: a relative entry must keep naming this one
        env["PYTHONPATH"] = os.pathsep.join(
            os.path.abspath(p) for p in env["PYTHONPATH"].split(os.pathsep) if p
        )
    first, later, value, checkout = _child(name, env, later=3)
    row = {
        "job": name,
        "checkout": checkout,
        "first_call_s": round(float(first), 2),
        "later_call_s": round(float(later), 4),
        "value": float(value),
    }
    if sizes:
        with tempfile.TemporaryDirectory() as tmp:
            dump_dir = tmp if keep_dump is None else os.path.join(keep_dump, name)
            flags = f" --xla_dump_to={dump_dir} --xla_dump_hlo_as_text"
            env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + flags).strip()
            _child(name, env, later=0)
            row["instructions"], row["kernel"] = _largest_kernel(dump_dir)
            if not row["instructions"]:
                raise RuntimeError(f"job {name}: XLA dumped no optimised program.")
    return row


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description="First-call seconds and optimised HLO size of the analyses, "
        "each job in a fresh process without a compilation cache."
    )
    parser.add_argument(
        "patterns", nargs="*", help=f"substrings of job names ({', '.join(JOBS)})"
    )
    parser.add_argument("--json", action="store_true", help="one JSON line per job")
    parser.add_argument(
        "--no-sizes", action="store_true", help="seconds only (no dumping process)"
    )
    parser.add_argument(
        "--keep-dump",
        metavar="DIR",
        help="keep each job's XLA dump in DIR/JOB (for a breakdown by op_name)",
    )
    args = parser.parse_args(argv)
    names = [n for n in JOBS if not args.patterns or any(p in n for p in args.patterns)]
    if not names:
        parser.error(f"no job matches {args.patterns}; jobs: {', '.join(JOBS)}")
    if not args.json:
        print(
            "| job | first call [s] | later call [s] | instructions | kernel "
            "| checkout |"
        )
        print("|---|---|---|---|---|---|")
    for name in names:
        row = run_job(name, sizes=not args.no_sizes, keep_dump=args.keep_dump)
        if args.json:
            print(json.dumps(row))
        else:
            print(
                f"| {name} | {row['first_call_s']:.1f} | {row['later_call_s']:.3f} "
                f"| {row.get('instructions', '')} | {row.get('kernel', '')} "
                f"| {row['checkout']} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
