"""jaxrl_approx: learn to control a real system in a handful of trials from a crude model.

The public surface is re-exported here; implementation lives in underscore modules.
"""

from ._costs import ClearanceCost as ClearanceCost
from ._costs import EffortCost as EffortCost
from ._costs import LandingCost as LandingCost
from ._costs import RunningCost as RunningCost
from ._costs import SmoothnessCost as SmoothnessCost
from ._costs import TrackingCost as TrackingCost
from ._costs import trajectory_cost as trajectory_cost
from ._craft import ApproxCraft as ApproxCraft
from ._craft import CraftParams as CraftParams
from ._craft import TrueCraft as TrueCraft
from ._craft import TrueCraftParams as TrueCraftParams
from ._deck import Deck as Deck
from ._deck import Pad as Pad
from ._reference import Reference as Reference
from ._reference import Waypoints as Waypoints
from ._reference import resample as resample
from ._rollout import Policy as Policy
from ._rollout import Trajectory as Trajectory
from ._rollout import rollout as rollout
from ._rollout import rollout_policy as rollout_policy
from ._rollout import simulate as simulate
from ._scenario import Scenario as Scenario
from ._scenario import ScenarioError as ScenarioError
from ._scenario import default_config as default_config
from ._autopilot import Autopilot as Autopilot
from ._autopilot import fly_autopilot as fly_autopilot
from .metrics import evaluate as evaluate
from .metrics import evaluate_series as evaluate_series
from . import io as io
from . import metrics as metrics
from . import ddp as ddp

from ._baselines import BaselineResult as BaselineResult
from ._baselines import approximate_model as approximate_model
from ._baselines import model_free as model_free
from ._baselines import oracle as oracle
from ._bias import CorrectedDynamics as CorrectedDynamics
from ._bias import TimeVaryingBias as TimeVaryingBias
from ._bias import corrected_model as corrected_model
from ._deck import DeckContact as DeckContact
from ._learn import LearningResult as LearningResult
from ._learn import learn as learn
from ._pipeline import Comparison as Comparison
from ._pipeline import compare_pilots as compare_pilots
from ._systems import AbstractRealSystem as AbstractRealSystem
from ._systems import BlackBoxSystem as BlackBoxSystem
from ._systems import GymnasiumSystem as GymnasiumSystem
from ._systems import JaxSystem as JaxSystem
from ._systems import Outcome as Outcome
from ._trials import BudgetExhausted as BudgetExhausted
from ._trials import RunDirectoryError as RunDirectoryError
from ._trials import Trial as Trial
from ._trials import TrialRecorder as TrialRecorder

__version__ = "0.1.0"
