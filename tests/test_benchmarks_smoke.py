"""Smoke test of benchmarks/numba_baseline.py: its `--quick` job (8 speeds in
50..65 m/s, 20 s), the numba loop's section points against `jw.poincare`'s.

The numba loop is an independent scalar implementation of the same algorithm
(Dopri5, controller, event location, Filippov rules), so before rounding
differences have grown (t < 1 s; measured: no lane of 64 splits before 1.1 s, the
points agree to 7e-9 there, and the loop against itself from x0 moved by one ulp to
1e-8) the points must agree to 1e-6; a wrong field, rule or controller moves them
by 1e-3..1. After a split (1-4 s) the runs differ by the integration error (~1e-4
at rtol 1e-7) or, in chaotic lanes, by up to the attractor's size: there the check is
that the numba loop differs from jaxwheel no more than from itself perturbed by an
ulp (the script's `explained`), and that non-chaotic lanes stay within 5e-3.
"""

import importlib.util
import json
import os
import pathlib
import subprocess
import sys

import pytest


SCRIPT = (
    pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "numba_baseline.py"
)


# numba runs in its own process: its LLVM (llvmlite) and jaxlib's in one process are
# a known hazard, and a worker of this suite crashed in an XLA cache write with both
# loaded
@pytest.mark.skipif(
    importlib.util.find_spec("numba") is None, reason="numba (the bench extra)"
)
def test_quick_numba_points_match_poincare(tmp_path):
    # vmap is not timed here (its compile alone is ~15 s); the agreement is with
    # the native jw.poincare
    out = tmp_path / "quick.json"
    env = dict(os.environ, JAXWHEEL_NO_CACHE="1")
    subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            "--quick",
            "--vmap-max-lanes",
            "0",
            "--json",
            str(out),
        ],
        check=True,
        env=env,
        capture_output=True,
        timeout=600,
    )
    (r,) = json.loads(out.read_text())["results"]
    lanes = r["lanes"]
    assert len(lanes) == 8
    assert r["failed_jax"] == 0 and r["failed_numba"] == 0
    for lane in lanes:
        assert lane["points_numba"] == lane["points_jax"] > 90, lane
        assert lane["early"] <= 1e-6, lane
        assert lane["explained"], lane
        if not lane["chaotic"]:
            assert lane["max_rel"] <= 5e-3, lane
        # the same step-size sequence up to the split: step counts within 1 %
        assert abs(lane["steps_numba"] / lane["steps_jax"] - 1) < 0.01, lane
    assert sum(lane["chaotic"] for lane in lanes) <= 2


def test_program_sizes_counts_the_largest_kernel(tmp_path):
    """benchmarks/program_sizes.py's counting: instructions are the lines with
    ` = ` of each optimised dump (the HLO text form, one instruction per line), and
    the largest kernel is reported by name; `--help` lists the jobs (start_times.py's
    cases)."""
    spec = importlib.util.spec_from_file_location(
        "program_sizes", SCRIPT.parent / "program_sizes.py"
    )
    sizes = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sizes)
    small = "ENTRY main {\n  a = f64[] parameter(0)\n  ROOT b = f64[] add(a, a)\n}\n"
    large = small.replace("ROOT b", "c = f64[] add(a, a)\n  ROOT b")
    (tmp_path / "module_0001.jit_small.cpu_after_optimizations.txt").write_text(small)
    (tmp_path / "module_0002.jit__big.cpu_after_optimizations.txt").write_text(large)
    (tmp_path / "module_0002.jit__big.cpu_before_optimizations.txt").write_text(
        large * 10
    )
    assert sizes._largest_kernel(str(tmp_path)) == (3, "jit__big")
    help_text = subprocess.run(
        [sys.executable, str(SCRIPT.parent / "program_sizes.py"), "--help"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    # argparse wraps the text at spaces and hyphens: compare without whitespace
    flat = "".join(help_text.split())
    assert all("".join(case.split()) in flat for case in sizes.CASES)
