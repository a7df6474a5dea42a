r"""A learnable second-order correction of a crude model's integrator.

A crude model written from a textbook usually steps its equations ``x' = F(x, u)`` by explicit Euler at the
control step, ``f(x, u) = x + h F(x, u)``, where the real system (a simulator stepping by RK4, or physics) moves
by the flow: ``x + h F + h^2/2 F_x F + O(h^3)``. No fitted mass or length reaches that ``h^2`` term (on a
chaotic swing-up it is what decides whether a plan arrives upright). With the model's own Jacobian it is one
forward-mode product away:

    f_c(x, u, t) = f(x, u, t) + c * 1/2 (f_x(x, u, t) - I) (f(x, u, t) - x),

since ``f_x - I = h F_x`` and ``f - x = h F``. ``c`` has one entry per state component and starts at zero (the
crude model as written); a [`ParameterFit`][jaxrl_approx.learning.ParameterFit] moves it with the model's other
learnable leaves, to 1 where the real system integrates the same equations finely (second-order Taylor), to 2
for the positions of a semi-implicit Euler step, and leaves it near 0 where the model's step is already right.

[`SecondOrderCorrection`][jaxrl_approx.learning.SecondOrderCorrection] is the wrapped model;
``SecondOrderCorrection.of(problem)`` gives the problem in it, its learnable leaves the problem's own plus
``c``. The cost: one Jacobian-vector product of the model per step, and DDP's second derivatives of the model
become third derivatives of the crude one (compile time grows with them).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from ..core import ControlProblem


class SecondOrderCorrection(eqx.Module):
    """``f(x, u, t) + c * (f_x - I)(f - x) / 2``: a model with a learnable second-order step (module docstring).

    Args:
        model: the crude one-step model ``f(x, u, t) -> x_next`` (any callable; a Module's leaves stay
            learnable through ``SecondOrderCorrection.of``).
        c: the correction's weight per state component, ``(n,)`` (``0``: ``model`` unchanged; ``1``: the
            second-order Taylor step of an explicit Euler model).

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxrl_approx.learning import SecondOrderCorrection
        >>> euler = lambda x, u, t: x + 0.1 * jnp.stack([x[1], -x[0]])     # an oscillator by explicit Euler
        >>> x1 = SecondOrderCorrection(euler, jnp.ones(2))(jnp.array([1.0, 0.0]), jnp.zeros(1), 0)
        >>> [round(float(v), 6) for v in x1]                               # Taylor's 1 - h^2/2, -h
        [0.995, -0.1]
    """

    model: Any
    c: Array

    def __init__(self, model, c):
        if not callable(model):
            raise TypeError(f"model must be a one-step model f(x, u, t) -> x_next, got {type(model).__name__}.")
        c = jnp.asarray(c)
        if c.ndim != 1 or not jnp.issubdtype(c.dtype, jnp.floating):
            raise ValueError(f"c must be a float vector with one weight per state component, shape (n,); got "
                             f"{c.dtype} of shape {c.shape}: pass jnp.zeros(n) (the model unchanged).")
        self.model, self.c = model, c

    def __call__(self, x, u, t):
        if jnp.shape(x) != self.c.shape:
            raise ValueError(f"the state has shape {jnp.shape(x)} but c has {self.c.shape}: c needs one weight "
                             f"per state component.")

        def step(z):
            return self.model(z, u, t)

        x_next = step(x)
        increment = x_next - x
        _, along = jax.jvp(step, (x,), (increment,))
        return x_next + 0.5 * self.c * (along - increment)

    @classmethod
    def of(cls, problem: ControlProblem, c=None) -> ControlProblem:
        """``problem`` in its model with the correction (``c``: default zeros, the model unchanged); its learnable
        leaves are the problem's own (under ``.model``) and ``c``, so a result's ``learned`` names them
        ``"model.<leaf>"`` and ``"c"``."""
        if not isinstance(problem, ControlProblem):
            raise TypeError(f"SecondOrderCorrection.of takes a ControlProblem, got {type(problem).__name__}.")
        model = cls(problem.dynamics, jnp.zeros(problem.state_size, problem.x0.dtype) if c is None else c)
        if model.c.shape != (problem.state_size,):
            raise ValueError(f"c has shape {model.c.shape} but the problem's state has {problem.state_size} "
                             f"components: pass c of shape ({problem.state_size},), or none (zeros).")
        return problem.with_dynamics(model, learnable=cls.leaves(problem.learnable))

    @staticmethod
    def leaves(learnable: Callable | None) -> Callable:
        """The learnable picker of a corrected model: ``learnable``'s leaves of its ``model`` (``None``: none)
        and ``c``."""
        if learnable is not None and not callable(learnable):
            raise TypeError(f"learnable must be a function model -> leaf or tuple of leaves (or None), got "
                            f"{learnable!r}.")
        return _WithCorrection(learnable)


@dataclasses.dataclass(frozen=True)
class _WithCorrection:
    """The learnable leaves of a corrected model: its model's (``inner``, or none) and ``c``; hashable and equal
    for equal ``inner`` (a problem's ``learnable`` is static: a fresh closure per call would recompile)."""

    inner: Callable | None

    def __call__(self, corrected: SecondOrderCorrection) -> tuple:
        picked = () if self.inner is None else self.inner(corrected.model)
        return (picked if isinstance(picked, tuple) else (picked,)) + (corrected.c,)
