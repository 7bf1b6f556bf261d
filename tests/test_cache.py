"""The persistent compilation cache jaxwheel turns on at import
(jaxwheel/_misc/cache.py).

What is checked is JAX's own record of the cache (its `jax.monitoring` events and the
files in the directory), not wall-clock times, so a loaded machine cannot make it
flake: a first process writes the integrator's compiled kernel, a second one with the
same directory reads it back instead of compiling.
"""

import json
import os
import subprocess
import sys

import jax

import jaxwheel as jw
from jaxwheel._misc.cache import default_cache_dir, enable_compilation_cache


def test_default_directory_and_switches(monkeypatch, tmp_path):
    for name in ("JAXWHEEL_CACHE_DIR", "JAXWHEEL_NO_CACHE", "XDG_CACHE_HOME"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_cache_dir() == str(tmp_path / "home" / ".cache" / "jaxwheel" / "jax")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == str(tmp_path / "xdg" / "jaxwheel" / "jax")
    monkeypatch.setenv("JAXWHEEL_CACHE_DIR", str(tmp_path / "mine"))
    assert default_cache_dir() == str(tmp_path / "mine")
    monkeypatch.setenv("JAXWHEEL_CACHE_DIR", "")
    assert default_cache_dir() is None
    monkeypatch.setenv("JAXWHEEL_CACHE_DIR", str(tmp_path / "mine"))
    monkeypatch.setenv("JAXWHEEL_NO_CACHE", "1")
    assert default_cache_dir() is None


def test_a_directory_the_user_chose_is_kept(monkeypatch, tmp_path):
    own = str(tmp_path / "own")
    before = jax.config.jax_compilation_cache_dir
    monkeypatch.delenv("JAXWHEEL_NO_CACHE", raising=False)
    monkeypatch.setenv("JAXWHEEL_CACHE_DIR", str(tmp_path / "other"))
    # as if the user had set it before importing jaxwheel (nothing compiles here)
    jax.config.update("jax_compilation_cache_dir", own)
    try:
        assert enable_compilation_cache() == own
        assert jax.config.jax_compilation_cache_dir == own
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
    assert not (tmp_path / "other").exists()


def test_the_test_run_has_no_cache():
    # tests/conftest.py: cache writes can segfault in jaxlib 0.10.2
    if os.environ.get("JAXWHEEL_TEST_CACHE", "").strip() in ("", "0"):
        assert os.environ["JAXWHEEL_NO_CACHE"] == "1"
        assert jax.config.jax_compilation_cache_dir is None


_CHILD = """
import json, os, jax
events = {}
def count(event, **kwargs):
    events[event] = events.get(event, 0) + 1
jax.monitoring.register_event_listener(count)
import jaxwheel as jw
x = jw.simulate(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0], 0.5).x_final
x = [float(v) for v in x]  # before the counts: iterating compiles `unstack`
print(json.dumps({
    "dir": jax.config.jax_compilation_cache_dir,
    "hits": events.get("/jax/compilation_cache/cache_hits", 0),
    "misses": events.get("/jax/compilation_cache/cache_misses", 0),
    "x": x,
}))
"""


def _run(env):
    out = subprocess.run(
        [sys.executable, "-c", _CHILD],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _entries(cache):
    return sorted(p.name for p in cache.iterdir() if p.name.endswith("-cache"))


def _loop_entries(names):
    return [n for n in names if n.startswith(("jit__one_lane-", "jit__run_lanes-"))]


def test_second_process_reads_the_compiled_kernels(tmp_path):
    cache = tmp_path / "cache"
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("JAX_COMPILATION_CACHE_DIR", "JAXWHEEL_NO_CACHE")
    }
    env["JAXWHEEL_CACHE_DIR"] = str(cache)
    env["PYTHONPATH"] = os.pathsep.join(
        [os.path.dirname(os.path.dirname(jw.__file__)), env.get("PYTHONPATH", "")]
    )
    first = _run(env)
    assert first["dir"] == str(cache)
    assert first["hits"] == 0 and first["misses"] >= 1
    written = _entries(cache)
    # the event-driven integrator's loop (several seconds to compile) is among them:
    # one lane's, compiled as `_one_lane` (the analyses' emitters), or a batch's
    assert _loop_entries(written)
    second = _run(env)
    # every entry the first process wrote is read back, none of the loop's kernels is
    # compiled and written again. JAX counts a write as a "miss", and whether a small
    # kernel is written depends on how long it took to compile (the cache's minimum
    # compile time): under load the second process may write more of them than the
    # first (CI: 3 against 1), so the number of misses is not compared.
    assert second["hits"] >= len(written)
    assert _loop_entries(_entries(cache)) == _loop_entries(written)
    assert second["x"] == first["x"]  # the same executable: bitwise the same state
    # switched off: no directory, no cache traffic
    env["JAXWHEEL_NO_CACHE"] = "1"
    off = _run(env)
    assert off["dir"] is None and off["hits"] == 0
