"""The lander environment's wrapper that names why an episode ended (imports Gymnasium: loaded only when an
environment is made, [`make_lander_env`][jaxrl_approx.envs.make_lander_env])."""

from __future__ import annotations

import gymnasium as gym


class LanderEvents(gym.Wrapper):
    """Names why an episode terminated, from the environment's own state, in ``info["event"]``: ``crash``
    (``game_over``, off the screen, or still awake), ``success`` (at rest between the flags), ``at_rest``
    (at rest elsewhere).

    Args:
        env: ``LunarLanderContinuous-v3`` (or ``LunarLander-v3``).
        x_unit_m: metres per unit of the observation's ``x``, the half width of the screen
            (``Lander.X_M``), which places the pad's flags in observation units.
    """

    def __init__(self, env, *, x_unit_m: float):
        super().__init__(env)
        self.x_unit_m = x_unit_m

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated:
            env = self.env.unwrapped
            pad = [(h - self.x_unit_m) / self.x_unit_m for h in (env.helipad_x1, env.helipad_x2)]
            if env.game_over or abs(obs[0]) >= 1.0 or env.lander.awake:
                event = "crash"
            else:
                event = "success" if pad[0] <= obs[0] <= pad[1] else "at_rest"
            info = {**info, "event": event}
        return obs, reward, terminated, truncated, info
