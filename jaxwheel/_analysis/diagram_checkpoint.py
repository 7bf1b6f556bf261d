"""The checkpoint of a long sweep: the run's settings (`_Run`), the configuration a
checkpoint directory records (and compares on resume, naming what differs), and
`_Checkpoint`, which writes each finished chunk of `jaxwheel.diagram` or
`jaxwheel.classify_diagram` atomically and verifies it when read back."""

import hashlib
import json
import pathlib
import zipfile
import zlib

import equinox as eqx
import jax.tree_util as jtu
import numpy as np

from .._engine.solver import EventDrivenSolver
from .._misc.files import write_atomic
from .._misc.user_warning import warn_user
from .._wheelset.params import field_names, WheelsetParams


class _Run(eqx.Module):
    # the floats are traced inside the chunk kernels (`traced_numbers`): a new
    # transient, time or tolerance reuses them
    transient: float
    samples: int = eqx.field(static=True)
    t_max: float
    rtol: float
    atol: float
    solver: EventDrivenSolver
    # a WheelsetParams field, or the dotted path of a general system's leaf
    parameter: str = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    max_events: int = eqx.field(static=True)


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


def _params_config(base) -> dict:
    """The parameters as JSON, for a checkpoint's configuration: a
    `WheelsetParams`' fields, or a general system's type and array leaves by path
    (a leaf of more than 16 values by its SHA-256, as a track's samples)."""
    if isinstance(base, WheelsetParams):
        return {n: np.asarray(getattr(base, n)).tolist() for n in field_names()}
    leaves, static = eqx.partition(base, eqx.is_array_like)
    out = {"system": type(base).__qualname__, "static": repr(static)}
    for path, leaf in jtu.tree_flatten_with_path(leaves)[0]:
        a = np.asarray(leaf)
        out[jtu.keystr(path)] = (
            a.tolist() if a.size <= 16 else hashlib.sha256(a.tobytes()).hexdigest()
        )
    return out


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


def check_config(directory, meta, config: dict, text: str, what: str) -> None:
    """Refuse a checkpoint `directory` whose `meta` file (`config.json`) holds another
    configuration than `text` (`config` as JSON), naming the fields that differ;
    `what` names the run ("diagram", "front")."""
    stored = meta.read_text()
    if stored == text:
        return
    try:
        old = json.loads(stored)
    except ValueError as e:
        raise ValueError(
            f"checkpoint {directory}: {meta.name} is not readable ({e}); "
            "delete the directory or use another one."
        ) from None
    fields = ", ".join(_differences(old, config)) if isinstance(old, dict) else ""
    raise ValueError(
        f"checkpoint {directory} belongs to a different {what}: "
        f"{fields or 'its configuration'} differ(s) from this call; use another "
        "directory (or the same arguments)."
    )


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
            check_config(self.directory, meta, config, text, "diagram")
        else:
            write_atomic(meta, lambda tmp: pathlib.Path(tmp).write_text(text))
        for kind, chunks in layout.items():
            for index, (indices, count) in enumerate(chunks):
                arrays = self._verify(kind, index, indices, count)
                if arrays is not None:
                    self.chunks[kind, index] = arrays
            for path in sorted(self.directory.glob(f"{kind}_[0-9]*[0-9].npz")):
                if int(path.stem.rsplit("_", 1)[1]) >= len(chunks):
                    self._verify_stray(path)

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
            # atomic: an interrupted write leaves no chunk
            write_atomic(
                self._path(kind, index),
                lambda tmp: np.savez(
                    tmp,
                    **{f"a{i}": a for i, a in enumerate(arrays)},
                    config_hash=np.str_(self.hash),
                    indices=self.layout[kind][index][0],
                    num_arrays=len(arrays),
                ),
            )
        return arrays


def _span(indices) -> str:
    indices = np.asarray(indices)
    if indices.size == 0:
        return "[]"
    return f"{int(indices[0])}..{int(indices[-1])}"
