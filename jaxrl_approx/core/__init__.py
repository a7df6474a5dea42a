"""The core: trajectories, the affine feedback policy, the one simulation loop, the objective,
the control problem, the argument and resource checks, and atomic files. Every other room builds
on this one; it imports none.
"""

from ._checks import check_int as check_int
from ._checks import check_key as check_key
from ._checks import check_keys as check_keys
from ._checks import check_learnable as check_learnable
from ._checks import check_real as check_real
from ._checks import learnable_leaves as learnable_leaves
from ._dtype import warn_if_float32 as warn_if_float32
from ._files import atomic_write_bytes as atomic_write_bytes
from ._files import atomic_write_json as atomic_write_json
from ._files import atomic_write_text as atomic_write_text
from ._files import fingerprint as fingerprint
from ._files import json_checksum as json_checksum
from ._files import json_value as json_value
from ._files import remove_orphans as remove_orphans
from ._files import sha256_hex as sha256_hex
from ._lockstep import Lockstep as Lockstep
from ._lockstep import batchable as batchable
from ._lockstep import run_workers as run_workers
from ._lockstep import vmapped as vmapped
from ._objective import trajectory_cost as trajectory_cost
from ._problem import ControlProblem as ControlProblem
from ._resources import ResourceError as ResourceError
from ._resources import check_ddp_memory as check_ddp_memory
from ._resources import check_memory as check_memory
from ._resources import check_trials_memory as check_trials_memory
from ._resources import ddp_bytes as ddp_bytes
from ._rollout import Dynamics as Dynamics
from ._rollout import clip_control as clip_control
from ._rollout import rollout as rollout
from ._rollout import rollout_policies as rollout_policies
from ._rollout import rollout_policy as rollout_policy
from ._rollout import simulate as simulate
from ._signals import Interrupted as Interrupted
from ._signals import check_interrupt as check_interrupt
from ._signals import hold_signals as hold_signals
from ._signals import pending_interrupt as pending_interrupt
from ._signals import stop_on_signals as stop_on_signals
from ._trajectory import Policy as Policy
from ._trajectory import Trajectory as Trajectory
