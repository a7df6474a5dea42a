"""jaxrl_approx: learn to control a real system in a handful of trials from a crude model.

The package is a set of rooms, data flowing one way (a test enforces it):

- :mod:`jaxrl_approx.core`: trajectories, policies, the one simulation loop, the objective, the problem;
- :mod:`jaxrl_approx.ddp`: DDP / iLQR with control limits;
- :mod:`jaxrl_approx.systems`: real systems, the trial recorder, run directories, progress meters;
- :mod:`jaxrl_approx.learning`: the bias-corrected DDP learning solver;
- :mod:`jaxrl_approx.envs`: models of third-party environments (the lunar lander, the pendulum, MJX models);
- :mod:`jaxrl_approx.craft`: the 2D craft test bed, its scenario and the thesis's criteria;
- :mod:`jaxrl_approx.pilots`: every pilot, the baselines and the comparison;
- :mod:`jaxrl_approx.report`: figures and reports; ``jaxrl_approx.cli``: the command.

This module re-exports the names of the jobs (``docs/jobs.md``: one way to call each) and the types they
take and return; everything else lives in its room. A name that moved off the top level still resolves
here, with a :class:`DeprecationWarning` naming its room.
"""

from . import core as core
from . import craft as craft
from . import ddp as ddp
from . import learning as learning
from . import pilots as pilots
from . import systems as systems
from .core import ControlProblem as ControlProblem
from .core import Policy as Policy
from .core import Trajectory as Trajectory
from .core import rollout as rollout
from .core import rollout_policy as rollout_policy
from .core import simulate as simulate
from .core import trajectory_cost as trajectory_cost
from .craft import Autopilot as Autopilot
from .craft import Scenario as Scenario
from .craft import ScenarioError as ScenarioError
from .craft import default_config as default_config
from .craft import evaluate as evaluate
from .craft import fly_autopilot as fly_autopilot
from .learning import LearningResult as LearningResult
from .learning import learn as learn
from .learning import learn_batch as learn_batch
from .learning import plan_in_model as plan_in_model
from .pilots import Comparison as Comparison
from .pilots import Pilot as Pilot
from .pilots import PilotResult as PilotResult
from .pilots import compare_pilots as compare_pilots
from .pilots import default_pilots as default_pilots
from .pilots import sweep as sweep
from .systems import BlackBoxSystem as BlackBoxSystem
from .systems import GymnasiumSystem as GymnasiumSystem
from .systems import JaxSystem as JaxSystem
from .systems import TrialRecorder as TrialRecorder

__version__ = "0.1.0"

# Rooms loaded on first use: the report's figures import matplotlib, the envs' MuJoCo models their extra.
_LAZY = ("envs", "report")

# Names the top level exported before, and the room each now lives in (``jaxrl_approx.<room>.<name>``).
_MOVED = {
    **{n: "jaxrl_approx.craft" for n in ("ApproxCraft", "ClearanceCost", "CraftParams", "Deck", "DeckContact",
                                          "EffortCost", "LandingCost", "Pad", "Reference", "RunningCost",
                                          "SmoothnessCost", "TrackingCost", "TrueCraft", "TrueCraftParams", "Waypoints",
                                          "evaluate_series", "io", "metrics", "resample")},
    **{n: "jaxrl_approx.learning" for n in ("CorrectedDynamics", "TimeVaryingBias", "corrected_model")},
    **{n: "jaxrl_approx.pilots" for n in ("ApproxModelPilot", "AutopilotPilot", "DemonstrationPilot", "LearnedPilot",
                                           "ModelFreePilot", "OraclePilot", "approximate_model", "model_free",
                                           "oracle")},
    **{n: "jaxrl_approx.systems" for n in ("AbstractRealSystem", "BudgetExhausted", "Outcome", "RunDirectoryError",
                                            "Trial")},
    "plotting": "jaxrl_approx.report",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return importlib.import_module(f".{name}", __name__)
    from .core._deprecation import moved_attribute

    return moved_attribute(__name__, name, _MOVED)


def __dir__():
    return sorted({*globals(), *_LAZY})
