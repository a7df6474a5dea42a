"""The core: trajectories, the affine feedback policy, the one simulation loop, the objective and the
control problem. Every other room builds on this one; it imports none.

The argument checks :func:`check_int` and :func:`check_real` are here for code that extends the package (a
real system, a learning part): they raise the package's errors, which name the argument and the fix. The
plumbing the rooms share (atomic files, checksums, fingerprints, memory and signal guards, the lockstep
batcher) lives in the private modules ``_files``, ``_resources``, ``_signals``, ``_lockstep`` and ``_checks``.
"""

from ._checks import check_int as check_int
from ._checks import check_real as check_real
from ._objective import trajectory_cost as trajectory_cost
from ._problem import ControlProblem as ControlProblem
from ._resources import ResourceError as ResourceError
from ._rollout import Dynamics as Dynamics
from ._rollout import clip_control as clip_control
from ._rollout import rollout as rollout
from ._rollout import rollout_policies as rollout_policies
from ._rollout import rollout_policy as rollout_policy
from ._rollout import simulate as simulate
from ._signals import Interrupted as Interrupted
from ._trajectory import Policy as Policy
from ._trajectory import Trajectory as Trajectory

# Plumbing that ``jaxrl_approx.core`` exported before; it still resolves, with a DeprecationWarning.
_MOVED = {
    **{n: "jaxrl_approx.core._checks" for n in ("check_key", "check_keys", "check_learnable", "learnable_leaves")},
    "warn_if_float32": "jaxrl_approx.core._dtype",
    **{n: "jaxrl_approx.core._files" for n in ("atomic_write_bytes", "atomic_write_json", "atomic_write_text",
                                                "fingerprint", "json_checksum", "json_value", "remove_orphans",
                                                "sha256_hex")},
    **{n: "jaxrl_approx.core._lockstep" for n in ("Lockstep", "batchable", "run_workers", "vmapped")},
    **{n: "jaxrl_approx.core._resources" for n in ("check_ddp_memory", "check_memory", "check_trials_memory",
                                                    "ddp_bytes")},
    **{n: "jaxrl_approx.core._signals" for n in ("check_interrupt", "hold_signals", "pending_interrupt",
                                                  "stop_on_signals")},
}


def __getattr__(name):
    from ._deprecation import moved_attribute

    return moved_attribute(__name__, name, _MOVED)
