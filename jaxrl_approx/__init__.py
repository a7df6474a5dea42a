"""jaxrl_approx: learn to control a real system in a handful of trials from a crude model."""

from ._rollout import Policy as Policy
from ._rollout import Trajectory as Trajectory
from ._rollout import rollout as rollout
from ._rollout import rollout_policy as rollout_policy
from ._rollout import simulate as simulate

__version__ = "0.1.0"
