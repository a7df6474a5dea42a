"""Pilots and the comparison: every way of flying a scenario (the approximate model's plan, the
learned policy, the oracle, model-free search, the autopilot, a demonstration), each returning one
result type, and :func:`compare_pilots`, which flies them all on the real system."""

from ._baselines import BaselineResult as BaselineResult
from ._baselines import approximate_model as approximate_model
from ._baselines import knot_basis as knot_basis
from ._baselines import model_free as model_free
from ._baselines import oracle as oracle
from ._compare import Comparison as Comparison
from ._compare import PilotResult as PilotResult
from ._compare import compare_pilots as compare_pilots
from ._compare import evaluate_file as evaluate_file
