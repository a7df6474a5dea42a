"""mkdocs hook: an API page's ``::: members jaxrl_approx.ROOM`` line becomes one ``:::`` block per public name.

A room's ``__init__`` re-exports its names from private modules (``from ._x import A as A``); mkdocstrings
renders only a module's own or ``__all__`` names, so the page lists them here, read from the room itself:
a name added to a room is documented without touching the docs.
"""

import importlib
import inspect
import re

_MARKER = re.compile(r"^::: members (\S+)$", re.MULTILINE)


def _public_names(module_name: str) -> list[str]:
    module = importlib.import_module(module_name)
    names = []
    for name, value in vars(module).items():
        if name.startswith("_") or inspect.ismodule(value):
            continue
        if str(getattr(value, "__module__", "")).startswith("jaxrl_approx"):  # functions and classes of its own
            names.append(name)
    return names


def _expand(match: re.Match) -> str:
    module = match.group(1)
    blocks = [f"::: {module}\n    options:\n      members: false\n      show_root_heading: false"]
    blocks += [f"::: {module}.{name}\n    options:\n      heading_level: 2" for name in _public_names(module)]
    return "\n\n".join(blocks)


def on_page_markdown(markdown, page, config, files):
    import jax

    jax.config.update("jax_enable_x64", True)
    return _MARKER.sub(_expand, markdown)
