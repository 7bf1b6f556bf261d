"""Parameters and results print their values (jaxwheel/_misc/repr.py).

The printed numbers are read back and compared with the Module's own leaves, so a
repr that drops, rounds badly or mislabels a value fails. Most tests build results by
hand (no JAX compilation); one runs a short simulation and section.
"""

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwheel as jw
from jaxwheel._misc.repr import pformat


def _field(text: str, name: str) -> str:
    """The printed value of `name=...` (up to the next top-level comma/newline)."""
    match = re.search(rf"\b{name}=([^\n]*?),?\n", text)
    assert match, f"{name} missing from\n{text}"
    return match.group(1)


def test_params_print_every_value():
    p = jw.WheelsetParams(speed=55.0, static_friction=1234.5)
    text = repr(p)
    assert "f64[]" not in text
    for name in jw.field_names():
        # 8 significant digits are printed: read back to 1e-7 relative
        printed = float(_field(text, name))
        np.testing.assert_allclose(printed, float(getattr(p, name)), rtol=1e-7)
    assert str(p) == text


def test_batched_params_are_summarised():
    speeds = jnp.linspace(50.0, 65.0, 512)
    text = repr(jw.WheelsetParams(speed=speeds))
    speed = _field(text, "speed")
    # shape, then the first and last three values (not 512 of them)
    assert speed.startswith("f64[512][50.0, ")
    assert speed.endswith(", 65.0]")
    assert speed.count(",") == 6
    assert float(_field(text, "mass")) == 1022.0


def test_traced_leaves_print_as_shape_and_dtype():
    seen = {}

    @jax.jit
    def f(p, x):
        seen["params"] = repr(p)
        seen["section"] = repr(_section(x, RESULT_CODES[:2]))
        return p.speed

    f(jw.WheelsetParams(), jnp.zeros((2, 3, 4)))
    assert "speed=f64[]" in seen["params"]
    assert "points=f64[2,3,4]" in seen["section"]
    assert "result=RESULTS(i32[2])" in seen["section"]  # traced codes: no names


RESULT_CODES = jnp.array([0, 0, 1, 5, 0], dtype=jnp.int32)


def _section(points, codes):
    """A hand-made `Section` with `points` (batch, n, 4) and per-lane result codes."""
    batch, n = points.shape[:-2], points.shape[-2]
    return jw.Section(
        points=points,
        times=jnp.zeros((*batch, n)),
        return_times=jnp.full((*batch, n), 0.194144),
        num_points=jnp.full(batch, n, jnp.int32),
        x_final=points[..., -1, :],
        t_final=jnp.full(batch, 6.5),
        mode_final=jnp.full(batch, int(jw.Mode.STICK), jnp.int32),
        stats=jw.Stats(*(jnp.full(batch, k, jnp.int32) for k in (10, 8, 2, 4))),
        result=eqx.tree_at(lambda r: r._value, jw.RESULTS.successful, codes),
    )


def test_results_enum_prints_names():
    # by name, not by message (the successful one's is empty: `RESULTS<>`)
    assert pformat(jw.RESULTS.successful) == "RESULTS.successful"
    assert pformat(jw.RESULTS.max_steps_reached) == "RESULTS.max_steps_reached"
    sec = _section(jnp.ones((5, 2, 4)), RESULT_CODES)
    text = pformat(sec, width=1000)  # one line per field
    names = list(jw.RESULTS._name_to_item)
    expected = ", ".join(names[int(c)] for c in RESULT_CODES)
    assert f"result=RESULTS[{expected}]" in text
    assert "mode_final=Mode[STICK, STICK, STICK, STICK, STICK]" in text
    # a large batch: counts per name
    many = jnp.repeat(RESULT_CODES, 20)
    text = pformat(_section(jnp.ones((100, 1, 4)), many), width=1000)
    counts = "successful: 60, max_steps_reached: 20, max_time_reached: 20"
    assert f"result=RESULTS[100]({counts})" in text


def test_unbatched_section_prints_values():
    ref = np.array([0.0223797, 0.0, 0.00264452, -0.461615])  # MODEL.md
    sec = _section(jnp.asarray(np.tile(ref, (2, 1))), RESULT_CODES[0])
    text = repr(sec)
    assert "result=RESULTS.successful" in text
    assert float(_field(text, "t_final")) == 6.5
    x_final = [float(v) for v in _field(text, "x_final").strip("[]").split(",")]
    np.testing.assert_array_equal(x_final, ref)  # all within 8 digits: exact
    assert "stats=Stats(num_steps=10, num_accepted=8, num_rejected=2" in text


def test_classification_says_it_in_words():
    c = jw.Classification(
        kind=jnp.int32(jw.AttractorKind.QUASIPERIODIC),
        period=jnp.int32(0),
        num_clusters=jnp.int32(100),
        symmetry=jnp.int32(jw.Symmetry.ASYMMETRIC),
        largest_exponent=jnp.float64(0.003),
        exponent_stderr=jnp.float64(0.004),
        confidence=jnp.float64(0.75),
        num_points=jnp.int32(100),
        curve_violations=jnp.float64(0.0),
        mirror_distance=jnp.float64(12.0),
        multipliers=jnp.full(3, jnp.nan, jnp.complex128),
        refined=jnp.bool_(False),
    )
    text = repr(c)
    assert f"describe={c.describe()!r}" in text
    assert "asymmetric quasi-periodic" in text
    assert "kind=AttractorKind.QUASIPERIODIC" in text
    assert "symmetry=Symmetry.ASYMMETRIC" in text
    # a small batch: one description per entry, in order
    pair = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), c)
    pair = eqx.tree_at(lambda c: c.kind, pair, jnp.array([2, 1], jnp.int32))
    pair = eqx.tree_at(lambda c: c.period, pair, jnp.array([0, 2], jnp.int32))
    text = pformat(pair, width=1000)  # one line per field
    assert "kind=AttractorKind[QUASIPERIODIC, PERIODIC]" in text
    first = jax.tree_util.tree_map(lambda a: a[0], pair).describe()
    second = jax.tree_util.tree_map(lambda a: a[1], pair).describe()
    assert second.startswith("asymmetric period-2")
    assert f"describe=[{first!r}, {second!r}]" in text


def test_simulated_trajectory_and_section_print_values():
    p = jw.WheelsetParams(speed=50.0)
    traj = jw.simulate(p, [0.01, 0, 0, 0], 1.0, ts=jnp.linspace(0.0, 1.0, 11))
    text = repr(traj)
    assert "result=RESULTS.successful" in text
    assert f"num_events={int(traj.num_events)}," in text
    assert f"mode_final=Mode.{jw.Mode(int(traj.mode_final)).name}" in text
    # 11 save times print in full; padded event kinds are counted by name
    ts = [float(v) for v in re.search(r"ts=\[([^\]]*)\]", text).group(1).split(",")]
    np.testing.assert_allclose(ts, np.linspace(0.0, 1.0, 11), rtol=0, atol=1e-12)
    kinds = np.asarray(traj.event_kinds)
    n_up = int(np.sum(kinds == int(jw.SigmaKind.CROSSING_UP)))
    assert f"CROSSING_UP: {n_up}" in _field(text, "event_kinds")

    sec = jw.poincare(p, [0.01, 0, 0, 0], transient=5.0, n_points=3)
    text = repr(sec)
    printed = [float(v) for v in _field(text, "return_times").strip("[]").split(",")]
    np.testing.assert_allclose(printed, np.asarray(sec.return_times), rtol=1e-7)
    # the section's period at 50 m/s (MODEL.md 0.194144 s, converged to 1e-6 here)
    np.testing.assert_allclose(printed, 0.194144, atol=1e-6)


def test_ipython_pretty_uses_the_same_text():
    pretty = pytest.importorskip("IPython.lib.pretty")
    p = jw.WheelsetParams(speed=60.0)
    assert pretty.pretty(p) == repr(p)
    assert pformat([p]).startswith("[\n  WheelsetParams(\n    speed=60.0,")
    # a result nested in an equinox pretty-print uses the same formatter
    assert "speed=60.0" in eqx.tree_pformat({"p": p})
