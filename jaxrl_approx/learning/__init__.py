"""Learning with an inaccurate model: the time-varying bias, the corrected model and the
bias-corrected DDP learning solver (Abbeel, Quigley & Ng 2006). Knows nothing of the craft."""

from ._bias import CorrectedDynamics as CorrectedDynamics
from ._bias import TimeVaryingBias as TimeVaryingBias
from ._bias import corrected_model as corrected_model
from ._learn import LearningResult as LearningResult
from ._learn import STOP_REASONS as STOP_REASONS
from ._learn import learn as learn
from ._learn import nominal_trajectory as nominal_trajectory
from ._learn import plan_in_model as plan_in_model
from ._learn import real_cost_function as real_cost_function
