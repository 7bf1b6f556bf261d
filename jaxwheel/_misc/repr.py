"""Printable parameters and results: `repr` with numbers, not only shapes.

Equinox prints every array leaf as its shape and dtype (`speed=f64[]`), which suits a
network's weights but hides a result's values. Here a concrete leaf prints its values
(a batch of them summarised), an integer field that holds an enumeration's codes prints
their names, and a traced leaf (under `jit`, `vmap`, `grad`) prints as its shape and
dtype, so printing inside a transformation never raises.

One decorator, [`pretty_repr`][], wires this into each public Module: `__repr__` (the
REPL, `print`), `_repr_pretty_` (IPython and notebooks) and `__pdoc__` (so
`eqx.tree_pprint` of a larger tree uses it too).
"""

import dataclasses
import enum
from collections.abc import Callable, Mapping
from typing import Any

import equinox as eqx
import jax
import numpy as np
import wadler_lindig as wl


# Arrays with at most this many elements print every value; larger ones print their
# shape with edge values (1-D) or a range (n-D).
_FULL = 16
_EDGE = 3
# Batched results describe each entry in words up to this batch size.
_DESCRIBE_MAX = 8
_WIDTH = 88
_INDENT = 2
# Floats with magnitude in [_SMALL, _LARGE) print positionally, others in exponent form.
_SMALL, _LARGE = 1e-4, 1e5
_DIGITS = 8


def _float(v: float) -> str:
    if np.isnan(v):
        return "nan"
    if np.isinf(v):
        return "inf" if v > 0 else "-inf"
    if v == 0.0:
        return "0.0"
    if _SMALL <= abs(v) < _LARGE:
        text = f"{v:.{_DIGITS}g}"
        return text if ("." in text or "e" in text) else text + ".0"
    mantissa, exponent = f"{v:.{_DIGITS - 1}e}".split("e")
    mantissa = mantissa.rstrip("0").rstrip(".")
    return f"{mantissa}e{exponent}"


def _scalar(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (complex, np.complexfloating)):
        re, im = float(np.real(v)), float(np.imag(v))
        sign = "-" if (im < 0 or (im == 0 and np.signbit(im))) else "+"
        return f"{_float(re)}{sign}{_float(abs(im))}j"
    if isinstance(v, (float, np.floating)):
        return _float(float(v))
    return str(int(v))


def _nested(a: np.ndarray, fmt: Callable[[Any], str]) -> wl.AbstractDoc:
    """Every value, as nested lists that break across lines when too wide."""
    if a.ndim == 0:
        return wl.TextDoc(fmt(a[()]))
    return wl.bracketed(
        begin=wl.TextDoc("["),
        docs=[_nested(row, fmt) for row in a],
        sep=wl.comma,
        end=wl.TextDoc("]"),
        indent=_INDENT,
    ).group()


def _dtype(a) -> str:
    name = np.dtype(a.dtype).name
    return wl.array_summary((), name, None).text.removesuffix("[]")


def _concrete(x) -> np.ndarray | None:
    """`x` as numpy, or `None` when it is traced (or has no values, as a
    `ShapeDtypeStruct`)."""
    if isinstance(x, (jax.core.Tracer, jax.ShapeDtypeStruct)):
        return None
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _summary(a: np.ndarray) -> str:
    head = f"{_dtype(a)}[{','.join(map(str, a.shape))}]"
    flat = a.ravel()
    if a.dtype == bool:
        n = int(flat.sum())
        return f"{head}(True: {n}, False: {flat.size - n})"
    if a.ndim == 1 and not np.iscomplexobj(a):
        values = [_scalar(v) for v in flat[:_EDGE]]
        values += ["..."] + [_scalar(v) for v in flat[-_EDGE:]]
        return f"{head}[{', '.join(values)}]"
    if np.iscomplexobj(a):
        flat, prefix = np.abs(flat), "|z| "
    else:
        prefix = ""
    finite = flat[np.isfinite(flat)] if flat.dtype.kind == "f" else flat
    if finite.size == 0:
        return f"{head}(all {_scalar(flat[0])})"
    text = f"{prefix}{_scalar(finite.min())}..{_scalar(finite.max())}"
    missing = flat.size - finite.size
    if missing:
        text += f", {missing} nan/inf"
    return f"{head}({text})"


def _array(x) -> wl.AbstractDoc:
    a = _concrete(x)
    if a is None:
        return wl.array_summary(x.shape, np.dtype(x.dtype).name, None)
    if a.size <= _FULL:
        return _nested(a, _scalar)
    return wl.TextDoc(_summary(a))


def _code_names(codes) -> tuple[str, dict[int, str]]:
    """The enumeration's name and its code -> member name map, for a Python
    `enum.Enum` or an `eqx.Enumeration`."""
    if isinstance(codes, type) and issubclass(codes, enum.Enum):
        return codes.__name__, {int(m.value): m.name for m in codes}
    items = codes._name_to_item
    return codes.__name__, {int(item._value): name for name, item in items.items()}


def _codes(value, codes) -> wl.AbstractDoc:
    """Integer codes of an enumeration by name: `RESULTS.successful`, a list for a
    few, counts for a batch, shape and dtype when traced."""
    enum_name, names = _code_names(codes)
    a = _concrete(value)
    if a is None:
        return wl.TextDoc(f"{enum_name}(") + _array(value) + wl.TextDoc(")")
    if a.dtype.kind not in "iub":
        return _array(value)

    def name(v):
        return names.get(int(v), str(int(v)))

    if a.ndim == 0:
        return wl.TextDoc(f"{enum_name}.{name(a)}")
    if a.size <= _FULL:
        return wl.TextDoc(enum_name) + _nested(a, name)
    labels, counts = np.unique(a.ravel(), return_counts=True)
    order = np.argsort(-counts, kind="stable")
    text = ", ".join(f"{name(labels[i])}: {counts[i]}" for i in order)
    return wl.TextDoc(f"{enum_name}[{','.join(map(str, a.shape))}]({text})")


def _is_enumeration_item(x) -> bool:
    enumeration = getattr(x, "_enumeration", None)
    return isinstance(enumeration, type) and issubclass(enumeration, eqx.Enumeration)


def _custom(obj) -> wl.AbstractDoc | None:
    """The pretty-doc of a leaf or of a decorated Module; `None` defers to
    wadler_lindig's defaults (tuples, lists, other dataclasses, ...)."""
    if _is_enumeration_item(obj):
        return _codes(obj._value, obj._enumeration)
    if isinstance(obj, (jax.Array, np.ndarray, np.generic, jax.ShapeDtypeStruct)):
        return _array(obj)
    if isinstance(obj, float):
        return wl.TextDoc(_float(obj))
    spec = getattr(type(obj), "__jaxwheel_repr__", None)
    if spec is not None and dataclasses.is_dataclass(obj):
        return _module_doc(obj, *spec)
    return None


def _pdoc(x) -> wl.AbstractDoc:
    return wl.pdoc(x, indent=_INDENT, custom=_custom, show_type_module=False)


def _words(obj, method: str):
    """`obj.method()` (e.g. `describe`) for an unbatched result, a list of them for a
    small batch, `None` when traced, too large or failing."""
    leaves = jax.tree_util.tree_leaves(obj)
    if not leaves or any(_concrete(leaf) is None for leaf in leaves):
        return None
    batch = np.shape(leaves[0])
    try:
        if batch == ():
            return getattr(obj, method)()
        if int(np.prod(batch)) > _DESCRIBE_MAX:
            return None
        return [
            getattr(jax.tree_util.tree_map(lambda a: a[i], obj), method)()
            for i in np.ndindex(batch)
        ]
    except (TypeError, ValueError, IndexError):
        return None


def _module_doc(obj, codes: Mapping[str, Any], words: str | None) -> wl.AbstractDoc:
    docs = []
    if words is not None:
        text = _words(obj, words)
        if text is not None:
            docs.append(wl.TextDoc(f"{words}=") + _pdoc(text))
    for field in dataclasses.fields(obj):
        value = getattr(obj, field.name)
        # as wadler_lindig does: an option left at its default is not shown
        if not field.repr or value is field.default:
            continue
        if field.name in codes:
            doc = _codes(value, codes[field.name])
        else:
            doc = _pdoc(value)
        docs.append(wl.TextDoc(f"{field.name}=") + doc)
    return wl.bracketed(
        begin=wl.TextDoc(f"{type(obj).__name__}("),
        docs=docs,
        sep=wl.comma,
        end=wl.TextDoc(")"),
        indent=_INDENT,
    ).group()


def pformat(obj, *, width: int = _WIDTH) -> str:
    """`obj` formatted with its values (the `repr` of the decorated Modules)."""
    return wl.pformat(
        obj, width=width, indent=_INDENT, custom=_custom, show_type_module=False
    )


def pretty_repr(
    cls: type | None = None,
    *,
    codes: Mapping[str, Any] | None = None,
    words: str | None = None,
):
    """Class decorator: `repr` shows the Module's values.

    **Arguments:**

    - `codes`: field name -> the enumeration (`enum.IntEnum` or `eqx.Enumeration`)
        whose integer codes the field holds; they print by name
        (`kind=AttractorKind.PERIODIC`).
    - `words`: the name of a method returning the result in words (e.g. `describe`),
        shown first as `describe='...'` when the result is concrete and unbatched (a
        list for a small batch).

    **Returns:** the class, with `__repr__`, `_repr_pretty_` and `__pdoc__` set
    (subclasses inherit them).
    """

    def decorate(cls):
        cls.__jaxwheel_repr__ = (dict(codes or {}), words)

        def __repr__(self) -> str:
            return pformat(self)

        def _repr_pretty_(self, p, cycle) -> None:
            p.text(f"{type(self).__name__}(...)" if cycle else pformat(self))

        def __pdoc__(self, **kwargs) -> wl.AbstractDoc:
            del kwargs
            return _module_doc(self, *type(self).__jaxwheel_repr__)

        cls.__repr__ = __repr__
        cls._repr_pretty_ = _repr_pretty_
        cls.__pdoc__ = __pdoc__
        return cls

    return decorate if cls is None else decorate(cls)
