"""Every notebook runs top to bottom from a fresh kernel in quick mode
(`JAXWHEEL_QUICK=1`: lower resolutions and times, no figure files written). The
numbers the notebooks print are checked by the library's own tests; here a failing
cell fails the test. The test run's persistent compilation cache (conftest.py)
serves all the kernels."""

import pathlib

import nbformat
import pytest
from conftest import JAX_CACHE_DIR
from nbclient import NotebookClient


NOTEBOOKS = sorted((pathlib.Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


def test_notebooks_exist():
    names = {p.stem for p in NOTEBOOKS}
    for stem in (
        "01_quickstart",
        "02_stationary_and_hopf",
        "03_bifurcation_diagram",
        "04_poincare_lyapunov",
        "05_cycles_and_critical_speed",
        "06_conicity",
        "07_damper_tuning",
    ):
        assert stem in names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXWHEEL_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(JAX_CACHE_DIR))
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    book = nbformat.read(path, as_version=4)
    client = NotebookClient(
        book,
        timeout=900,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},
    )
    client.execute()
    errors = [
        out
        for cell in book.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
        if out.get("output_type") == "error"
    ]
    assert not errors
