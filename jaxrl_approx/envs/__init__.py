"""Ready-made models and problems (optional extras).

- :class:`MjxModel`: an approximate model from the user's own MJCF XML, stepped by MuJoCo's JAX port
  (MJX), its learnable fields fitted by the learning loop (``pip install 'jaxrl_approx[mujoco]'``);
- :func:`mjx_oracle` and :func:`time_ddp`: DDP in the true XML's MJX model, for benchmarks.

MuJoCo is imported when a model is built, so ``import jaxrl_approx.envs`` works without it.
"""

from ._mjx import MjxModel as MjxModel
from ._mjx import import_mujoco as import_mujoco
from ._mjx import mjx_parameters as mjx_parameters
