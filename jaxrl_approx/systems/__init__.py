"""Real systems and trial accounting: the protocol (JAX, black box, Gymnasium), the one trial
recorder that runs, counts and stores every real trial, run directories and progress meters."""

from ._systems import AbstractRealSystem as AbstractRealSystem
from ._systems import BlackBoxSystem as BlackBoxSystem
from ._systems import GymnasiumSystem as GymnasiumSystem
from ._systems import JaxSystem as JaxSystem
from ._systems import Outcome as Outcome
from ._systems import StopOnCrash as StopOnCrash
from ._systems import stack_policies as stack_policies
from ._trials import BudgetExhausted as BudgetExhausted
from ._trials import RunDirectoryError as RunDirectoryError
from ._trials import Trial as Trial
from ._trials import TrialRecorder as TrialRecorder
