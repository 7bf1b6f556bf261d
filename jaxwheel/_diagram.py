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
import json
import pathlib
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._classify import (
    AttractorKind,
    Classification,
    classify_points,
    Symmetry,
    wheelset_thresholds,
)
from ._custom_types import Array, Float, Int
from ._integrate import EventDrivenSolver
from ._lyapunov import lyapunov_spectrum
from ._params import field_names, WheelsetParams
from ._poincare import poincare
from ._repr import pretty_repr
from ._solution import RESULTS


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
    - `result`: `(ndir, nval, nic)` [`jaxwheel.RESULTS`][] codes
        (`max_time_reached` where fewer than `nsample` points came: a stationary or
        very slow orbit).
    - `final_times`: `(ndir, nval, nic)` the simulated time of each run.
    - `x0`: `(nic, 4)` the initial states.
    - `directions`, `parameter`, `transient`, `rtol`, `atol`, `base`: how it was
        made (`parameter` names the swept `WheelsetParams` field; `base` holds the
        other parameters).
    - `classification`: a [`jaxwheel.Classification`][] with batch shape
        `(ndir, nval, nic)`, or `None` if the diagram was not classified (see
        [`jaxwheel.classify_diagram`][]).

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

    def to_xarray(self):
        """The diagram as an `xarray.Dataset` (dims direction, the swept parameter,
        ic, sample, component), with the parameters and tolerances as attributes.

        **Returns:** an `xarray.Dataset` with the data variables `points`,
        `num_points`, `final_states`, `result`, `final_times`, `x0` and, when
        classified, the [`jaxwheel.Classification`][] fields `kind`, `period`,
        `num_clusters`, `symmetry`, `largest_exponent`, `exponent_stderr`,
        `curve_violations`, `mirror_distance` (codes explained in the attributes
        `kind_codes`, `symmetry_codes`). The value dimension is named after the
        swept parameter (e.g. `speed`) and is a coordinate, as are `direction` and
        `component` (`y`, `ydot`, `psi`, `psidot`); the attributes hold `parameter`,
        `transient`, `rtol`, `atol` and every other parameter as `param_<name>`.
        """
        import xarray as xr

        attrs = {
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
        }
        if self.classification is not None:
            for name in _CLASSIFICATION_FIELDS:
                data[name] = (dims, np.asarray(getattr(self.classification, name)))
            attrs["kind_codes"] = ", ".join(
                f"{k.value} {k.name.lower()}" for k in AttractorKind
            )
            attrs["symmetry_codes"] = ", ".join(
                f"{k.value} {k.name.lower()}" for k in Symmetry
            )
        return xr.Dataset(
            data_vars=data,
            coords={
                "direction": list(self.directions),
                self.parameter: np.asarray(self.values),
                "component": ["y", "ydot", "psi", "psidot"],
            },
            attrs=attrs,
        )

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
        """
        import xarray as xr

        with xr.open_dataset(path) as ds:
            ds = ds.load()
        parameter = ds.attrs["parameter"]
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
        )

    def kinds(self) -> list[list[str]]:
        """The classification in words, `[direction][value]` for the first initial
        state (e.g. `"symmetric period-1"`); empty if not classified.

        **Returns:** a list with one list of strings per direction (in the order of
        `directions`), one string per grid value: `"stationary"`, `"period-k"`,
        `"quasi-periodic"`, `"chaotic"` or `"undecided"`, prefixed by `"symmetric"`
        or `"asymmetric"` where the symmetry is known; `[]` if the diagram was not
        classified.
        """
        if self.classification is None:
            return []
        c = jax.tree_util.tree_map(np.asarray, self.classification)
        return [
            [_in_words(c, d, v) for v in range(self.values.shape[0])]
            for d in range(len(self.directions))
        ]

    def segments(self, direction: int = 0) -> list[tuple[float, float, str]]:
        """Runs of grid values with one classification, `(first, last, words)`, for
        the first initial state of `directions[direction]`.

        **Arguments:**

        - `direction`: the index of the sweep direction in `directions` (an int, not
            its name: `diag.directions.index("down")`).

        **Returns:** a list of `(first, last, words)`: the first and last grid values
        (floats) of each run of consecutive values with the same words of
        [`jaxwheel.BifurcationDiagram.kinds`][], in increasing order; `[]` if the
        diagram was not classified.
        """
        kinds = self.kinds()
        if not kinds:
            return []
        values = np.asarray(self.values)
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


def _in_words(c: Classification, d: int, v: int) -> str:
    kind = AttractorKind(int(c.kind[d, v, 0]))
    text = {
        AttractorKind.STATIONARY: "stationary",
        AttractorKind.PERIODIC: f"period-{int(c.period[d, v, 0])}",
        AttractorKind.QUASIPERIODIC: "quasi-periodic",
        AttractorKind.CHAOTIC: "chaotic",
        AttractorKind.UNDECIDED: "undecided",
    }[kind]
    symmetry = Symmetry(int(c.symmetry[d, v, 0]))
    if symmetry != Symmetry.UNKNOWN and kind != AttractorKind.UNDECIDED:
        text = f"{symmetry.name.lower()} {text}"
    return text


def _read_classification(ds) -> Classification | None:
    if "kind" not in ds:
        return None
    get = {name: jnp.asarray(ds[name].values) for name in _CLASSIFICATION_FIELDS}
    lam, sigma = get["largest_exponent"], get["exponent_stderr"]
    return Classification(
        **get,
        confidence=lam / sigma,
        num_points=jnp.asarray(ds["num_points"].values),
    )


@dataclasses.dataclass(frozen=True)
class _Run:
    transient: float
    samples: int
    t_max: float
    rtol: float
    atol: float
    solver: EventDrivenSolver
    parameter: str


def _with_value(base: WheelsetParams, parameter: str, values):
    leaves = {
        n: jnp.broadcast_to(getattr(base, n), values.shape) for n in field_names()
    }
    leaves[parameter] = values
    return WheelsetParams(**leaves)


def _section_run(base, parameter, values, x, run: _Run):
    params = _with_value(base, parameter, values)
    sec = poincare(
        params,
        x,
        transient=run.transient,
        n_points=run.samples,
        t_max=run.t_max,
        rtol=run.rtol,
        atol=run.atol,
        solver=run.solver,
        throw=False,
    )
    return sec.points, sec.num_points, sec.x_final, sec.result._value, sec.t_final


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
    parameter: str = "speed",
    x0: Float[Any, "nic 4"] = ((0.01, 0.0, 0.0, 0.0),),
    mirror: bool = True,
    directions: tuple[str, ...] = ("up", "down"),
    transient: float = 20.0,
    samples: int = 40,
    t_max: float | None = None,
    rtol: float = 1e-7,
    atol: float = 1e-7,
    solver: EventDrivenSolver = EventDrivenSolver(),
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

    - `params`: the other parameters; `parameter` names the swept field (any
        `WheelsetParams` field: speed, conicity, static_friction, ...).
    - `values`: the grid (sorted increasing here).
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
    if parameter not in field_names():
        raise ValueError(
            f"parameter must be a WheelsetParams field, got {parameter!r}."
        )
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
    if int(samples) != samples or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples}.")
    if not np.isfinite(transient) or transient < 0:
        raise ValueError(f"transient must be finite and >= 0, got {transient}.")
    if int(chunk_size) != chunk_size or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size}.")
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
    )
    base = params
    nval, nic = values.size, x0.shape[0]
    store = _Checkpoint(checkpoint, _config(base, values, x0, directions, run))

    sweeps = [d for d in directions if d != "independent"]
    out = {}
    chunks = list(range(0, nval, chunk_size))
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
        if mirror:  # the second half of x0 mirrors the first
            own[nic // 2 :] -= nic // 2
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
                res = _sweep_chunk(base, v_in, x_in, partner, run)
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
                res = _independent_chunk(base, v_in, x_in, run)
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
    a state at the origin is its own mirror, which says nothing)."""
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
) -> BifurcationDiagram:
    r"""Classify every run of a bifurcation diagram and store the result with it.

    Each run's section points are classified by [`jaxwheel.classify_points`][]
    (stationary, period-$k$, an invariant closed curve, or undecided; cluster
    tolerance $10^4$ times the diagram's `rtol`; stationary below a $y$ amplitude of
    `amplitude_tol`), with the run from the mirror initial state $-x_0$ at the same
    value and direction as mirror points, so symmetric attractors are told from
    mirror pairs (the diagram's `mirror=True` provides them; without a mirror run the
    symmetry is `UNKNOWN`).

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
    index = _mirror_index(np.asarray(diag.x0))
    mirror = points[:, :, np.maximum(index, 0)]
    mirror = np.where((index >= 0)[None, None, :, None, None], mirror, np.nan)
    options = wheelset_thresholds(
        diag.rtol, diag.atol, amplitude_tol, zero_tol, confidence
    )
    first = classify_points(points, mirror_points=mirror, **options)
    if not exponents:
        return dataclasses.replace(diag, classification=first)
    kind = np.asarray(first.kind)
    wanted = (kind != AttractorKind.STATIONARY) & (kind != AttractorKind.PERIODIC)
    wanted &= np.asarray(diag.result) == 0
    lanes = np.argwhere(wanted)  # (n, 3): direction, value, ic
    lam = np.full(kind.shape, np.nan)
    sigma = np.full(kind.shape, np.nan)
    if len(lanes):
        values = np.asarray(diag.values)[lanes[:, 1]]
        states = np.asarray(diag.final_states)[tuple(lanes.T)]
        store = _Checkpoint(
            checkpoint,
            {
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
        )
        starts = list(range(0, len(lanes), chunk_size))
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
    return dataclasses.replace(diag, classification=second)


def _config(base, values, x0, directions, run: _Run) -> dict:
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
        "solver": repr(run.solver),
        "mirror_runs": "restart from the partner's mirror image",
        "params": _params_config(base),
    }


def _params_config(base: WheelsetParams) -> dict:
    """The parameters as JSON, for a checkpoint's configuration."""
    return {n: np.asarray(getattr(base, n)).tolist() for n in field_names()}


class _Checkpoint:
    """Finished chunks on disk, keyed by the run's full configuration."""

    def __init__(self, directory, config):
        self.directory = None if directory is None else pathlib.Path(directory)
        if self.directory is None:
            return
        self.directory.mkdir(parents=True, exist_ok=True)
        meta = self.directory / "config.json"
        text = json.dumps(config, sort_keys=True)
        if meta.exists():
            if meta.read_text() != text:
                raise ValueError(
                    f"checkpoint {self.directory} belongs to a different diagram "
                    "(other grid, initial states, tolerances or parameters); use "
                    "another directory."
                )
        else:
            meta.write_text(text)

    def _path(self, kind, index):
        return self.directory / f"{kind}_{index:05d}.npz"

    def load(self, kind, index):
        if self.directory is None or not self._path(kind, index).exists():
            return None
        with np.load(self._path(kind, index)) as f:
            return [f[f"a{i}"] for i in range(len(f.files))]

    def save(self, kind, index, arrays):
        if self.directory is not None:
            path = self._path(kind, index)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, **{f"a{i}": a for i, a in enumerate(arrays)})
            tmp.replace(path)  # atomic: an interrupted write leaves no chunk
        return arrays


def successful_or_stationary(diag: BifurcationDiagram) -> Array:
    """Mask of runs that finished normally (all samples, or stationary before
    `t_max`), as opposed to failures (step or event limits, non-finite states)."""
    code = np.asarray(diag.result)
    return (code == 0) | (code == RESULTS.max_time_reached._value)
