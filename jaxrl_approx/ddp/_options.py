"""The options of a DDP / iLQR solve as objects: [`DDP`][jaxrl_approx.ddp.DDP] and [`ILQR`][jaxrl_approx.ddp.ILQR].

A solver object holds everything that [`solve`][jaxrl_approx.ddp.solve] and
[`solve_batch`][jaxrl_approx.ddp.solve_batch] need to know besides the problem: the
method (a class, not a string), the stopping tolerances, the line search's
step sizes and the regularisation schedule ([`Regularisation`][jaxrl_approx.ddp.Regularisation]). The
fields that set shapes or loops (``max_iter``, ``alphas``, ``alpha_batch``)
are static; the numbers (tolerances, ``min_ratio``, the schedule) are
traced in the solve, so changing them does not recompile.

[`options`][jaxrl_approx.ddp.options] maps the flat keywords that ``solve`` has always accepted
(``method="ilqr", max_iter=200, mu0=1.0, ...``) to a solver object.
"""

from __future__ import annotations

import math
from typing import ClassVar, final

import equinox as eqx

from ..core import check_int, check_real
from ..core._checks import check_method
from ..core._resources import check_memory
from ._regularisation import Regularisation

DEFAULT_ALPHAS = tuple(2.0**-i for i in range(10))
DEFAULT_ALPHA_BATCH = 3

# The flat keywords of ``solve`` / ``solve_batch`` that [`options`][jaxrl_approx.ddp.options] understands.
LEGACY_KEYWORDS = ("method", "max_iter", "rtol", "gtol", "mu0", "mu_min", "mu_max", "mu_factor", "min_ratio",
                   "alphas", "alpha_batch")  # fmt: skip
_SCHEDULE = {"mu0": "mu0", "mu_min": "mu_min", "mu_max": "mu_max", "mu_factor": "factor"}


def _as_alphas(alphas):
    """A tuple of floats when ``alphas`` is a sequence of numbers (hashable: the field is static);
    anything else unchanged, for ``__check_init__`` to reject with a clear message."""
    if isinstance(alphas, tuple) and all(type(a) is float for a in alphas):
        return alphas
    try:
        return tuple(float(a) for a in alphas)
    except (TypeError, ValueError):
        return alphas


class AbstractDDPSolver(eqx.Module):
    """The options of a DDP-type solve; the subclasses [`DDP`][jaxrl_approx.ddp.DDP] and [`ILQR`][jaxrl_approx.ddp.ILQR]
    are final.

    Fields (each subclass has them all):
        max_iter: iteration cap (the history has this length; traced in the solve, so a solve of another cap
            up to 256 runs the same compiled program).
        rtol: relative cost-change tolerance (floored at ``16 eps`` of the dtype).
        gtol: tolerance on the gradient measure ``mean_t max_i |k|/(|u|+1)``
            (floored likewise).
        min_ratio: accept a step when actual / expected reduction exceeds this.
        alphas: static tuple of trial step sizes, largest first.
        alpha_batch: how many of ``alphas`` one round of the line search
            evaluates at once (``jax.vmap``), static; ``None``: all at once.
        regularisation: the ``μ`` schedule ([`Regularisation`][jaxrl_approx.ddp.Regularisation]), with
            the initial ``μ`` as its ``mu0``.

    The class variable ``second_order`` says whether the backward pass keeps
    the dynamics' second derivatives ``(V_x·f)_zz`` (DDP) or drops them (iLQR).
    """

    max_iter: eqx.AbstractVar[int]
    rtol: eqx.AbstractVar[float]
    gtol: eqx.AbstractVar[float]
    min_ratio: eqx.AbstractVar[float]
    alphas: eqx.AbstractVar[tuple[float, ...]]
    alpha_batch: eqx.AbstractVar[int | None]
    regularisation: eqx.AbstractVar[Regularisation]
    second_order: eqx.AbstractClassVar[bool]

    def __check_init__(self):
        check_int(self.max_iter, "max_iter", 1)
        # the history keeps one row of eight float64 numbers per iteration: refused before it is allocated
        check_memory(16 * 8 * self.max_iter, f"max_iter = {self.max_iter:,} (the history has one row per iteration)",
                     "lower max_iter.")
        check_real(self.rtol, "rtol", low=0.0)
        check_real(self.gtol, "gtol", low=0.0)
        check_real(self.min_ratio, "min_ratio")
        alphas = self.alphas  # a tuple of floats when the converter could make one
        numbers = isinstance(alphas, tuple) and all(isinstance(a, float) for a in alphas)
        if not (numbers and alphas and all(math.isfinite(a) and a > 0 for a in alphas)):
            raise ValueError(f"alphas must be a non-empty tuple of positive finite step sizes, got {alphas!r}.")
        if self.alpha_batch is not None:
            check_int(self.alpha_batch, "alpha_batch", 1)
        if not isinstance(self.regularisation, Regularisation):
            raise ValueError(
                f"regularisation must be a ddp.Regularisation, got {self.regularisation!r}; "
                "e.g. ddp.Regularisation(mu0=1.0)."
            )

    @property
    def method(self) -> str:
        """The legacy name of the method: ``"ddp"`` or ``"ilqr"``."""
        return "ddp" if self.second_order else "ilqr"


@final
class DDP(AbstractDDPSolver):
    """Full second-order DDP: the backward pass keeps ``(V_x·f)_zz``.

    Examples:
        >>> from jaxrl_approx import ddp
        >>> solver = ddp.DDP(max_iter=50, rtol=1e-8, regularisation=ddp.Regularisation(mu0=1.0))
        >>> solver.second_order, solver.max_iter, solver.regularisation.mu0
        (True, 50, 1.0)
        >>> solver == ddp.options(max_iter=50, rtol=1e-8, mu0=1.0)
        True
    """

    max_iter: int = eqx.field(default=100, static=True)
    rtol: float = 1e-10
    gtol: float = 1e-7
    min_ratio: float = 0.0
    alphas: tuple[float, ...] = eqx.field(default=DEFAULT_ALPHAS, static=True, converter=_as_alphas)
    alpha_batch: int | None = eqx.field(default=DEFAULT_ALPHA_BATCH, static=True)
    regularisation: Regularisation = Regularisation()
    second_order: ClassVar[bool] = True


@final
class ILQR(AbstractDDPSolver):
    """iLQR (Gauss–Newton): the backward pass drops ``(V_x·f)_zz``.

    Cheaper per iteration than [`DDP`][jaxrl_approx.ddp.DDP] and converges linearly rather
    than quadratically near a solution; the fields are those of [`DDP`][jaxrl_approx.ddp.DDP].

    Examples:
        >>> from jaxrl_approx import ddp
        >>> solver = ddp.ILQR(max_iter=200, alphas=(1.0, 0.5), alpha_batch=None)
        >>> solver.second_order, solver.method, solver.alphas
        (False, 'ilqr', (1.0, 0.5))
    """

    max_iter: int = eqx.field(default=100, static=True)
    rtol: float = 1e-10
    gtol: float = 1e-7
    min_ratio: float = 0.0
    alphas: tuple[float, ...] = eqx.field(default=DEFAULT_ALPHAS, static=True, converter=_as_alphas)
    alpha_batch: int | None = eqx.field(default=DEFAULT_ALPHA_BATCH, static=True)
    regularisation: Regularisation = Regularisation()
    second_order: ClassVar[bool] = False


def options(method: str = "ddp", **keywords) -> DDP | ILQR:
    """The solver object for the flat keywords that ``solve`` and ``solve_batch`` accept.

    Args:
        method: ``"ddp"`` ([`DDP`][jaxrl_approx.ddp.DDP]) or ``"ilqr"`` ([`ILQR`][jaxrl_approx.ddp.ILQR]).
        **keywords: any of ``max_iter, rtol, gtol, min_ratio, alphas,
            alpha_batch`` (fields of the solver) and ``mu0, mu_min, mu_max,
            mu_factor`` (the fields ``mu0, mu_min, mu_max, factor`` of its
            [`Regularisation`][jaxrl_approx.ddp.Regularisation]); those left out keep their defaults.

    Returns:
        A [`DDP`][jaxrl_approx.ddp.DDP] or an [`ILQR`][jaxrl_approx.ddp.ILQR].

    Raises:
        TypeError: for a keyword that is not an option (the message lists the valid ones).
        ValueError: for an invalid value (the message names the argument).

    Examples:
        >>> from jaxrl_approx import ddp
        >>> solver = ddp.options(method="ilqr", max_iter=200, mu0=1.0, mu_factor=4.0)
        >>> type(solver).__name__, solver.max_iter, solver.regularisation.factor
        ('ILQR', 200, 4.0)
        >>> ddp.options(tol=1e-3)
        Traceback (most recent call last):
        ...
        TypeError: 'tol' is not a DDP option; the options are method, max_iter, rtol, gtol, mu0, mu_min, ...
    """
    for name in keywords:
        if name not in LEGACY_KEYWORDS:
            raise TypeError(f"{name!r} is not a DDP option; the options are {', '.join(LEGACY_KEYWORDS)}.")
    check_method(method)
    schedule = {_SCHEDULE[k]: keywords.pop(k) for k in list(keywords) if k in _SCHEDULE}
    cls = DDP if method == "ddp" else ILQR
    return cls(**keywords, regularisation=Regularisation(**schedule))


def as_solver(solver: AbstractDDPSolver | None, keywords: dict) -> AbstractDDPSolver:
    """The solver of a ``solve`` call: ``solver`` itself, or [`options`][jaxrl_approx.ddp.options] of the flat
    keywords."""
    if solver is None:
        return options(**keywords)
    if keywords:
        raise ValueError(
            f"give the options either as a solver object or as keywords, not both: got solver={solver!r} and "
            f"{', '.join(sorted(keywords))}; put them in the solver (e.g. ddp.ILQR(max_iter=200))."
        )
    if not isinstance(solver, AbstractDDPSolver):
        raise TypeError(f"solver must be ddp.DDP(...) or ddp.ILQR(...), got {solver!r}; "
                        "for a method name use method='ddp' or method='ilqr'.")  # fmt: skip
    return solver
