"""DDP / iLQR trajectory optimisation with control limits.

Entry points: [`solve`][jaxrl_approx.ddp.solve] (the full solve), [`solve_batch`][jaxrl_approx.ddp.solve_batch] (many
starts, lanes refilled as they finish) and [`improvement`][jaxrl_approx.ddp.improvement] (one backward
pass around a given trajectory, for the learning loop); [`feasible_start`][jaxrl_approx.ddp.feasible_start]
(a multiple-shooting first phase for starts whose rollout spins out, which
``solve`` runs by itself when a start cannot be improved at all).

The options are objects: the solvers [`DDP`][jaxrl_approx.ddp.DDP] (full second order) and
[`ILQR`][jaxrl_approx.ddp.ILQR] (Gauss–Newton), both [`AbstractDDPSolver`][jaxrl_approx.ddp.AbstractDDPSolver], with a
[`Regularisation`][jaxrl_approx.ddp.Regularisation] schedule; [`options`][jaxrl_approx.ddp.options] builds one from the
flat keywords (``method="ilqr", max_iter=200, ...``) that ``solve`` also accepts.

[`fast_path`][jaxrl_approx.ddp.fast_path] says whether solves use the CPU fast path (single-kernel
scans, which rest on XLA:CPU internals tested on a stated jax range) and why.
"""

from . import linalg as linalg
from ._backward import Direction as Direction
from ._backward import improvement as improvement
from ._batch import solve_batch as solve_batch
from ._boxqp import BoxQPResult as BoxQPResult
from ._boxqp import BoxQPStatus as BoxQPStatus
from ._boxqp import boxqp as boxqp
from ._derivatives import Derivatives as Derivatives
from ._derivatives import dynamics_curvature as dynamics_curvature
from ._derivatives import linearise as linearise
from ._feasibility import FeasibleStart as FeasibleStart
from ._feasibility import feasible_start as feasible_start
from ._feasibility import preferred_states as preferred_states
from ._options import DDP as DDP
from ._options import ILQR as ILQR
from ._options import AbstractDDPSolver as AbstractDDPSolver
from ._options import options as options
from ._regularisation import Regularisation as Regularisation
from ._solution import RESULTS as RESULTS
from ._solution import History as History
from ._solution import Solution as Solution
from ._solve import solve as solve
from ._solve import total_cost as total_cost
from ._xla import FastPath as FastPath
from ._xla import fast_path as fast_path
