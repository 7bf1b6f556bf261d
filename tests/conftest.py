import os
import pathlib
import tempfile

import jax


os.environ.setdefault("MPLBACKEND", "Agg")
jax.config.update("jax_enable_x64", True)

# One persistent compilation cache for the whole run: the xdist workers and the
# notebook kernels (tests/test_notebooks.py) reuse each other's compiled kernels
# (the same shooting, section and tuning kernels recur across files). Fresh per run
# (keyed by xdist's run id), so nothing carries over between runs.
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID", f"pid{os.getpid()}")
JAX_CACHE_DIR = pathlib.Path(tempfile.gettempdir()) / f"jaxwheel-test-cache-{_RUN}"
JAX_CACHE_DIR.mkdir(exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(JAX_CACHE_DIR))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


# The longest files first: with `-n auto --dist loadfile` each file runs on one
# worker, and starting the long ones first keeps a worker from idling at the end.
_LONGEST_FIRST = ("test_notebooks.py", "test_simulate.py", "test_tuning.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


# `JAXWHEEL_COMPILE_LOG=DIR` writes, per worker, the seconds each test spent tracing,
# lowering and compiling (JAX's monitoring events): where the suite's time goes.
_COMPILE_LOG = os.environ.get("JAXWHEEL_COMPILE_LOG")
if _COMPILE_LOG:
    import collections
    import json

    import jax.monitoring
    import pytest

    _compile = collections.defaultdict(float)
    _current = ["<collection>"]

    def _listener(event, duration, **kwargs):
        if event.startswith("/jax/core/compile/"):
            _compile[(_current[0], event.rsplit("/", 1)[-1])] += duration

    jax.monitoring.register_event_duration_secs_listener(_listener)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _current[0] = item.nodeid
        yield

    def pytest_sessionfinish(session):
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        rows = collections.defaultdict(dict)
        for (test, event), seconds in _compile.items():
            rows[test][event] = seconds
        pathlib.Path(_COMPILE_LOG).mkdir(parents=True, exist_ok=True)
        path = pathlib.Path(_COMPILE_LOG) / f"{worker}.json"
        path.write_text(json.dumps(rows, indent=1))
