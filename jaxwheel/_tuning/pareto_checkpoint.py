"""The checkpoint of `jaxwheel.pareto_front`: each finished target's `TuneResult`,
written when its solve ends and read back by a later call with the same arguments,
which then goes on from the first target not finished (a front of the vehicle takes
hours: an interrupted run keeps its finished solves)."""

import dataclasses
import hashlib
import json
import pathlib
import pickle

import equinox as eqx
import jax
import numpy as np

from .._analysis.diagram_checkpoint import check_config
from .._misc.files import write_atomic
from .._misc.user_warning import warn_user
from .tune_types import TuneResult


# Whatever reading a damaged pickle raises (ImportError: one written by a jaxwheel
# whose classes have moved).
_UNREADABLE = (
    OSError,
    EOFError,
    pickle.UnpicklingError,
    AttributeError,
    ValueError,
    ImportError,
)


class _FrontCheckpoint:
    """Finished solves on disk, tied to the front's configuration.

    `config.json` holds everything a solve depends on except the targets; each
    `point_KKKKK.pkl` holds one solve's result with the configuration's hash and its
    target, so it is only ever used for the same solve of the same front. A point
    written for another target at its place is refused (the chain from there
    differs); a damaged one is named in a warning and solved again.
    """

    def __init__(self, directory, config: dict):
        self.directory = None if directory is None else pathlib.Path(directory)
        if self.directory is None:
            return
        self.directory.mkdir(parents=True, exist_ok=True)
        text = json.dumps(config, sort_keys=True)
        self.hash = hashlib.sha256(text.encode()).hexdigest()
        meta = self.directory / "config.json"
        if not meta.exists():
            write_atomic(meta, lambda tmp: pathlib.Path(tmp).write_text(text))
            return
        check_config(self.directory, meta, config, text, "front")

    def _path(self, index: int) -> pathlib.Path:
        return self.directory / f"point_{index:05d}.pkl"

    def load(self, index: int, target: float) -> TuneResult | None:
        """The finished solve `index` for `target`, or None."""
        if self.directory is None or not self._path(index).exists():
            return None
        path = self._path(index)
        try:
            with open(path, "rb") as f:
                record = pickle.load(f)
            held, result = record["config_hash"], record["result"]
            held_target = float(record["target"])
            if not isinstance(result, TuneResult):
                raise ValueError("it holds no TuneResult")
        except (*_UNREADABLE, KeyError, TypeError) as e:
            warn_user(f"checkpoint point {path} is damaged ({e}); solving it again.")
            return None
        if held != self.hash:
            raise ValueError(
                f"checkpoint point {path} was written by another front (its "
                "configuration hash differs from config.json's); remove it or use "
                "another directory."
            )
        if held_target != target:
            raise ValueError(
                f"checkpoint point {path} was solved for target {held_target}, not "
                f"{target}: the targets differ from the checkpoint's (the solves "
                "chain, so a changed target changes every later one); use another "
                "directory or the checkpoint's targets."
            )
        return jax.tree.map(jax.numpy.asarray, result)

    def save(self, index: int, target: float, result: TuneResult) -> None:
        if self.directory is None:
            return
        record = {
            "config_hash": self.hash,
            "target": float(target),
            "result": jax.tree.map(np.asarray, result),
        }
        data = pickle.dumps(record)
        write_atomic(self._path(index), lambda tmp: pathlib.Path(tmp).write_bytes(data))


def _describe(x):
    """`x` as JSON, every field of a module (static ones too) by name: arrays of
    more than 16 values by their SHA-256 (a track's samples), a function by its
    qualified name (never an address, which changes from run to run)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        fields = {f.name: _describe(getattr(x, f.name)) for f in dataclasses.fields(x)}
        return {"type": type(x).__qualname__, **fields}
    if isinstance(x, str | None):
        return x
    if isinstance(x, dict):
        return {str(k): _describe(v) for k, v in x.items()}
    if isinstance(x, tuple | list):
        return [_describe(v) for v in x]
    if eqx.is_array_like(x):
        a = np.asarray(x)
        if a.size > 16:
            return (
                f"{a.dtype}{list(a.shape)} sha256:"
                + hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()
            )
        return a.tolist() if np.isrealobj(a) else [a.real.tolist(), a.imag.tolist()]
    if callable(x):
        return f"{getattr(x, '__module__', '')}.{getattr(x, '__qualname__', '')}"
    return type(x).__qualname__


def front_config(objective, constraint, params, where, **settings) -> dict:
    """What a front's solves depend on, as JSON (without the targets): the
    objectives, the start, the free parameters' names `where` and the solves'
    `settings` (bounds, tolerances, ...)."""
    return {
        "objective": _describe(objective),
        "constraint": _describe(constraint),
        "params": _describe(params),
        "where": list(where),
        **_describe(settings),
    }
