"""Learning with an inaccurate model: the time-varying bias, the corrected model and the
bias-corrected DDP learning solver (Abbeel, Quigley & Ng 2006). Knows nothing of the craft."""

from ._bias import CorrectedDynamics as CorrectedDynamics
from ._bias import TimeVaryingBias as TimeVaryingBias
from ._bias import corrected_model as corrected_model
from ._corrections import FirstOrderCorrected as FirstOrderCorrected
from ._corrections import FirstOrderCorrection as FirstOrderCorrection
from ._corrections import ParameterFit as ParameterFit
from ._corrections import stacked_trials as stacked_trials
from ._corrections import transitions as transitions
from ._learn import learn as learn
from ._learn import real_cost_function as real_cost_function
from ._learn import restore_state as restore_state
from ._learn import save_state as save_state
from ._noise import AbstractAcceptance as AbstractAcceptance
from ._noise import NoiseAware as NoiseAware
from ._noise import PairedComparison as PairedComparison
from ._noise import TrialAverage as TrialAverage
from ._noise import WelchTest as WelchTest
from ._nominal import ReplayThenModel as ReplayThenModel
from ._nominal import nominal_trajectory as nominal_trajectory
from ._parts import AbstractRealSearch as AbstractRealSearch
from ._parts import AutoSearch as AutoSearch
from ._parts import ModelScreen as ModelScreen
from ._parts import ParallelSearch as ParallelSearch
from ._parts import RelativeImprovement as RelativeImprovement
from ._parts import Replan as Replan
from ._parts import Safeguard as Safeguard
from ._parts import SequentialSearch as SequentialSearch
from ._results import RESULTS as RESULTS
from ._results import STOP_REASONS as STOP_REASONS
from ._results import LearningError as LearningError
from ._results import LearningResult as LearningResult
from ._solver import FLAT_OPTIONS as FLAT_OPTIONS
from ._solver import BiasCorrectedDDP as BiasCorrectedDDP
from ._solver import LearnState as LearnState
from ._solver import plan_in_model as plan_in_model
