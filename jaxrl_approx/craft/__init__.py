"""The test bed: the 2D thrust+torque craft (approximate and true models), the deck, the reference,
the costs, the scenario and its configuration, the autopilot, the control-file format (``io``)
and the thesis's criteria (``metrics``)."""

from . import io as io
from . import metrics as metrics
from ._autopilot import Autopilot as Autopilot
from ._autopilot import fly_autopilot as fly_autopilot
from ._costs import ClearanceCost as ClearanceCost
from ._costs import EffortCost as EffortCost
from ._costs import LandingCost as LandingCost
from ._costs import RunningCost as RunningCost
from ._costs import SmoothnessCost as SmoothnessCost
from ._costs import TrackingCost as TrackingCost
from ._craft import CONTROL_NAMES as CONTROL_NAMES
from ._craft import STATE_NAMES as STATE_NAMES
from ._craft import ApproxCraft as ApproxCraft
from ._craft import CraftParams as CraftParams
from ._craft import TrueCraft as TrueCraft
from ._craft import TrueCraftParams as TrueCraftParams
from ._craft import physical_parameters as physical_parameters
from ._deck import LANDING_SPEED_M_S as LANDING_SPEED_M_S
from ._deck import Deck as Deck
from ._deck import DeckContact as DeckContact
from ._deck import Pad as Pad
from ._deck import default_deck as default_deck
from ._deck import default_hull as default_hull
from ._reference import Reference as Reference
from ._reference import Waypoints as Waypoints
from ._reference import default_waypoints as default_waypoints
from ._reference import resample as resample
from ._scenario import Scenario as Scenario
from ._scenario import ScenarioError as ScenarioError
from ._scenario import default_config as default_config
from ._wind import WIND_LEVELS as WIND_LEVELS
from ._wind import GustyCraft as GustyCraft
from ._wind import WindParams as WindParams
from ._wind import WindSample as WindSample
from ._wind import WindyCraft as WindyCraft
from .metrics import evaluate as evaluate
from .metrics import evaluate_series as evaluate_series
