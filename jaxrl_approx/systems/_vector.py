r"""Gymnasium vector environments for [`GymnasiumSystem`][jaxrl_approx.systems.GymnasiumSystem] (``vector=n``).

A batch of up to ``n`` policies is flown at once, policy ``i`` on sub-environment
``i``. Every batch starts with ``reset(seed=[seed] * n)``, so each episode
starts as the sequential system's would. The vector environment is built with
Gymnasium's ``AutoresetMode.NEXT_STEP``: the step that ends sub-environment
``i``'s episode still returns that episode's last observation, reward and info,
and the episode that Gymnasium starts on the next step (the auto-reset) is never
recorded. Gymnasium is imported here only, when a vector system is built.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def make_vector_env(make_env: Callable, n: int, asynchronous: bool, context: str | None):
    """``n`` copies of ``make_env()`` in an ``AsyncVectorEnv`` (sub-processes) or a ``SyncVectorEnv``."""
    if not callable(make_env) or hasattr(make_env, "step"):
        raise TypeError("with vector=n, pass make_env: a function that builds a fresh environment (for example "
                        "lambda: gymnasium.make('LunarLanderContinuous-v3')), not an environment instance; each of the "
                        "n sub-environments is built by calling it.")
    try:
        from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv
    except ImportError as e:  # pragma: no cover - gymnasium < 1.1 has no autoreset modes
        raise ImportError(f"vector=n needs gymnasium >= 1.1 with vector autoreset modes "
                          f"(pip install 'jaxrl_approx[gym]'): {e}") from None
    fns = [make_env] * n
    mode = AutoresetMode.NEXT_STEP
    vec = (AsyncVectorEnv(fns, context=context, autoreset_mode=mode) if asynchronous
           else SyncVectorEnv(fns, autoreset_mode=mode))
    if vec.metadata.get("autoreset_mode") != mode:  # the loop relies on the last step of an episode being its own
        vec.close()
        raise RuntimeError(f"the vector environment reports autoreset_mode {vec.metadata.get('autoreset_mode')}, "
                           f"expected {mode}.")
    return vec


def unbatch(space, batch) -> list:
    """A vector environment's batched observations as one item per sub-environment."""
    from gymnasium.vector.utils import iterate

    return list(iterate(space, batch))


def batch(vec, actions: list):
    """One action per sub-environment as the vector environment's batched action."""
    from gymnasium.vector.utils import concatenate, create_empty_array

    return concatenate(vec.single_action_space, actions, create_empty_array(vec.single_action_space, len(actions)))


def _item(value):
    return value.item() if isinstance(value, np.generic) else value


def sub_info(infos: dict, i: int) -> dict[str, Any]:
    """Sub-environment ``i``'s info dictionary out of a vector environment's (keys masked by ``_key``)."""
    out = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get(f"_{key}")
        if mask is not None and not bool(mask[i]):
            continue
        out[key] = sub_info(value, i) if isinstance(value, dict) else _item(value[i])
    return out
