"""A clear word when JAX runs in float32: the package is built and tested in float64."""

from __future__ import annotations

import warnings

import jax

_WARNED: list[str] = []


def warn_if_float32(where: str) -> bool:
    """Warn once per process (a ``UserWarning``) when JAX's 64-bit mode is off; return whether it is off.

    The solvers' default tolerances (``rtol=1e-10``) are below float32's
    resolution, so without x64 everything runs, silently, to float32 precision
    (a learned cost differs in the fourth digit).
    """
    if jax.config.read("jax_enable_x64"):
        return False
    if not _WARNED:
        _WARNED.append(where)
        warnings.warn(f"{where}: JAX is running in float32 (64-bit mode is off), so costs and tolerances are only "
                      "float32-accurate; call jax.config.update(\"jax_enable_x64\", True) at the start of the "
                      "program, before any array is made.", UserWarning, stacklevel=3)
    return True
