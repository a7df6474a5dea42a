"""Models and real systems users start from: crude models of third-party environments, written from their
documentation and source, with the environments themselves as real systems.

- :class:`Lander`: Gymnasium's ``LunarLanderContinuous-v3`` (Box2D), with its crash test :func:`hull_touches`,
  :func:`lander_learnable`, the environment that names why an episode ended (:func:`make_lander_env`,
  :class:`LanderEvents`) and :func:`lander_system`;
- :class:`Pendulum`: Gymnasium's ``Pendulum-v1``, and :func:`pendulum_system`.

Gymnasium and Box2D are optional (``pip install -e '.[box2d]'``) and imported only when an environment is made.
"""

from ._lander import Lander as Lander
from ._lander import hull_touches as hull_touches
from ._lander import lander_learnable as lander_learnable
from ._lander import lander_system as lander_system
from ._lander import make_lander_env as make_lander_env
from ._pendulum import Pendulum as Pendulum
from ._pendulum import pendulum_system as pendulum_system


def __getattr__(name):
    # The wrapper subclasses gymnasium.Wrapper, so it loads (with Gymnasium) on first use.
    if name == "LanderEvents":
        from ._lander_gym import LanderEvents

        return LanderEvents
    raise AttributeError(f"module 'jaxrl_approx.envs' has no attribute {name!r}")
