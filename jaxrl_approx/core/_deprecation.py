"""One way to call each job: an older call form or a moved name warns once per call site, naming what replaces it.

Every such warning is a :class:`DeprecationWarning` whose message reads ``"<old> is deprecated; use <new> (see
docs/jobs.md)."``; the test suite turns those into errors (``pyproject.toml``), so no caller in the repository
stays on an old form. ``docs/jobs.md`` lists every deprecated form with its replacement.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Mapping


def deprecated(old: str, new: str, stacklevel: int = 3) -> None:
    """Warn that ``old`` is deprecated in favour of ``new`` (``stacklevel`` 3: the caller of the function that
    calls this)."""
    warnings.warn(f"{old} is deprecated; use {new} (see docs/jobs.md).", DeprecationWarning, stacklevel=stacklevel)


def moved_attribute(module: str, name: str, moved: Mapping[str, str]):
    """A module ``__getattr__``'s answer for ``name``: a name that moved to ``moved[name]`` (a module path, the
    attribute named ``name`` there, or ``"path:attr"``) is returned from there with a warning.

    Raises:
        AttributeError: when ``name`` is not one of ``moved``.
    """
    if name not in moved:
        raise AttributeError(f"module {module!r} has no attribute {name!r}")
    where, _, attr = moved[name].partition(":")
    attr = attr or name
    deprecated(f"{module}.{name}", f"{where}.{attr}", stacklevel=4)
    return getattr(importlib.import_module(where), attr)
