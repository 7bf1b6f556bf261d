r"""Brute-force bifurcation diagrams: Poincare-section points over a parameter grid.

Two ways to sweep, as in the paper:

- *continuation sweeps* up and down the grid: each value starts from the final state
  of the previous one, so coexisting attractors and hysteresis show. The grid is a
  `lax.scan`; its lanes (every initial condition, its mirror, and both directions) run
  together in one compiled loop.
- *independent* runs: every value from the same initial states, all values as lanes
  of one loop.

Long sweeps run in chunks of grid values with a progress bar; with a `checkpoint`
directory each finished chunk is written to disk and an interrupted run resumes
without recomputing finished chunks.

Each run is then classified (stationary, period-$k$, quasi-periodic, chaotic,
symmetric or one of a mirror pair) from its section points, its mirror run's, and
optionally its largest Lyapunov exponent; the classification is stored with the
diagram and in its netCDF file.
"""

import dataclasses
import hashlib
import json
import pathlib
import zipfile
import zlib
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._continuation.lens import lens_fields, Where
from .._engine.integrate import EventDrivenSolver
from .._engine.poincare import _run_section
from .._engine.solution import RESULTS
from .._misc.custom_types import Array, Float, Int
from .._misc.repr import pretty_repr
from .._misc.traced import traced_numbers
from .._misc.user_warning import warn_user
from .._wheelset.params import field_names, WheelsetParams
from .classify import (
    apply_shooting,
    AttractorKind,
    Classification,
    classify_points,
    kind_in_words,
    refine_undecided,
    Symmetry,
    wheelset_thresholds,
)
from .lyapunov import lyapunov_spectrum


_DIRECTIONS = ("up", "down", "independent")
_NUM_OUTPUTS = 5  # points, counts, final states, result codes, final times


@pretty_repr(codes={"result": RESULTS})
class BifurcationDiagram(eqx.Module):
    r"""Section points of a brute-force bifurcation diagram.

    **Fields** (`ndir` sweep directions, `nval` grid values, `nic` initial states per
    direction, `nsample` section points per value; NaN where fewer were found):

    - `values`: the grid of the swept parameter, increasing, shape `(nval,)`.
    - `points`: `(ndir, nval, nic, nsample, 4)` section states $[y, 0, \psi, \dot\psi]$
        on $\{\dot y = 0, y \ge 0\}$ reached from $\dot y > 0$.
    - `num_points`: `(ndir, nval, nic)` how many are valid (0: stationary).
    - `final_states`: `(ndir, nval, nic, 4)` the state each run ended in (the start
        of the next value in a continuation sweep).
    - `result`: `(ndir, nval, nic)` [`jaxwheel.RESULTS`][] codes: `successful` for
        every run that reached its end without failure, whether it found `nsample`
        points or fewer (a stationary or very slow orbit: `num_points` says how
        many); any other code is a failed run (a step or event limit, a non-finite
        state), classified `FAILED`.
    - `final_times`: `(ndir, nval, nic)` the simulated time of each run.
    - `x0`: `(nic, 4)` the initial states.
    - `directions`, `parameter`, `transient`, `rtol`, `atol`, `base`: how it was
        made (`parameter` names the swept `WheelsetParams` field; `base` holds the
        other parameters).
    - `classification`: a [`jaxwheel.Classification`][] with batch shape
        `(ndir, nval, nic)`, or `None` if the diagram was not classified (see
        [`jaxwheel.classify_diagram`][]).
    - `mirror_partner`: `(nic,)` for each initial state the index of the one that is
        its mirror image $-x_0$ (the run whose orbit is this run's mirror orbit), -1
        where there is none (a state at the origin is its own mirror, which says
        nothing). Derived from `x0` when not given; the sweep's mirror runs restart
        from their partner's mirror image and the classification compares each run
        with its partner's points, both by this index.

    **Example:**

    ```python
    diag = jw.diagram(jw.WheelsetParams(), jnp.linspace(50.0, 60.0, 41))
    diag.points.shape  # (2, 41, 2, 40, 4): up/down, values, x0 and -x0, samples
    up = diag.directions.index("up")
    y = diag.points[up, :, 0, :, 0]  # y of the section points from x0, sweeping up
    diag.segments()  # [(50.0, ..., "symmetric period-1"), ...]
    diag.save("diagram.nc")
    same = jw.BifurcationDiagram.load("diagram.nc")
    ```
    """

    values: Float[Array, " nval"]
    points: Float[Array, "ndir nval nic nsample 4"]
    num_points: Int[Array, "ndir nval nic"]
    final_states: Float[Array, "ndir nval nic 4"]
    result: Int[Array, "ndir nval nic"]
    final_times: Float[Array, "ndir nval nic"]
    x0: Float[Array, "nic 4"]
    base: WheelsetParams
    directions: tuple[str, ...] = eqx.field(static=True)
    parameter: str = eqx.field(static=True)
    transient: float = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    classification: Classification | None = None
    mirror_partner: Int[Array, " nic"] | None = None

    def __post_init__(self):
        # the one place the pairing is derived; the sweep, the classification and
        # the file all read the field
        if self.mirror_partner is None:
            self.mirror_partner = jnp.asarray(_mirror_index(np.asarray(self.x0)))

    def to_xarray(self):
        """The diagram as an `xarray.Dataset` (dims direction, the swept parameter,
        ic, sample, component), with the parameters and tolerances as attributes.

        **Returns:** an `xarray.Dataset` with the data variables `points`,
        `num_points`, `final_states`, `result`, `final_times`, `x0`,
        `mirror_partner` and, when
        classified, the [`jaxwheel.Classification`][] fields `kind`, `period`,
        `num_clusters`, `symmetry`, `largest_exponent`, `exponent_stderr`,
        `curve_violations`, `mirror_distance` (codes also listed in the attributes
        `kind_codes`, `symmetry_codes`). The value dimension is named after the
        swept parameter (e.g. `speed`) and is a coordinate, as are `direction` and
        `component` (`y`, `ydot`, `psi`, `psidot`); the attributes hold `parameter`,
        `transient`, `rtol`, `atol` and every other parameter as `param_<name>`.
        Following the CF conventions, every variable and coordinate has a
        `long_name`, every quantity its `units` (UDUNITS strings; the state arrays,
        whose components differ, give them per component), and the code variables
        `result`, `kind` and `symmetry` their `flag_values` and `flag_meanings`.
        """
        import xarray as xr

        attrs = {
            "Conventions": "CF-1.10",
            "title": f"jaxwheel bifurcation diagram over {self.parameter}",
            "parameter": self.parameter,
            "transient": self.transient,
            "rtol": self.rtol,
            "atol": self.atol,
            "section": "ydot = 0, y >= 0, reached from ydot > 0",
            "source": "jaxwheel",
        }
        for name in field_names():
            if name != self.parameter:
                attrs[f"param_{name}"] = float(np.asarray(getattr(self.base, name)))
        dims = ("direction", self.parameter, "ic")
        data = {
            "points": (dims + ("sample", "component"), np.asarray(self.points)),
            "num_points": (dims, np.asarray(self.num_points)),
            "final_states": (dims + ("component",), np.asarray(self.final_states)),
            "result": (dims, np.asarray(self.result)),
            "final_times": (dims, np.asarray(self.final_times)),
            "x0": (("ic", "component"), np.asarray(self.x0)),
            "mirror_partner": (("ic",), np.asarray(self.mirror_partner, np.int32)),
        }
        if self.classification is not None:
            for name in _CLASSIFICATION_FIELDS:
                data[name] = (dims, np.asarray(getattr(self.classification, name)))
            c = self.classification
            data["refined"] = (dims, np.asarray(c.refined).astype(np.int8))
            mu = np.asarray(c.multipliers)
            data["multipliers_real"] = (dims + ("multiplier",), mu.real)
            data["multipliers_imag"] = (dims + ("multiplier",), mu.imag)
            attrs["kind_codes"] = ", ".join(
                f"{k.value} {k.name.lower()}" for k in AttractorKind
            )
            attrs["symmetry_codes"] = ", ".join(
                f"{k.value} {k.name.lower()}" for k in Symmetry
            )
        ds = xr.Dataset(
            data_vars=data,
            coords={
                "direction": list(self.directions),
                self.parameter: np.asarray(self.values),
                "component": list(_COMPONENTS),
            },
            attrs=attrs,
        )
        for name, meta in _variable_attrs(self.parameter).items():
            if name in ds.variables:
                ds[name].attrs.update(meta)
        return ds

    def save(self, path) -> None:
        """Write the diagram to a netCDF file (see `to_xarray`).

        **Arguments:**

        - `path`: the file to write (a `str` or path-like; overwritten), through
            `xarray.Dataset.to_netcdf` and whichever netCDF engine xarray finds.

        **Returns:** `None`.
        """
        self.to_xarray().to_netcdf(path)

    @classmethod
    def load(cls, path) -> "BifurcationDiagram":
        r"""Read a diagram written by `save`.

        **Arguments:**

        - `path`: a netCDF file written by [`jaxwheel.BifurcationDiagram.save`][].

        **Returns:** the [`jaxwheel.BifurcationDiagram`][], its classification
        included when one was saved (its `confidence` recomputed as
        $\lambda_1/\sigma$). The swept field of `base` is set to the first grid
        value (the file does not keep the original one).

        **Raises:** `FileNotFoundError` for a missing file; `ValueError` saying the
        file is not a jaxwheel diagram, and what it lacks, for anything else (a text,
        image or `.npz` file, another program's netCDF, a diagram missing a
        variable or attribute).
        """
        import xarray as xr

        path = pathlib.Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no diagram file {path}.")
        try:
            with xr.open_dataset(path, decode_times=False) as ds:
                ds = ds.load()
        except Exception as e:  # noqa: BLE001 (every backend raises its own)
            raise ValueError(
                f"{path} is not a jaxwheel diagram: it cannot be read as netCDF "
                f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})."
            ) from None
        missing = [a for a in _REQUIRED_ATTRS if a not in ds.attrs]
        parameter = ds.attrs.get("parameter")
        if parameter is not None:
            if parameter not in field_names():
                raise ValueError(
                    f"{path} is not a jaxwheel diagram: its parameter {parameter!r} "
                    "is no WheelsetParams field."
                )
            missing += [
                f"param_{n}"
                for n in field_names()
                if n != parameter and f"param_{n}" not in ds.attrs
            ]
        variables = list(_REQUIRED_VARIABLES)
        variables += ["direction"] + ([parameter] if parameter is not None else [])
        if "kind" in ds.variables:
            variables += list(_CLASSIFICATION_FIELDS)
        absent = [v for v in variables if v not in ds.variables]
        if missing or absent or ds.attrs.get("source") != "jaxwheel":
            what = []
            if ds.attrs.get("source") != "jaxwheel":
                what.append("the attribute source = 'jaxwheel'")
            if absent:
                what.append("the variable(s) " + ", ".join(absent))
            if missing:
                what.append("the attribute(s) " + ", ".join(missing))
            raise ValueError(
                f"{path} is not a jaxwheel diagram (BifurcationDiagram.save writes "
                f"one): it lacks {'; '.join(what)}."
            )
        base = {n: ds.attrs[f"param_{n}"] for n in field_names() if n != parameter}
        values = ds[parameter].values
        base[parameter] = float(values[0])
        return cls(
            values=jnp.asarray(values),
            points=jnp.asarray(ds["points"].values),
            num_points=jnp.asarray(ds["num_points"].values),
            final_states=jnp.asarray(ds["final_states"].values),
            result=jnp.asarray(ds["result"].values),
            final_times=jnp.asarray(ds["final_times"].values),
            x0=jnp.asarray(ds["x0"].values),
            base=WheelsetParams(**base),
            directions=tuple(str(d) for d in ds["direction"].values),
            parameter=parameter,
            transient=float(ds.attrs["transient"]),
            rtol=float(ds.attrs["rtol"]),
            atol=float(ds.attrs["atol"]),
            classification=_read_classification(ds),
            # files written before the field was stored: derived from x0
            mirror_partner=jnp.asarray(ds["mirror_partner"].values)
            if "mirror_partner" in ds.variables
            else None,
        )

    def kinds(self) -> list[list[str]]:
        """The classification in words, `[direction][value]` for the first initial
        state (e.g. `"symmetric period-1"`); empty if not classified.

        **Returns:** a list with one list of strings per direction (in the order of
        `directions`), one string per grid value: `"stationary"`, `"period-k"`,
        `"quasi-periodic"`, `"chaotic"`, `"undecided"` or `"failed"` (the run stopped
        at a limit or diverged), prefixed by `"symmetric"` or `"asymmetric"` where
        the symmetry is known; `[]` if the diagram was not classified.
        """
        if self.classification is None:
            return []
        c = jax.tree_util.tree_map(np.asarray, self.classification)
        return [
            [
                kind_in_words(c.kind[d, v, 0], c.period[d, v, 0], c.symmetry[d, v, 0])
                for v in range(self.values.shape[0])
            ]
            for d in range(len(self.directions))
        ]

    def segments(self, direction: int = 0) -> list[tuple[float, float, str]]:
        """Runs of grid values with one classification, `(first, last, words)`, for
        the first initial state of `directions[direction]`.

        **Arguments:**

        - `direction`: the index of the sweep direction in `directions` (an int, not
            its name: `diag.directions.index("down")`).

        **Returns:** a list of `(first, last, words)`: the first and last grid values
        (floats, rounded to the grid's precision: 56.25, not 56.24999999999999) of
        each run of consecutive values with the same words of
        [`jaxwheel.BifurcationDiagram.kinds`][], in increasing order; `[]` if the
        diagram was not classified.
        """
        kinds = self.kinds()
        if not kinds:
            return []
        values = np.asarray(self.values)
        values = np.round(values, _grid_rounding(values))
        out = []
        for v, words in enumerate(kinds[direction]):
            if out and out[-1][2] == words:
                out[-1] = (out[-1][0], float(values[v]), words)
            else:
                out.append((float(values[v]), float(values[v]), words))
        return out


_CLASSIFICATION_FIELDS = (
    "kind",
    "period",
    "num_clusters",
    "symmetry",
    "largest_exponent",
    "exponent_stderr",
    "curve_violations",
    "mirror_distance",
)


_COMPONENTS = ("y", "ydot", "psi", "psidot")
_STATE_UNITS = "y: m, ydot: m s-1, psi: rad, psidot: rad s-1"
_REQUIRED_ATTRS = ("parameter", "transient", "rtol", "atol")
_REQUIRED_VARIABLES = (
    "points",
    "num_points",
    "final_states",
    "result",
    "final_times",
    "x0",
    "component",
)
# UDUNITS strings of the WheelsetParams fields (their docstring gives the same)
_PARAM_UNITS = {
    "speed": "m s-1",
    "mass": "kg",
    "yaw_inertia": "kg m2",
    "half_gauge": "m",
    "creep_constant": "N",
    "spring_stiffness": "N m-1",
    "lateral_contact": "1",
    "longitudinal_contact": "1",
    "rolling_radius": "m",
    "conicity": "1",
    "adhesion_force": "N",
    "friction_velocity_scale": "s m-1",
    "static_friction": "N",
    "kinetic_friction": "N",
}


def _flags(codes: dict[str, int]) -> dict:
    """CF flag attributes of a code variable: its values and their meanings."""
    return {
        "flag_values": np.array(list(codes.values()), dtype=np.int32),
        "flag_meanings": " ".join(codes),
    }


def _variable_attrs(parameter: str) -> dict[str, dict]:
    """CF attributes (long_name, units, flags) of every variable and coordinate."""
    results = {n: int(item._value) for n, item in RESULTS._name_to_item.items()}
    state = {"units": _STATE_UNITS}
    return {
        "direction": {"long_name": "sweep direction (up, down or independent)"},
        parameter: {
            "long_name": f"swept parameter {parameter} (WheelsetParams field)",
            "units": _PARAM_UNITS[parameter],
        },
        "component": {"long_name": "state component y, ydot, psi, psidot"},
        "points": {
            "long_name": "Poincare section points on ydot = 0, y >= 0 from ydot > 0 "
            "(NaN past num_points)",
            **state,
        },
        "num_points": {"long_name": "number of valid section points", "units": "1"},
        "final_states": {"long_name": "state at the end of the run", **state},
        "result": {
            "long_name": "result code of the run (jaxwheel.RESULTS); successful also "
            "for a run with fewer points than asked (stationary)",
            **_flags(results),
        },
        "final_times": {
            "long_name": "simulated time at the end of the run",
            "units": "s",
        },
        "x0": {"long_name": "initial states (with their mirrors)", **state},
        "mirror_partner": {
            "long_name": "index along ic of the initial state that is this one's "
            "mirror image -x0 (-1: none)",
            "units": "1",
        },
        "kind": {
            "long_name": "attractor kind (jaxwheel.AttractorKind)",
            **_flags({k.name.lower(): k.value for k in AttractorKind}),
        },
        "period": {
            "long_name": "period of a periodic attractor in returns to the section "
            "(0 if not periodic)",
            "units": "1",
        },
        "num_clusters": {
            "long_name": "distinct section points within the cluster tolerance",
            "units": "1",
        },
        "symmetry": {
            "long_name": "mirror symmetry of the attractor (jaxwheel.Symmetry)",
            **_flags({k.name.lower(): k.value for k in Symmetry}),
        },
        "largest_exponent": {
            "long_name": "largest Lyapunov exponent (NaN: not computed)",
            "units": "s-1",
        },
        "exponent_stderr": {
            "long_name": "standard error of the largest Lyapunov exponent",
            "units": "s-1",
        },
        "curve_violations": {
            "long_name": "fraction of cyclic-order violations of the section map",
            "units": "1",
        },
        "mirror_distance": {
            "long_name": "distance of the mirror run's points relative to the "
            "symmetry threshold (<= 1: symmetric)",
            "units": "1",
        },
        "refined": {
            "long_name": "period decided by shooting on P^k from clustered points",
            **_flags({"from_the_points": 0, "by_shooting": 1}),
        },
        "multipliers_real": {
            "long_name": "real part of the Floquet multipliers of P^k of a period "
            "decided by shooting (NaN otherwise)",
            "units": "1",
        },
        "multipliers_imag": {
            "long_name": "imaginary part of the Floquet multipliers of P^k of a "
            "period decided by shooting (NaN otherwise)",
            "units": "1",
        },
    }


def _grid_rounding(values: np.ndarray) -> int:
    """Decimals that show every grid value as it was meant (56.25, not
    56.24999999999999 from a linspace): the fewest at which the grid's values stay
    distinct and within 1e-9 of the grid's spacing."""
    values = np.asarray(values, dtype=float)
    spacing = np.min(np.diff(values)) if values.size > 1 else abs(values[0])
    spacing = spacing if spacing > 0 else 1.0
    for decimals in range(16):
        rounded = np.round(values, decimals)
        if np.all(np.abs(rounded - values) <= 1e-9 * spacing):
            return decimals
    return 15


def _read_classification(ds) -> Classification | None:
    if "kind" not in ds:
        return None
    get = {name: jnp.asarray(ds[name].values) for name in _CLASSIFICATION_FIELDS}
    lam, sigma = get["largest_exponent"], get["exponent_stderr"]
    shape = get["kind"].shape
    if "multipliers_real" in ds:  # files from before the refinement lack them
        mu = ds["multipliers_real"].values + 1j * ds["multipliers_imag"].values
        refined = ds["refined"].values.astype(bool)
    else:
        mu = np.full(shape + (3,), np.nan, complex)
        refined = np.zeros(shape, bool)
    return Classification(
        **get,
        confidence=lam / sigma,
        num_points=jnp.asarray(ds["num_points"].values),
        multipliers=jnp.asarray(mu),
        refined=jnp.asarray(refined),
    )


class _Run(eqx.Module):
    # the floats are traced inside the chunk kernels (`traced_numbers`): a new
    # transient, time or tolerance reuses them
    transient: float
    samples: int = eqx.field(static=True)
    t_max: float
    rtol: float
    atol: float
    solver: EventDrivenSolver
    parameter: str = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    max_events: int = eqx.field(static=True)


def _with_value(base: WheelsetParams, parameter: str, values):
    leaves = {
        n: jnp.broadcast_to(getattr(base, n), values.shape) for n in field_names()
    }
    leaves[parameter] = values
    return WheelsetParams(**leaves)


def _section_run(base, parameter, values, x, run: _Run):
    # The integrator's own result code, not `poincare`'s: there a run that reaches
    # t_max with fewer points than asked is `max_time_reached`, but in a diagram the
    # window up to t_max *is* the sample, and a stuck orbit that returns no more is
    # an answer (stationary), not a failure.
    params = _with_value(base, parameter, values)
    batch, lanes = _run_section(
        params,
        x,
        transient=run.transient,
        n_points=run.samples,
        t_max=run.t_max,
        rtol=run.rtol,
        atol=run.atol,
        solver=run.solver,
        section=None,
        max_steps=run.max_steps,
        max_events=run.max_events,
        throw=False,
    )
    shape = lambda a: a.reshape(batch + a.shape[1:])  # noqa: E731
    return tuple(
        shape(a)
        for a in (
            lanes.section_points,
            lanes.section_count,
            lanes.x,
            lanes.result,
            lanes.t,
        )
    )


@eqx.filter_jit
def _sweep_chunk(base, values, x_start, partner, run: _Run):
    """`values`: (nsteps, nlanes) parameter of each lane at each step of the scan.
    `partner[i]`: the lane lane `i` mirrors (`i` itself if none): each step starts
    it from the mirror image of its partner's state, so it stays the partner's
    mirror orbit through the whole sweep."""
    mirrored = (partner != jnp.arange(partner.shape[0]))[:, None]

    def step(x, v):
        x = jnp.where(mirrored, -x[partner], x)
        out = _section_run(base, run.parameter, v, x, run)
        return out[2], out

    _, out = jax.lax.scan(step, x_start, values)
    return out


@eqx.filter_jit
def _independent_chunk(base, values, x_start, run: _Run):
    """`values`, `x_start`: (nlanes,), (nlanes, 4), all lanes at once."""
    return _section_run(base, run.parameter, values, x_start, run)


def _shard_lanes(*pairs):
    """Place each `(array, lane_axis)` with its lane axis split across all local
    devices (a 1-D mesh); the compiled loop then runs each device's lanes there."""
    devices = jax.local_devices()
    if len(devices) == 1:
        return tuple(a for a, _ in pairs)
    mesh = jax.sharding.Mesh(np.array(devices), ("lanes",))
    out = []
    for a, axis in pairs:
        spec = [None] * a.ndim
        spec[axis] = "lanes"
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(*spec))
        out.append(jax.device_put(a, sharding))
    return tuple(out)


def _pad_lanes(n):
    d = len(jax.local_devices())
    return -(-n // d) * d


def diagram(
    params: WheelsetParams,
    values: Float[Any, " nval"],
    *,
    where: Where = "speed",
    x0: Float[Any, "nic 4"] = ((0.01, 0.0, 0.0, 0.0),),
    mirror: bool = True,
    directions: tuple[str, ...] = ("up", "down"),
    transient: float = 20.0,
    samples: int = 40,
    t_max: float | None = None,
    rtol: float = 1e-7,
    atol: float = 1e-7,
    solver: EventDrivenSolver = EventDrivenSolver(),
    max_steps: int = 10_000_000,
    max_events: int = 10_000_000,
    chunk_size: int = 16,
    progress: bool = True,
    checkpoint: str | pathlib.Path | None = None,
    on_chunk: Callable[[int, int], None] | None = None,
    classify: bool = True,
    exponents: bool = False,
    exponent_time: float = 50.0,
) -> BifurcationDiagram:
    r"""Brute-force bifurcation diagram of the Poincare map over a parameter grid.

    At each grid value the Filippov system is integrated for `transient` seconds and
    then `samples` points of the paper's section $\{\dot y = 0, y\ge 0\}$ (from
    $\dot y > 0$) are recorded, as in Zhang, True & Dai (2018), Fig. 2.

    **Arguments:**

    - `params`: the other parameters.
    - `values`: the grid (sorted increasing here).
    - `where`: the swept field (any `WheelsetParams` field: speed, conicity,
        static_friction, ...), by name (`"conicity"`) or lens (`lambda p:
        p.conicity`); the result's `parameter` is its name.
    - `x0`: initial states, shape `(nic, 4)`; with `mirror` their mirrors $-x_0$ are
        added (the model is mirror-symmetric, so asymmetric attractors come in
        pairs). In a sweep each mirror run starts every grid value from the mirror
        image of its partner's state, so it *is* the partner's mirror orbit (both
        members of a pair are drawn, and the classification can tell a symmetric
        attractor from a pair; a mirror run continued from its own state would
        start at another phase and could land on the same member).
    - `directions`: any of `"up"`, `"down"` (continuation sweeps: each value starts
        from the last state of the previous one) and `"independent"` (every value
        from `x0`).
    - `transient`, `samples`, `t_max`: per grid value (default `t_max`:
        `transient + 10 + samples` seconds).
    - `rtol`, `atol`, `solver`: integration (the paper used ode45 at 1e-7).
    - `max_steps`, `max_events`: limits of each run (as in [`jaxwheel.simulate`][]);
        a run that hits one is a failed run (its `result` says which), classified
        `FAILED`, never stationary.
    - `chunk_size`: grid values per compiled call (progress granularity).
    - `checkpoint`: a directory; each finished chunk is saved there and a later call
        with the same arguments resumes from it.
    - `on_chunk`: called as `on_chunk(done, total)` after each chunk.
    - `classify`, `exponents`, `exponent_time`: classify every run and store it with
        the diagram ([`jaxwheel.classify_diagram`][]; with `exponents`, the largest
        Lyapunov exponent over `exponent_time` seconds is computed for the runs whose
        points are neither stationary nor periodic, to tell chaos from a torus;
        checkpointed too).

    **Returns:** a [`jaxwheel.BifurcationDiagram`][].

    **Example:**

    ```python
    import jax.numpy as jnp, jaxwheel as jw
    diag = jw.diagram(jw.WheelsetParams(), jnp.linspace(35.0, 65.0, 121))
    diag.save("diagram.nc")
    from jaxwheel.plot import plot_diagram
    plot_diagram(diag).savefig("diagram.png")
    ```
    """
    fields = lens_fields(params, where)
    if len(fields) != 1:
        raise ValueError(f"where must select one field to sweep, got {fields}.")
    (parameter,) = fields
    directions = tuple(directions)
    if not directions or any(d not in _DIRECTIONS for d in directions):
        raise ValueError(f"directions must be a subset of {_DIRECTIONS}.")
    if len(set(directions)) != len(directions):
        raise ValueError("directions must not repeat.")
    values = np.sort(np.asarray(values, dtype=float).ravel())
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError("values must be a non-empty finite grid.")
    WheelsetParams(**{parameter: values})  # validates the grid by field
    x0 = np.asarray(x0, dtype=float).reshape(-1, 4)
    if not np.all(np.isfinite(x0)):
        raise ValueError("x0 must be finite.")
    if mirror:
        x0 = np.concatenate([x0, -x0])
    partner_ic = _mirror_index(x0)
    if int(samples) != samples or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples}.")
    if not np.isfinite(transient) or transient < 0:
        raise ValueError(f"transient must be finite and >= 0, got {transient}.")
    if int(chunk_size) != chunk_size or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size}.")
    for name, limit in (("max_steps", max_steps), ("max_events", max_events)):
        if int(limit) != limit or limit < 1:
            raise ValueError(f"{name} must be a positive integer, got {limit}.")
    if t_max is None:
        t_max = transient + 10.0 + float(samples)
    run = _Run(
        float(transient),
        int(samples),
        float(t_max),
        float(rtol),
        float(atol),
        solver,
        parameter,
        int(max_steps),
        int(max_events),
    )
    base = params
    nval, nic = values.size, x0.shape[0]
    sweeps = [d for d in directions if d != "independent"]
    out = {}
    chunks = list(range(0, nval, chunk_size))
    spans = [np.arange(start, min(start + chunk_size, nval)) for start in chunks]
    layout = {}
    if sweeps:  # scan steps of the sweep (grid indices going up)
        layout["sweep"] = [(span, _NUM_OUTPUTS) for span in spans]
    if "independent" in directions:  # grid indices
        layout["independent"] = [(span, _NUM_OUTPUTS) for span in spans]
    store = _Checkpoint(
        checkpoint, _config(base, values, x0, directions, run, chunk_size), layout
    )
    total = len(chunks) * (bool(sweeps) + ("independent" in directions))
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=f"diagram over {parameter}", unit="chunk")
    done = 0

    def tick():
        nonlocal done
        done += 1
        if bar is not None:
            bar.update(1)
        if on_chunk is not None:
            on_chunk(done, total)

    if sweeps:
        # lanes: every direction x every initial state, one scan over the grid index
        order = {"up": values, "down": values[::-1]}
        grid = np.stack([order[d] for d in sweeps], axis=1)  # (nval, ndir)
        grid = np.repeat(grid, nic, axis=1)  # (nval, ndir*nic)
        nlanes = grid.shape[1]
        padded = _pad_lanes(nlanes)
        take = np.minimum(np.arange(padded), nlanes - 1)
        own = np.arange(nic)
        if mirror:  # each mirror run (after its partner in x0) follows the partner
            own = np.where((partner_ic >= 0) & (partner_ic < own), partner_ic, own)
        partner = np.concatenate([own + k * nic for k in range(len(sweeps))])
        partner = jnp.asarray(partner[take])  # lane indices are < nlanes <= padded
        x = np.tile(x0, (len(sweeps), 1))
        pieces = []
        for index, start in enumerate(chunks):
            stop = min(start + chunk_size, nval)
            saved = store.load("sweep", index)
            if saved is None:
                vals = grid[start:stop][:, take]
                if stop - start < chunk_size:  # same shape for every chunk
                    vals = np.concatenate(
                        [vals, np.repeat(vals[-1:], chunk_size - (stop - start), 0)]
                    )
                v_in, x_in = _shard_lanes(
                    (jnp.asarray(vals), 1), (jnp.asarray(x[take]), 0)
                )
                res = _sweep_chunk(base, v_in, x_in, partner, traced_numbers(run))
                res = [np.asarray(a)[: stop - start, :nlanes] for a in res]
                saved = store.save("sweep", index, res)
            pieces.append(saved)
            x = saved[2][-1]
            tick()
        cat = [np.concatenate([p[i] for p in pieces]) for i in range(_NUM_OUTPUTS)]
        for k, d in enumerate(sweeps):
            lanes = slice(k * nic, (k + 1) * nic)
            arrays = [a[:, lanes] for a in cat]
            if d == "down":
                arrays = [a[::-1] for a in arrays]
            out[d] = arrays

    if "independent" in directions:
        nlanes = nval * nic
        vals_all = np.repeat(values, nic)
        x_all = np.tile(x0, (nval, 1))
        lanes_per_chunk = chunk_size * nic
        padded = _pad_lanes(lanes_per_chunk)
        pieces = []
        for index, start in enumerate(chunks):
            stop = min(start + chunk_size, nval)
            saved = store.load("independent", index)
            if saved is None:
                idx = np.minimum(
                    np.arange(start * nic, start * nic + padded), nlanes - 1
                )
                v_in, x_in = _shard_lanes(
                    (jnp.asarray(vals_all[idx]), 0), (jnp.asarray(x_all[idx]), 0)
                )
                res = _independent_chunk(base, v_in, x_in, traced_numbers(run))
                count = (stop - start) * nic
                res = [
                    np.asarray(a)[:count].reshape((stop - start, nic) + a.shape[1:])
                    for a in res
                ]
                saved = store.save("independent", index, res)
            pieces.append(saved)
            tick()
        out["independent"] = [
            np.concatenate([p[i] for p in pieces]) for i in range(_NUM_OUTPUTS)
        ]
    if bar is not None:
        bar.close()

    stack = lambda i: jnp.asarray(np.stack([out[d][i] for d in directions]))  # noqa: E731
    diag = BifurcationDiagram(
        values=jnp.asarray(values),
        points=stack(0),
        num_points=stack(1),
        final_states=stack(2),
        result=stack(3),
        final_times=stack(4),
        x0=jnp.asarray(x0),
        base=base,
        directions=directions,
        parameter=parameter,
        transient=float(transient),
        rtol=float(rtol),
        atol=float(atol),
        mirror_partner=jnp.asarray(partner_ic),
    )
    if not classify:
        return diag
    return classify_diagram(
        diag,
        exponents=exponents,
        exponent_time=exponent_time,
        solver=solver,
        progress=progress,
        checkpoint=None
        if checkpoint is None
        else pathlib.Path(checkpoint) / "exponents",
    )


def _mirror_index(x0: np.ndarray) -> np.ndarray:
    """For each initial state the index of its mirror $-x_0$ among them (-1: none;
    a state at the origin is its own mirror, which says nothing): the
    `BifurcationDiagram.mirror_partner` of a diagram from `x0`."""
    out = np.full(x0.shape[0], -1)
    for i, xi in enumerate(x0):
        if not np.any(xi):
            continue
        for j, xj in enumerate(x0):
            if j != i and np.array_equal(xj, -xi):
                out[i] = j
                break
    return out


def classify_diagram(
    diag: BifurcationDiagram,
    *,
    exponents: bool = False,
    exponent_time: float = 50.0,
    interval: float = 0.5,
    amplitude_tol: float = 1e-6,
    zero_tol: float = 0.01,
    confidence: float = 3.0,
    solver: EventDrivenSolver = EventDrivenSolver(),
    chunk_size: int = 64,
    progress: bool = True,
    checkpoint: str | pathlib.Path | None = None,
    refine: bool = True,
) -> BifurcationDiagram:
    r"""Classify every run of a bifurcation diagram and store the result with it.

    Each run's section points are classified by [`jaxwheel.classify_points`][]
    (failed where its `result` is a failure, else stationary, period-$k$, an
    invariant closed curve, or undecided; cluster
    tolerance $10^4$ times the diagram's `rtol`; stationary below a $y$ amplitude of
    `amplitude_tol`), with the run from the mirror initial state $-x_0$ at the same
    value and direction as mirror points, so symmetric attractors are told from
    mirror pairs (the diagram's `mirror=True` provides them; without a mirror run the
    symmetry is `UNKNOWN`). With `refine`, an undecided run whose points form $k = 2^j$
    separate converging clusters is decided by shooting on $P^k$, as in
    [`jaxwheel.classify_attractor`][].

    With `exponents`, the runs that are neither stationary nor periodic get their
    largest Lyapunov exponent by the QR method ([`jaxwheel.lyapunov_spectrum`][],
    one exponent, `exponent_time` seconds from the run's final state, renormalised
    every `interval`), and are then called chaotic when
    $\lambda_1 >$ `zero_tol` + `confidence` $\sigma$, quasi-periodic when
    $|\lambda_1|$ is within that margin and the points lie on a closed curve. Those
    runs go in chunks of `chunk_size` lanes with a progress bar, each finished chunk
    saved in `checkpoint` if given.

    **Arguments:**

    - `diag`: a [`jaxwheel.BifurcationDiagram`][] (classified or not: the
        classification is recomputed).
    - `exponents`: compute the largest Lyapunov exponent of the runs that are
        neither stationary nor periodic (and finished normally), to tell chaos from a
        torus; without it those runs are quasi-periodic when their points lie on a
        closed curve, else undecided.
    - `exponent_time`: averaging time of each exponent [s], from the run's final
        state.
    - `interval`: renormalisation interval of the QR method [s].
    - `amplitude_tol`: stationary below this $y$ amplitude [m] of the section points.
    - `zero_tol`, `confidence`: chaotic when $\lambda_1 >$ `zero_tol` + `confidence`
        $\sigma$ (as in [`jaxwheel.classify_points`][]).
    - `solver`: of the exponents' integrations (at the diagram's `rtol`, `atol`).
    - `chunk_size`: lanes per compiled call of the exponents.
    - `progress`: show a progress bar over the chunks of exponents.
    - `checkpoint`: a directory where each finished chunk of exponents is saved; a
        later call with the same runs and options resumes from it.
    - `refine`: decide undecided runs whose points cluster by shooting.

    **Returns:** the diagram with its `classification` field set.

    **Example:**

    ```python
    diag = jw.diagram(jw.WheelsetParams(), jnp.linspace(55.0, 58.0, 13),
                      exponents=True)
    for first, last, words in diag.segments():
        print(f"{first:.2f}-{last:.2f} m/s: {words}")
    ```
    """
    points = np.asarray(diag.points)
    failed = ~np.asarray(successful_or_stationary(diag))
    index = np.asarray(diag.mirror_partner)
    mirror = points[:, :, np.maximum(index, 0)]
    # a failed mirror run says nothing about the symmetry: as if there were none
    has_mirror = (index >= 0)[None, None, :] & ~failed[:, :, np.maximum(index, 0)]
    mirror = np.where(has_mirror[..., None, None], mirror, np.nan)
    options = wheelset_thresholds(
        diag.rtol, diag.atol, amplitude_tol, zero_tol, confidence
    )
    options["failed"] = failed
    first = classify_points(points, mirror_points=mirror, **options)
    shot = None
    if refine:
        grid = np.asarray(diag.values)
        params_of = lambda i: diag.base.replace(  # noqa: E731
            **{diag.parameter: float(grid[i[1]])}
        )
        first, shot = refine_undecided(first, points, params_of, rtol=diag.rtol)
    if not exponents:
        return dataclasses.replace(diag, classification=first)
    kind = np.asarray(first.kind)
    wanted = (kind == AttractorKind.QUASIPERIODIC) | (kind == AttractorKind.UNDECIDED)
    lanes = np.argwhere(wanted)  # (n, 3): direction, value, ic
    lam = np.full(kind.shape, np.nan)
    sigma = np.full(kind.shape, np.nan)
    if len(lanes):
        values = np.asarray(diag.values)[lanes[:, 1]]
        states = np.asarray(diag.final_states)[tuple(lanes.T)]
        starts = list(range(0, len(lanes), chunk_size))
        store = _Checkpoint(
            checkpoint,
            {
                "chunk_size": int(chunk_size),
                "parameter": diag.parameter,
                "values": values.tolist(),
                "states": states.tolist(),
                "lanes": lanes.tolist(),
                "time": float(exponent_time),
                "interval": float(interval),
                "rtol": diag.rtol,
                "atol": diag.atol,
                "solver": repr(solver),
                "params": _params_config(diag.base),
            },
            {
                "lanes": [
                    (np.arange(start, min(start + chunk_size, len(lanes))), 2)
                    for start in starts
                ]
            },
        )
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(starts), desc="largest exponents", unit="chunk")
        pieces = []
        for i, start in enumerate(starts):
            saved = store.load("lanes", i)
            if saved is None:
                # the same shape for every chunk; a power of two when all fit in one
                width = min(chunk_size, 1 << (len(lanes) - 1).bit_length())
                take = np.minimum(np.arange(start, start + width), len(lanes) - 1)
                spec = lyapunov_spectrum(
                    _with_value(diag.base, diag.parameter, jnp.asarray(values[take])),
                    jnp.asarray(states[take]),
                    time=float(exponent_time),
                    interval=float(interval),
                    num_exponents=1,
                    rtol=diag.rtol,
                    atol=diag.atol,
                    solver=solver,
                    throw=False,
                )
                count = min(chunk_size, len(lanes) - start)
                saved = store.save(
                    "lanes",
                    i,
                    [
                        np.asarray(spec.exponents[:count, 0]),
                        np.asarray(spec.stderr[:count, 0]),
                    ],
                )
            pieces.append(saved)
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
        lam[tuple(lanes.T)] = np.concatenate([p[0] for p in pieces])
        sigma[tuple(lanes.T)] = np.concatenate([p[1] for p in pieces])
    second = classify_points(
        points,
        mirror_points=mirror,
        largest_exponent=lam,
        exponent_stderr=sigma,
        **options,
    )
    if shot is not None:
        second = apply_shooting(second, shot)
    return dataclasses.replace(diag, classification=second)


def _config(base, values, x0, directions, run: _Run, chunk_size: int) -> dict:
    return {
        "values": np.asarray(values).tolist(),
        "x0": np.asarray(x0).tolist(),
        "directions": list(directions),
        "parameter": run.parameter,
        "transient": run.transient,
        "samples": run.samples,
        "t_max": run.t_max,
        "rtol": run.rtol,
        "atol": run.atol,
        "max_steps": run.max_steps,
        "max_events": run.max_events,
        "chunk_size": int(chunk_size),
        "solver": repr(run.solver),
        "mirror_runs": "restart from the partner's mirror image",
        "params": _params_config(base),
    }


def _params_config(base: WheelsetParams) -> dict:
    """The parameters as JSON, for a checkpoint's configuration."""
    return {n: np.asarray(getattr(base, n)).tolist() for n in field_names()}


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """The configuration fields that differ, `params.speed` for a parameter."""
    out = []
    for key in sorted(set(old) | set(new)):
        name = f"{prefix}{key}"
        if key not in old:
            out.append(f"{name} (not in the checkpoint)")
        elif key not in new:
            out.append(f"{name} (only in the checkpoint)")
        elif isinstance(old[key], dict) and isinstance(new[key], dict):
            out.extend(_differences(old[key], new[key], f"{name}."))
        elif old[key] != new[key]:
            out.append(name)
    return out


# Whatever reading a damaged .npz raises: a truncated zip, a short member, a bad
# header, a missing member.
_UNREADABLE = (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile, zlib.error)


class _Checkpoint:
    """Finished chunks on disk, tied to the run's full configuration.

    `config.json` holds the configuration; each chunk file holds its arrays with the
    configuration's hash and the indices it covers (grid values, or scan steps of a
    sweep), so a chunk is only ever used by the run and the slot it was written for.
    `layout[kind]` lists, per chunk, its indices and how many arrays it holds. Every
    chunk already on disk is checked when the store opens, before any work: one from
    another run, or in another chunk's place, is refused; a damaged one is named in
    a warning and recomputed.
    """

    def __init__(self, directory, config, layout):
        self.directory = None if directory is None else pathlib.Path(directory)
        self.layout = layout
        self.chunks = {}
        if self.directory is None:
            return
        self.directory.mkdir(parents=True, exist_ok=True)
        meta = self.directory / "config.json"
        text = json.dumps(config, sort_keys=True)
        self.hash = hashlib.sha256(text.encode()).hexdigest()
        if meta.exists():
            self._check_config(meta, config, text)
        else:
            _write_atomic(meta, text)
        for kind, chunks in layout.items():
            for index, (indices, count) in enumerate(chunks):
                arrays = self._verify(kind, index, indices, count)
                if arrays is not None:
                    self.chunks[kind, index] = arrays
            for path in sorted(self.directory.glob(f"{kind}_[0-9]*[0-9].npz")):
                if int(path.stem.rsplit("_", 1)[1]) >= len(chunks):
                    self._verify_stray(path)

    def _check_config(self, meta, config, text):
        stored = meta.read_text()
        if stored == text:
            return
        try:
            old = json.loads(stored)
        except ValueError as e:
            raise ValueError(
                f"checkpoint {self.directory}: {meta.name} is not readable ({e}); "
                "delete the directory or use another one."
            ) from None
        fields = ", ".join(_differences(old, config)) if isinstance(old, dict) else ""
        raise ValueError(
            f"checkpoint {self.directory} belongs to a different diagram: "
            f"{fields or 'its configuration'} differ(s) from this call; use another "
            "directory (or the same arguments)."
        )

    def _read(self, path):
        """The chunk's arrays and its record, or the reason it cannot be read."""
        try:
            # our own handle: np.load leaves it open when the zip is damaged
            with open(path, "rb") as handle, np.load(handle) as f:
                record = {k: f[k] for k in ("config_hash", "indices", "num_arrays")}
                arrays = [f[f"a{i}"] for i in range(int(record["num_arrays"]))]
        except _UNREADABLE as e:
            return None, None, f"{type(e).__name__}: {e}"
        return arrays, record, None

    def _verify(self, kind, index, indices, count):
        path = self._path(kind, index)
        if not path.exists():
            return None
        arrays, record, reason = self._read(path)
        if reason is None:
            if str(record["config_hash"]) != self.hash:
                raise ValueError(
                    f"checkpoint chunk {path} was written by another run (its "
                    "configuration hash differs from config.json's); remove it or "
                    "use another directory."
                )
            held = np.asarray(record["indices"])
            if held.shape != indices.shape or np.any(held != indices):
                raise ValueError(
                    f"checkpoint chunk {path} holds indices {_span(held)}, not the "
                    f"{_span(indices)} of chunk {index} (moved or renamed?); remove "
                    "it or use another directory."
                )
            if len(arrays) != count or any(len(a) != len(indices) for a in arrays):
                reason = "its arrays do not have the chunk's length"
        if reason is not None:
            warn_user(f"checkpoint chunk {path} is damaged ({reason}); recomputing it.")
            return None
        return arrays

    def _verify_stray(self, path):
        _, record, reason = self._read(path)
        if reason is None and str(record["config_hash"]) != self.hash:
            raise ValueError(
                f"checkpoint chunk {path} was written by another run (its "
                "configuration hash differs from config.json's); remove it or use "
                "another directory."
            )

    def _path(self, kind, index):
        return self.directory / f"{kind}_{index:05d}.npz"

    def load(self, kind, index):
        return self.chunks.get((kind, index))

    def save(self, kind, index, arrays):
        if self.directory is not None:
            path = self._path(kind, index)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(
                tmp,
                **{f"a{i}": a for i, a in enumerate(arrays)},
                config_hash=np.str_(self.hash),
                indices=self.layout[kind][index][0],
                num_arrays=len(arrays),
            )
            tmp.replace(path)  # atomic: an interrupted write leaves no chunk
        return arrays


def _span(indices) -> str:
    indices = np.asarray(indices)
    if indices.size == 0:
        return "[]"
    return f"{int(indices[0])}..{int(indices[-1])}"


def _write_atomic(path: pathlib.Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def successful_or_stationary(diag: BifurcationDiagram) -> Array:
    """Mask of runs that finished normally (all samples, or stationary before
    `t_max`), as opposed to failures (step or event limits, non-finite states).
    `max_time_reached` counts as normal: diagrams written before the diagram kept
    the integrator's own code marked every stuck run so."""
    code = np.asarray(diag.result)
    return (code == 0) | (code == RESULTS.max_time_reached._value)
