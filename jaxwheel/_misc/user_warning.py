"""Warnings attributed to the user's code."""

import sys
import warnings


def warn_user(message: str, category: type[Warning] = UserWarning) -> None:
    """Issue `message` as a warning attributed to the first frame outside jaxwheel.

    jaxwheel's functions call each other (a continuation calls the shooting, which
    calls the integrator), so no fixed `stacklevel` points at the user's line.
    """
    frame, level = sys._getframe(1), 2
    while frame is not None and frame.f_globals.get("__name__", "").startswith(
        "jaxwheel"
    ):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=level)
