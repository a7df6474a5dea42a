"""Ready-made models and problems (optional extras).

- :class:`MjxModel`: an approximate model from the user's own MJCF XML, stepped by MuJoCo's JAX port
  (MJX), its learnable fields fitted by the learning loop (``pip install 'jaxrl_approx[mujoco]'``);
- :func:`mjx_oracle`: DDP in the true XML's MJX model, and :func:`time_solve`: a solve's compile time and
  microseconds per knot and iteration (for benchmarks).

MuJoCo is imported when a model is built, so ``import jaxrl_approx.envs`` works without it.
"""

from ._mjx import MjxModel as MjxModel
from ._mjx import import_mujoco as import_mujoco
from ._mjx import mjx_parameters as mjx_parameters
from ._oracle import mjx_oracle as mjx_oracle
from ._oracle import time_solve as time_solve
