"""Real systems and trial accounting: the protocol (JAX, black box, Gymnasium, dm_control, MuJoCo), the
one trial recorder that runs, counts and stores every real trial, run directories and progress meters.
The MuJoCo adapters import MuJoCo and dm_control only when one is built (``jaxrl_approx[mujoco]``)."""

from ._mujoco import DmControlSystem as DmControlSystem
from ._mujoco import MujocoSystem as MujocoSystem
from ._mujoco import qpos_qvel as qpos_qvel
from ._progress import AbstractProgressMeter as AbstractProgressMeter
from ._progress import NoProgressMeter as NoProgressMeter
from ._progress import TextProgressMeter as TextProgressMeter
from ._progress import TqdmProgressMeter as TqdmProgressMeter
from ._progress import progress_meter as progress_meter
from ._recorder import BudgetExhausted as BudgetExhausted
from ._recorder import StartDriftError as StartDriftError
from ._recorder import Trial as Trial
from ._recorder import TrialRecorder as TrialRecorder
from ._recorder import controller_digest as controller_digest
from ._recorder import trial_curve as trial_curve
from ._rundir import RunDirectory as RunDirectory
from ._rundir import RunDirectoryError as RunDirectoryError
from ._rundir import lock_folder as lock_folder
from ._systems import EVENTS as EVENTS
from ._systems import AbstractEpisodeController as AbstractEpisodeController
from ._systems import AbstractRandomDynamics as AbstractRandomDynamics
from ._systems import AbstractRealSystem as AbstractRealSystem
from ._systems import BlackBoxSystem as BlackBoxSystem
from ._systems import GymnasiumSystem as GymnasiumSystem
from ._systems import JaxSystem as JaxSystem
from ._systems import Outcome as Outcome
from ._systems import StepTimeout as StepTimeout
from ._systems import StopOnCrash as StopOnCrash
from ._systems import stack_policies as stack_policies
