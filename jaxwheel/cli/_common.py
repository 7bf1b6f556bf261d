"""Helpers shared by the subcommands of the `jaxwheel` command line: exit codes and
the `CommandError`, the help formatter, option parsing (`--set`, `--x0`, limits),
result-code names and hints, and the checked, atomic output files."""

import argparse
import inspect
import json
import os
import pathlib
import re
import sys
import tempfile

import numpy as np

from .._misc.files import write_atomic
from .._wheelset.params import parse_sets as _parse_sets, WheelsetParams


USAGE = 2  # exit status of a usage error (as argparse's own)
FAILED = 1  # exit status of a failed computation


class CommandError(SystemExit):
    """An error of a subcommand: [`jaxwheel.cli.main`][] prints `jaxwheel COMMAND:
    error: MESSAGE` (one line) and exits with `code` (2 a usage error, 1 a failed
    computation). A `SystemExit`, so a handler called outside `main` still stops
    with the message."""

    def __init__(self, message: str, code: int = USAGE):
        super().__init__(message)
        self.message = message
        self.code = code


class _HelpFormatter(argparse.HelpFormatter):
    # Every option's help ends with its default (unless it has none, or says it).
    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if (
            "%(default)" in text
            or "[default" in text
            or default is None
            or default is False
            or default is argparse.SUPPRESS
            or not action.option_strings
        ):
            return text
        if isinstance(default, list | tuple):
            default = " ".join(
                f"{v:g}" if isinstance(v, float) else str(v) for v in default
            )
        elif isinstance(default, float):
            default = f"{default:g}"
        shown = str(default).replace("%", "%%") if default != "" else "''"
        return f"{text} [default: {shown}]"


def parse_sets(items: list[str] | None) -> dict[str, float]:
    """Parse `NAME=VALUE` strings into `WheelsetParams.replace` keyword arguments;
    a bad item is a usage error naming it."""
    try:
        return _parse_sets(items)
    except ValueError as e:
        raise CommandError(str(e)) from None


def parse_state(text: str, option: str = "--x0") -> np.ndarray:
    """Parse `a,b,c,d` into a state vector (a usage error otherwise)."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise CommandError(f"{option} expects four numbers a,b,c,d, got {text!r}.")
    if len(values) != 4 or not np.all(np.isfinite(values)):
        raise CommandError(
            f"{option} expects four finite numbers a,b,c,d, got {text!r}."
        )
    return np.asarray(values)


def _set_item(args, name: str) -> str:
    for item in getattr(args, "set", None) or []:
        if item.partition("=")[0].strip() == name:
            return item
    return f"{name}=..."


def refuse_sets(args, names, why: str) -> None:
    """A usage error if `--set` names any of `names` (fields the subcommand
    overrides or does not use); `why` ends the message."""
    for name in names:
        if name in parse_sets(getattr(args, "set", None)):
            raise CommandError(f"--set {_set_item(args, name)}: {why}")


def make_params(args) -> WheelsetParams:
    """The parameters from `--set` and the `--speed`/`--conicity` options; an option
    and a `--set` of the same field is a conflict (a usage error naming both)."""
    changes = parse_sets(getattr(args, "set", None))
    for name in ("speed", "conicity"):
        given = getattr(args, name, None)
        if given is None:
            continue
        if name in changes:
            raise CommandError(
                f"--{name} {given:g} and --set {_set_item(args, name)} both set the "
                f"{name}: give one of them."
            )
        changes[name] = given
    default = getattr(args, "speed_default", None)
    if "speed" not in changes and default is not None:
        changes["speed"] = default
    try:
        return WheelsetParams(**changes)
    except ValueError as e:
        raise CommandError(str(e)) from None


def fail(command: str, message: str) -> int:
    """Print a failed computation's error (one line) and return its exit status, 1."""
    print(f"jaxwheel {command}: error: {_one_line(message)}", file=sys.stderr)
    return FAILED


def add_common(parser, speed_default=None, speed=True, speed_help="speed V [m/s]"):
    """`--speed` (unless `speed` is False), `--set` and `--json`."""
    if speed:
        parser.add_argument(
            "--speed",
            type=float,
            default=None,
            metavar="V",
            help=speed_help
            + (f" [default: {speed_default:g}]" if speed_default is not None else ""),
        )
        parser.set_defaults(speed_default=speed_default)
    parser.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="set any WheelsetParams field (repeatable), e.g. static_friction=1000",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def add_limits(parser, max_steps: int | None, max_events: int | None, what: str):
    """`--max-steps` and `--max-events`: the integrator's limits (`what` says of
    which integration); `None` shows the library's default as that."""

    def shown(v):
        return "the library's" if v is None else f"{v}"

    parser.add_argument(
        "--max-steps",
        type=positive_int,
        default=None,
        metavar="N",
        help=f"most solver steps {what}; a run that reaches it fails (exit 1) "
        f"[default: {shown(max_steps)}]",
    )
    parser.add_argument(
        "--max-events",
        type=positive_int,
        default=None,
        metavar="N",
        help=f"most mode changes (events) {what}; a run that reaches it fails "
        f"(exit 1) [default: {shown(max_events)}]",
    )


def limits(args) -> dict:
    """The `max_steps`/`max_events` keyword arguments the user gave."""
    return {
        name: getattr(args, name)
        for name in ("max_steps", "max_events")
        if getattr(args, name, None) is not None
    }


def accepted(function, kwargs: dict, command: str) -> dict:
    """`kwargs`, refusing (usage error) one that `function` does not take."""
    known = inspect.signature(function).parameters
    if any(p.kind == p.VAR_KEYWORD for p in known.values()):
        return kwargs
    for name in kwargs:
        if name not in known:
            raise CommandError(
                f"--{name.replace('_', '-')} is not supported by this version of "
                f"{function.__name__} ({command})."
            )
    return kwargs


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def finite_float(text: str) -> float:
    """argparse type: a finite float."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}")
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


# --------------------------------------------------------------------------------
# Result codes


def result_names() -> dict[int, str]:
    """`{code: name}` of [`jaxwheel.RESULTS`][]."""
    from .._engine.solution import RESULTS

    return {int(item._value): name for name, item in RESULTS._name_to_item.items()}


def failed_codes(codes) -> np.ndarray:
    """Mask of the result codes that are failures: not `successful`, and not
    `max_time_reached` (fewer section points than asked by `t_max`: a stationary
    orbit, an answer)."""
    names = result_names()
    ok = [c for c, n in names.items() if n in ("successful", "max_time_reached")]
    return ~np.isin(np.asarray(codes), ok)


_HINTS = {
    "max_steps_reached": "raise --max-steps (or loosen --rtol/--atol)",
    "max_events_reached": "raise --max-events",
    "dt_min_reached": "the problem is too stiff at this tolerance, or the state "
    "left the physical range",
    "nonfinite_state": "the state became NaN or inf",
}


def failure_hint(name: str) -> str:
    """What to do about a failed run's result `name`."""
    return _HINTS.get(name, "")


# --------------------------------------------------------------------------------
# Output files: checked before the work, written atomically after it


_FIGURE_OPTION = "figure"


def prepare_output(path: str | None, option: str, kind: str = "data"):
    """Check that `path` can be written, before any work: create its missing
    folders, refuse a folder or an unwritable place (usage errors naming `option`).
    A figure (`kind="figure"`) must have a format matplotlib writes (no extension:
    `.png` is appended, as matplotlib does).

    **Returns:** the `pathlib.Path` to write, or `None` for an empty `path`.
    """
    if not path:
        return None
    p = pathlib.Path(path).expanduser()
    if p.is_dir():
        raise CommandError(f"{option} {path}: is a folder; give a file name.")
    if kind == _FIGURE_OPTION:
        from matplotlib.backend_bases import FigureCanvasBase

        formats = FigureCanvasBase.get_supported_filetypes()
        if not p.suffix:
            p = p.with_name(p.name + ".png")
        if p.suffix[1:].lower() not in formats:
            raise CommandError(
                f"{option} {path}: matplotlib cannot write {p.suffix!r} files; use "
                f"one of {', '.join('.' + f for f in sorted(formats))}."
            )
        if p.is_dir():
            raise CommandError(f"{option} {path}: is a folder; give a file name.")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CommandError(
            f"{option} {path}: cannot create the folder {p.parent}: {e.strerror or e}."
        ) from None
    try:
        fd, probe = tempfile.mkstemp(
            dir=p.parent, prefix=f".{p.name}.", suffix=".probe"
        )
    except OSError as e:
        raise CommandError(
            f"{option} {path}: cannot write in {p.parent}: {e.strerror or e}."
        ) from None
    os.close(fd)
    os.unlink(probe)
    return p


def save_figure(fig, path: pathlib.Path, **kwargs) -> None:
    """Save a matplotlib figure atomically (format from the suffix) and close it."""
    import matplotlib.pyplot as plt

    try:
        write_atomic(
            path, lambda tmp: fig.savefig(tmp, format=path.suffix[1:], **kwargs)
        )
    finally:
        plt.close(fig)


def _emit(args, payload: dict, text: str):
    if args.json:
        json.dump(payload, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(text)


def _add_tolerances(p, default=1e-7):
    p.add_argument(
        "--rtol", type=float, default=default, help="relative tolerance of the solver"
    )
    p.add_argument(
        "--atol", type=float, default=default, help="absolute tolerance of the solver"
    )


def _one_line(message: str) -> str:
    # equinox's runtime errors wrap the message in a page of debugging advice
    found = re.search(r"EquinoxRuntimeError: (.+)", message)
    if found:
        message = found.group(1)
    return " ".join(message.split())
