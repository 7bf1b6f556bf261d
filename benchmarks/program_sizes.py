"""First calls of the analyses: seconds, and the size of the program XLA compiled.

The jobs are `start_times.py`'s cases (the README's calls), run the way it runs
them (`run_case`). Each runs in its own fresh process with no compilation cache, so
its first call is what a new user waits for (tracing and XLA's compile included;
the imports and the setup line are not timed). XLA dumps the optimised programs to
a temporary directory (`--xla_dump_to`), and the job's largest kernel is counted in
optimised HLO instructions, fused computations included. That count does not
depend on the machine's speed or load, which the seconds do (on a shared 2-core VM
by 30 % from one run to the next), so it is the figure to compare when two
versions of the code are measured on different days.

    python benchmarks/program_sizes.py                  # every job
    python benchmarks/program_sizes.py hunting_cycle    # cases whose name contains it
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
import sys
import tempfile


sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from start_times import CASES, run_case  # noqa: E402


def _largest_kernel(dump_dir: str) -> tuple[int, str]:
    best = (0, "")
    for path in glob.glob(os.path.join(dump_dir, "*after_optimizations.txt")):
        with open(path) as f:
            count = sum(1 for line in f if " = " in line)
        name = pathlib.Path(path).name
        name = re.sub(r"^module_\d+\.|\.cpu_after_optimizations\.txt$", "", name)
        best = max(best, (count, name))
    return best


def run_job(name: str, sizes: bool = True, keep_dump: str | None = None) -> dict:
    """The case's seconds in one fresh process, and (`sizes`) its largest kernel in
    another that dumps its programs (the dump itself takes seconds, so the timed
    process does not dump) into a temporary directory, or into `keep_dump/N` (`N`
    the case's index in `CASES`)."""
    env = dict(os.environ, JAXWHEEL_NO_CACHE="1")
    timed = run_case(name, 4, env)
    first, *later = timed["times"]
    row = {
        "job": name,
        "checkout": str(pathlib.Path(timed["checkout"]).parents[1]),
        "first_call_s": round(first, 2),
        "later_call_s": round(min(later), 4),
    }
    if sizes:
        with tempfile.TemporaryDirectory() as tmp:
            index = list(CASES).index(name)
            dump_dir = tmp if keep_dump is None else os.path.join(keep_dump, str(index))
            flags = f" --xla_dump_to={dump_dir} --xla_dump_hlo_as_text"
            run_case(name, 1, dict(env, XLA_FLAGS=(env.get("XLA_FLAGS", "") + flags)))
            row["instructions"], row["kernel"] = _largest_kernel(dump_dir)
            if not row["instructions"]:
                raise RuntimeError(f"job {name}: XLA dumped no optimised program.")
    return row


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description="First-call seconds and optimised HLO size of the README's "
        "calls (start_times.py's cases), each in a fresh process without a "
        "compilation cache."
    )
    parser.add_argument(
        "patterns", nargs="*", help="substrings of case names: " + "; ".join(CASES)
    )
    parser.add_argument("--json", action="store_true", help="one JSON line per job")
    parser.add_argument(
        "--no-sizes", action="store_true", help="seconds only (no dumping process)"
    )
    parser.add_argument(
        "--keep-dump",
        metavar="DIR",
        help="keep each job's XLA dump in DIR/N, N the case's index (for a "
        "breakdown by op_name)",
    )
    args = parser.parse_args(argv)
    patterns = args.patterns
    names = [n for n in CASES if not patterns or any(p in n for p in patterns)]
    if not names:
        parser.error(f"no case matches {args.patterns}; cases: {'; '.join(CASES)}")
    if not args.json:
        print(
            "| job | first call [s] | later call [s] | instructions | kernel "
            "| checkout |"
        )
        print("|---|---|---|---|---|---|")
    for name in names:
        row = run_job(name, sizes=not args.no_sizes, keep_dump=args.keep_dump)
        if args.json:
            print(json.dumps(row), flush=True)
        else:
            print(
                f"| {name} | {row['first_call_s']:.1f} | {row['later_call_s']:.3f} "
                f"| {row.get('instructions', '')} | {row.get('kernel', '')} "
                f"| {row['checkout']} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
