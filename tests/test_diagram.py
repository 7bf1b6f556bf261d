"""Brute-force bifurcation diagrams: values, persistence, resume, sharding, CLI."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import jaxwheel as jw
import jaxwheel._diagram as diagram_module
from jaxwheel.cli import main


P = jw.WheelsetParams()
SMALL = dict(transient=30.0, samples=4, rtol=1e-10, atol=1e-10, progress=False)


def _small_section(speed, x0):
    """`jw.poincare` with the settings a SMALL diagram uses at each value."""
    return jw.poincare(
        P.replace(speed=speed),
        x0,
        transient=SMALL["transient"],
        n_points=SMALL["samples"],
        t_max=SMALL["transient"] + 10.0 + SMALL["samples"],
        rtol=SMALL["rtol"],
        atol=SMALL["atol"],
        throw=False,
    )


@pytest.fixture(scope="module")
def small_diagram():
    return jw.diagram(P, [40.0, 50.0], chunk_size=1, **SMALL)


def test_sweeps_reproduce_reference_states(small_diagram):
    d = small_diagram
    assert d.directions == ("up", "down")
    assert d.points.shape == (2, 2, 2, 4, 4)  # direction, value, ic (+ mirror), sample
    # docs/model.md: symmetric period-1 cycle at 50 m/s, section point to 1e-6; it is
    # reached from x0, from its mirror, sweeping up (from 40) and down
    target = np.array([0.0223797, 0.0, 0.00264452, -0.461615])
    pts = np.asarray(d.points[:, 1])
    np.testing.assert_allclose(pts, np.broadcast_to(target, pts.shape), atol=1e-6)
    # at 40 m/s every run ends stuck (x2 = 0, stick mode) with a tiny amplitude
    # against the 2.2 cm of hunting at 50 m/s
    final = np.asarray(d.final_states[:, 0])
    assert np.all(final[..., 1] == 0.0)
    modes = jw.initial_mode(final, P.replace(speed=40.0))
    assert np.all(np.asarray(modes) == 0)
    y40 = np.asarray(d.points[:, 0, ..., 0])
    assert np.all(np.abs(y40[np.isfinite(y40)]) < 2e-3)
    # the mirror run restarts each value from the mirror image of its partner's
    # state, so it stays the partner's mirror orbit: on the way down, its run at
    # 40 m/s is the one from -(partner's final state at 50 m/s), not from its own
    # final state there (another phase of the cycle)
    down = d.directions.index("down")
    ends50 = np.asarray(d.final_states[down, 1])
    assert np.max(np.abs(ends50[1] + ends50[0])) > 1e-3  # they do differ
    sec = _small_section(40.0, np.stack([-ends50[0], ends50[1]]))
    got = np.asarray(d.points[down, 0, 1])
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, np.asarray(sec.points[0]), atol=1e-8)


def test_classification_is_stored_with_the_diagram(small_diagram, tmp_path):
    # docs/model.md: stationary (stuck) at 40 m/s, a symmetric period-1 cycle at 50 m/s;
    # the run from x0 and the one from its mirror -x0 are told apart as mirror runs
    c = small_diagram.classification
    kind, period = np.asarray(c.kind), np.asarray(c.period)
    assert np.all(kind[:, 0] == jw.AttractorKind.STATIONARY)
    assert np.all(kind[:, 1] == jw.AttractorKind.PERIODIC)
    assert np.all(period[:, 1] == 1)
    assert np.all(np.asarray(c.symmetry)[:, 1] == jw.Symmetry.SYMMETRIC)
    assert small_diagram.segments(0) == [
        (40.0, 40.0, "stationary"),
        (50.0, 50.0, "symmetric period-1"),
    ]
    path = tmp_path / "d.nc"
    small_diagram.save(path)
    back = jw.BifurcationDiagram.load(path)
    for name in ("kind", "period", "symmetry", "num_clusters", "mirror_distance"):
        np.testing.assert_array_equal(
            getattr(back.classification, name), getattr(c, name)
        )
    assert "0 stationary" in small_diagram.to_xarray().attrs["kind_codes"]


def _synthetic(points, x0, final_states, value):
    """A one-value, one-direction diagram with the given section points per ic."""
    nic = len(x0)
    return jw.BifurcationDiagram(
        values=np.array([value]),
        points=np.asarray(points)[None, None],
        num_points=np.full((1, 1, nic), points.shape[1]),
        final_states=np.asarray(final_states)[None, None],
        result=np.zeros((1, 1, nic), int),
        final_times=np.zeros((1, 1, nic)),
        x0=np.asarray(x0),
        base=P.replace(speed=value),
        directions=("independent",),
        parameter="speed",
        transient=0.0,
        rtol=1e-7,
        atol=1e-7,
    )


def test_classify_diagram_mirror_pairs_and_exponents(tmp_path, monkeypatch):
    # Period-3 points (3 distinct points repeated) and their mirror run on another
    # set: an asymmetric period-3 pair. Unordered scatter: neither periodic nor on a
    # closed curve, so the largest exponent of those runs is computed, from their
    # final states; it must be the exponent of that lane's state and value.
    rng = np.random.default_rng(0)
    three = np.array(
        [[0.02, 0, 0.001, -0.4], [0.025, 0, 0.002, -0.5], [0.03, 0, 0.0, -0.3]]
    )
    a = np.tile(three, (4, 1))
    b = a.copy()
    b[:, 0] += 0.003
    scatter = [
        np.column_stack(
            [
                0.02 + 0.005 * rng.random(12),
                np.zeros(12),
                0.003 * rng.random(12),
                -0.4 - 0.1 * rng.random(12),
            ]
        )
        for _ in range(2)
    ]
    cycle = [0.0223797, 0.0, 0.00264452, -0.461615]  # docs/model.md, V = 50
    finals = [cycle, cycle, cycle, [0.01, 0.0, 0.0, 0.0]]
    x0 = [[0.01, 0, 0, 0], [-0.01, 0, 0, 0], [0.0, 0, 0, 0], [0.0, 0, 0, 0]]
    diag = _synthetic(np.stack([a, b, *scatter]), x0, finals, 50.0)
    plain = jw.classify_diagram(diag, progress=False).classification
    np.testing.assert_array_equal(np.asarray(plain.kind)[0, 0], [1, 1, 4, 4])
    np.testing.assert_array_equal(np.asarray(plain.period)[0, 0], [3, 3, 0, 0])
    # the origin has no mirror run: UNKNOWN
    np.testing.assert_array_equal(np.asarray(plain.symmetry)[0, 0], [2, 2, 0, 0])
    assert np.all(np.isnan(np.asarray(plain.largest_exponent)))
    kwargs = dict(
        exponents=True, exponent_time=5.0, progress=False, checkpoint=tmp_path
    )
    full = jw.classify_diagram(diag, **kwargs).classification
    lam = np.asarray(full.largest_exponent)[0, 0]
    assert np.all(np.isnan(lam[:2]))  # periodic: no exponent needed
    direct = jw.lyapunov_spectrum(
        P.replace(speed=50.0), np.array(finals[2:]), time=5.0, num_exponents=1
    )
    # the same lanes in another batch: equal to the integration noise
    np.testing.assert_allclose(lam[2:], np.asarray(direct.exponents)[:, 0], rtol=1e-6)
    assert np.all(np.asarray(full.kind)[0, 0, 2:] == jw.AttractorKind.UNDECIDED)

    def no_recompute(*args, **kw):
        raise AssertionError("a checkpointed chunk was recomputed")

    monkeypatch.setattr(diagram_module, "lyapunov_spectrum", no_recompute)
    again = jw.classify_diagram(diag, **kwargs).classification
    np.testing.assert_array_equal(again.largest_exponent, full.largest_exponent)


def test_independent_equals_poincare():
    d = jw.diagram(P, [47.0, 55.0], directions=("independent",), **SMALL)
    for i, v in enumerate((47.0, 55.0)):
        sec = _small_section(v, [[0.01, 0, 0, 0], [-0.01, 0, 0, 0]])
        np.testing.assert_allclose(d.points[0, i], sec.points, atol=1e-8)


def test_netcdf_round_trip(small_diagram, tmp_path):
    path = tmp_path / "d.nc"
    small_diagram.save(path)
    back = jw.BifurcationDiagram.load(path)
    np.testing.assert_array_equal(
        np.asarray(back.points), np.asarray(small_diagram.points)
    )
    np.testing.assert_array_equal(back.num_points, small_diagram.num_points)
    np.testing.assert_array_equal(back.values, small_diagram.values)
    assert back.directions == small_diagram.directions
    assert back.transient == small_diagram.transient
    ds = small_diagram.to_xarray()
    assert ds.attrs["param_conicity"] == 0.15
    assert ds["points"].dims == ("direction", "speed", "ic", "sample", "component")


def test_interrupted_sweep_resumes(small_diagram, tmp_path, monkeypatch):
    class Stop(Exception):
        pass

    def stop_after_first(done, total):
        if done == 1:
            raise Stop

    with pytest.raises(Stop):
        jw.diagram(
            P,
            [40.0, 50.0],
            chunk_size=1,
            checkpoint=tmp_path,
            on_chunk=stop_after_first,
            **SMALL,
        )
    assert sorted(p.name for p in tmp_path.glob("sweep_*.npz")) == ["sweep_00000.npz"]
    calls = []
    original = diagram_module._sweep_chunk

    def counting(*args):
        calls.append(1)
        return original(*args)

    monkeypatch.setattr(diagram_module, "_sweep_chunk", counting)
    resumed = jw.diagram(P, [40.0, 50.0], chunk_size=1, checkpoint=tmp_path, **SMALL)
    assert len(calls) == 1  # only the unfinished chunk was computed
    np.testing.assert_array_equal(
        np.asarray(resumed.points), np.asarray(small_diagram.points)
    )
    with pytest.raises(ValueError, match="different diagram"):
        jw.diagram(P, [40.0, 51.0], chunk_size=1, checkpoint=tmp_path, **SMALL)


def test_sharded_sweep_equals_unsharded(small_diagram, tmp_path):
    # Two host devices (XLA_FLAGS must be set before jax starts: a subprocess); the
    # lanes are split across them by a 1-D mesh.
    out = tmp_path / "sharded.npy"
    code = (
        "import jax, numpy as np, jaxwheel as jw\n"
        "assert len(jax.devices()) == 2\n"
        "d = jw.diagram(jw.WheelsetParams(), [40.0, 50.0], chunk_size=1,"
        " transient=30.0, samples=4, rtol=1e-10, atol=1e-10, progress=False)\n"
        "assert len(d.points.sharding.device_set) >= 1\n"
        f"np.save({str(out)!r}, np.asarray(d.points))\n"
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=600)
    np.testing.assert_allclose(np.load(out), small_diagram.points, atol=1e-9)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(parameter="velocity"), "parameter"),
        (dict(directions=("sideways",)), "directions"),
        (dict(samples=0), "samples"),
        (dict(transient=-1.0), "transient"),
        (dict(chunk_size=0), "chunk_size"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        jw.diagram(P, [50.0], **kwargs)
    with pytest.raises(ValueError, match="speed"):
        jw.diagram(P, [-1.0, 50.0])


def test_cli_diagram_writes_figure_and_data(tmp_path, capsys):
    png, nc = tmp_path / "d.png", tmp_path / "d.nc"
    main(
        [
            "diagram",
            "--from",
            "49",
            "--to",
            "51",
            "--num",
            "3",
            "--transient",
            "5",
            "--samples",
            "3",
            "--out",
            str(png),
            "--data",
            str(nc),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert "Estimated time" in err and "3 values" in err
    assert png.stat().st_size > 10_000
    d = jw.BifurcationDiagram.load(nc)
    assert d.points.shape == (2, 3, 2, 3, 4)
    assert np.all(np.asarray(d.num_points) == 3)


def test_cli_section_json(capsys):
    main(["section", "--speed", "50", "--points", "2", "--transient", "20", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert len(out["points"]) == 2 and len(out["return_times"]) == 2
    np.testing.assert_allclose(
        out["points"][0], [0.0223797, 0, 0.00264452, -0.461615], atol=1e-5
    )  # rtol 1e-7 of the CLI default
