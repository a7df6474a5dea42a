"""What [`solve`][jaxrl_approx.ddp.solve] returns: status, history and solution."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jax import Array

from ..core._rollout import Policy, Trajectory


class RESULTS(eqx.Enumeration):
    """Status of a DDP / iLQR solve (``Solution.result``)."""

    successful = ""
    max_iterations = (
        "DDP reached max_iter iterations before converging; raise max_iter or loosen rtol/gtol."
    )
    line_search_failed = (
        "DDP line search failed: no step size reduced the cost even at the largest "
        "regularisation; the problem may be badly scaled or the cost non-smooth."
    )
    nonfinite = (
        "DDP met a non-finite value (NaN or inf) in the rollout cost or the derivatives; "
        "the dynamics or the cost blow up from this start or these controls."
    )
    regularisation_exhausted = (
        "DDP regularisation mu exceeded mu_max without a positive-definite Q_uu; "
        "the problem is too non-convex here (try another initial guess)."
    )


_FIELDS = ("cost", "grad_norm", "alpha", "mu", "expected_reduction", "actual_reduction")


class History(eqx.Module):
    """Per-iteration diagnostics, fixed length ``max_iter``, padded with NaN.

    Entry ``i`` describes iteration ``i + 1`` (one backward pass and one line
    search):

    Fields:
        cost: cost after the iteration (unchanged when the step was rejected).
        grad_norm: gradient measure of the backward pass (see ``Direction``).
        alpha: accepted step size, ``0`` when every step was rejected.
        mu: regularisation used by the backward pass.
        expected_reduction: ``ΔJ(α)`` predicted for the best trial step.
        actual_reduction: ``J_old - J_new`` for the best trial step.
        initial_cost: cost of the initial rollout (scalar).
        length: number of iterations recorded (scalar).
    """

    cost: Array
    grad_norm: Array
    alpha: Array
    mu: Array
    expected_reduction: Array
    actual_reduction: Array
    initial_cost: Array
    length: Array

    def as_dict(self) -> dict[str, np.ndarray]:
        """The recorded iterations as plain numpy arrays (padding dropped).

        Not for a batch from ``jax.vmap``: index one lane first.
        """
        if np.ndim(self.length) != 0:
            raise ValueError("history of a vmapped solve: select one lane first, e.g. sol.history[0].")
        n = int(self.length)
        out = {name: np.asarray(getattr(self, name))[:n] for name in _FIELDS}
        out["initial_cost"] = np.asarray(self.initial_cost)
        return out

    def trim(self) -> "History":
        """This history with the NaN padding dropped, as numpy arrays."""
        d = self.as_dict()
        return History(**d, length=np.asarray(self.length))

    def __getitem__(self, lane) -> "History":
        """One lane of a batched (vmapped) history."""
        import jax

        return jax.tree_util.tree_map(lambda a: a[lane], self)


class Solution(eqx.Module):
    """The result of [`solve`][jaxrl_approx.ddp.solve].

    Fields:
        xs: ``(H+1, n)`` optimised states (a rollout of the model from ``x0``).
        us: ``(H, m)`` optimised controls, inside the box.
        k: ``(H, m)`` feed-forward step of the last backward pass (≈ 0 at convergence).
        K: ``(H, m, n)`` feedback gains around ``(xs, us)``.
        cost: total cost ``J`` of ``(xs, us)``.
        iterations: number of iterations (backward pass + line search) taken.
        result: a [`RESULTS`][jaxrl_approx.ddp.RESULTS] item; ``RESULTS.successful`` when converged.
        mu: final regularisation.
        grad_norm: gradient measure of the last backward pass.
        history: a [`History`][jaxrl_approx.ddp.History].
    """

    xs: Array
    us: Array
    k: Array
    K: Array
    cost: Array
    iterations: Array
    result: RESULTS
    mu: Array
    grad_norm: Array
    history: History

    @property
    def success(self) -> Array:
        """``result == RESULTS.successful`` (a boolean array per lane under ``vmap``)."""
        return self.result == RESULTS.successful

    @property
    def policy(self) -> Policy:
        """The feedback policy ``u = us[t] + K[t] (x - xs[t])``."""
        return Policy(us=self.us, xs=self.xs, K=self.K)

    @property
    def trajectory(self) -> Trajectory:
        return Trajectory(xs=self.xs, us=self.us)
