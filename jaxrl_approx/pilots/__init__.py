"""Pilots and the comparison: every way of flying a scenario (the approximate model's plan, the
learned policy, the oracle, model-free search, the autopilot, a demonstration) as pilot objects that
return one result type, [`PilotResult`][jaxrl_approx.pilots.PilotResult], and
[`compare_pilots`][jaxrl_approx.pilots.compare_pilots], which flies a list of them on the real system into a
[`Comparison`][jaxrl_approx.pilots.Comparison] (data; [`jaxrl_approx.report`][jaxrl_approx.report] writes it).
[`KeyboardPilot`][jaxrl_approx.pilots.KeyboardPilot] is a pilot's seat: the true craft flown from the keyboard
(``jaxrl-approx fly``)."""

from ._baselines import approximate_model as approximate_model
from ._baselines import fly_once as fly_once
from ._baselines import knot_basis as knot_basis
from ._baselines import model_free as model_free
from ._baselines import oracle as oracle
from ._baselines import trial_cost as trial_cost
from ._baselines import warm_start as warm_start
from ._compare import Comparison as Comparison
from ._compare import compare_pilots as compare_pilots
from ._compare import evaluate_file as evaluate_file
from ._compare import flight_metrics as flight_metrics
from ._compare import fly_pilots as fly_pilots
from ._keyboard import KEYS as KEYS
from ._keyboard import KeyboardPilot as KeyboardPilot
from ._pilots import ApproxModelPilot as ApproxModelPilot
from ._pilots import AutopilotPilot as AutopilotPilot
from ._pilots import DemonstrationPilot as DemonstrationPilot
from ._pilots import LearnedPilot as LearnedPilot
from ._pilots import ModelFreePilot as ModelFreePilot
from ._pilots import OraclePilot as OraclePilot
from ._pilots import Pilot as Pilot
from ._pilots import default_pilots as default_pilots
from ._ray import RayExecutor as RayExecutor
from ._result import PilotResult as PilotResult
from ._stochastic import HeldOut as HeldOut
from ._stochastic import held_out as held_out
from ._stochastic import sample_average_oracle as sample_average_oracle
from ._sweep import SWEEP_COLUMNS as SWEEP_COLUMNS
from ._sweep import SWEEP_MODES as SWEEP_MODES
from ._sweep import default_sweep_mode as default_sweep_mode
from ._sweep import learn_scenario as learn_scenario
from ._sweep import sweep as sweep
