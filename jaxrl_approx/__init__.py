"""jaxrl_approx: learn to control a real system in a handful of trials from a crude model.

The package is a set of rooms, data flowing one way (a test enforces it):

- :mod:`jaxrl_approx.core`: trajectories, policies, the one simulation loop, the objective, the problem;
- :mod:`jaxrl_approx.ddp`: DDP / iLQR with control limits;
- :mod:`jaxrl_approx.systems`: real systems, the trial recorder, run directories, progress meters;
- :mod:`jaxrl_approx.learning`: the bias-corrected DDP learning solver;
- :mod:`jaxrl_approx.envs`: models of third-party environments (the lunar lander, the pendulum);
- :mod:`jaxrl_approx.craft`: the 2D craft test bed, its scenario and the thesis's criteria;
- :mod:`jaxrl_approx.pilots`: every pilot and the comparison;
- :mod:`jaxrl_approx.report`: figures and reports; ``jaxrl_approx.cli``: the command.

This module re-exports the public surface.
"""

from . import ddp as ddp
from .core import ControlProblem as ControlProblem
from .core import Policy as Policy
from .core import Trajectory as Trajectory
from .core import rollout as rollout
from .core import rollout_policy as rollout_policy
from .core import simulate as simulate
from .core import trajectory_cost as trajectory_cost
from .craft import ApproxCraft as ApproxCraft
from .craft import Autopilot as Autopilot
from .craft import ClearanceCost as ClearanceCost
from .craft import CraftParams as CraftParams
from .craft import Deck as Deck
from .craft import DeckContact as DeckContact
from .craft import EffortCost as EffortCost
from .craft import LandingCost as LandingCost
from .craft import Pad as Pad
from .craft import Reference as Reference
from .craft import RunningCost as RunningCost
from .craft import Scenario as Scenario
from .craft import ScenarioError as ScenarioError
from .craft import SmoothnessCost as SmoothnessCost
from .craft import TrackingCost as TrackingCost
from .craft import TrueCraft as TrueCraft
from .craft import TrueCraftParams as TrueCraftParams
from .craft import Waypoints as Waypoints
from .craft import default_config as default_config
from .craft import evaluate as evaluate
from .craft import evaluate_series as evaluate_series
from .craft import fly_autopilot as fly_autopilot
from .craft import io as io
from .craft import metrics as metrics
from .craft import resample as resample
from .learning import CorrectedDynamics as CorrectedDynamics
from .learning import LearningResult as LearningResult
from .learning import TimeVaryingBias as TimeVaryingBias
from .learning import corrected_model as corrected_model
from .learning import learn as learn
from .learning import learn_batch as learn_batch
from .pilots import ApproxModelPilot as ApproxModelPilot
from .pilots import AutopilotPilot as AutopilotPilot
from .pilots import Comparison as Comparison
from .pilots import DemonstrationPilot as DemonstrationPilot
from .pilots import LearnedPilot as LearnedPilot
from .pilots import ModelFreePilot as ModelFreePilot
from .pilots import OraclePilot as OraclePilot
from .pilots import Pilot as Pilot
from .pilots import PilotResult as PilotResult
from .pilots import approximate_model as approximate_model
from .pilots import compare_pilots as compare_pilots
from .pilots import default_pilots as default_pilots
from .pilots import model_free as model_free
from .pilots import oracle as oracle
from .pilots import sweep as sweep
from .systems import AbstractRealSystem as AbstractRealSystem
from .systems import BlackBoxSystem as BlackBoxSystem
from .systems import BudgetExhausted as BudgetExhausted
from .systems import GymnasiumSystem as GymnasiumSystem
from .systems import JaxSystem as JaxSystem
from .systems import Outcome as Outcome
from .systems import RunDirectoryError as RunDirectoryError
from .systems import Trial as Trial
from .systems import TrialRecorder as TrialRecorder

__version__ = "0.1.0"


def __getattr__(name):
    # The figures import matplotlib, so the report room loads on first use:
    # ``from jaxrl_approx import plotting`` or ``jaxrl_approx.report.write(comparison, "run")``.
    if name in ("plotting", "report"):
        import importlib

        report = importlib.import_module(".report", __name__)
        return report if name == "report" else report.plotting
    raise AttributeError(f"module 'jaxrl_approx' has no attribute {name!r}")
