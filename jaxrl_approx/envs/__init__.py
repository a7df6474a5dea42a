"""Models, problems and real systems users start from (optional extras).

- [`MjxModel`][jaxrl_approx.envs.MjxModel]: an approximate model from the user's own MJCF XML, stepped by MuJoCo's JAX
  port (MJX), its learnable fields fitted by the learning loop (``pip install 'jaxrl_approx[mujoco]'``);
  [`mjx_oracle`][jaxrl_approx.envs.mjx_oracle]: DDP in the true XML's MJX model, and
  [`time_solve`][jaxrl_approx.envs.time_solve]: a solve's compile time and microseconds per knot and iteration (for
  benchmarks). MuJoCo is imported when a model is built.
- [`Lander`][jaxrl_approx.envs.Lander]: Gymnasium's ``LunarLanderContinuous-v3`` (Box2D), with its crash test
  [`hull_touches`][jaxrl_approx.envs.hull_touches], [`lander_learnable`][jaxrl_approx.envs.lander_learnable], the
  environment that names why an episode ended ([`make_lander_env`][jaxrl_approx.envs.make_lander_env], ``LanderEvents``)
  and [`lander_system`][jaxrl_approx.envs.lander_system];
- [`Pendulum`][jaxrl_approx.envs.Pendulum]: Gymnasium's ``Pendulum-v1``, and
    [`pendulum_system`][jaxrl_approx.envs.pendulum_system];
- ``SWINGUPS``: dm_control's ``cartpole``, ``pendulum`` and ``acrobot`` swing-ups as
  [`SwingUp`][jaxrl_approx.envs.SwingUp] problems (crude textbook models
  [`TextbookCartPole`][jaxrl_approx.envs.TextbookCartPole], [`TextbookPendulum`][jaxrl_approx.envs.TextbookPendulum],
  [`TextbookAcrobot`][jaxrl_approx.envs.TextbookAcrobot], 20-30 % off; the task's cost; its success test; its
  ``DmControlSystem``), and ``MUJOCO_TASKS``: those and Gymnasium's ``InvertedPendulum-v5`` balance
  ([`INVERTED_PENDULUM`][jaxrl_approx.envs.INVERTED_PENDULUM]).

Gymnasium and Box2D are optional (``pip install -e '.[box2d]'``) and imported only when an environment is made.
"""

from ._lander import Lander as Lander
from ._lander import hull_touches as hull_touches
from ._lander import lander_learnable as lander_learnable
from ._lander import lander_system as lander_system
from ._lander import make_lander_env as make_lander_env
from ._mjx import MjxModel as MjxModel
from ._mjx import edited_mjmodel as edited_mjmodel
from ._mjx import import_mujoco as import_mujoco
from ._mjx import mjx_parameters as mjx_parameters
from ._oracle import mjx_oracle as mjx_oracle
from ._oracle import time_solve as time_solve
from ._pendulum import Pendulum as Pendulum
from ._pendulum import pendulum_system as pendulum_system
from ._swingup import INVERTED_PENDULUM as INVERTED_PENDULUM
from ._swingup import MUJOCO_TASKS as MUJOCO_TASKS
from ._swingup import SWINGUPS as SWINGUPS
from ._swingup import LazyModel as LazyModel
from ._swingup import SwingUp as SwingUp
from ._swingup import TextbookAcrobot as TextbookAcrobot
from ._swingup import TextbookCartPole as TextbookCartPole
from ._swingup import TextbookPendulum as TextbookPendulum


def __getattr__(name):
    # The wrapper subclasses gymnasium.Wrapper, so it loads (with Gymnasium) on first use.
    if name == "LanderEvents":
        from ._lander_gym import LanderEvents

        return LanderEvents
    raise AttributeError(f"module 'jaxrl_approx.envs' has no attribute {name!r}")
