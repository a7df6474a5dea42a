r"""A pilot's seat: the true craft flown step by step from the keyboard.

The thesis compared the algorithm with a human flying the game on a joystick.
[`KeyboardPilot`][jaxrl_approx.pilots.KeyboardPilot] is that seat without the window: it holds the keys
that are down, turns them into a control every step, flies the scenario's real
system (the true craft, with its ground and crash test) one step at a time,
and records the controls as a control file that ``jaxrl-approx run
--demonstration`` and ``jaxrl-approx evaluate`` take. The window
([`FlightWindow`][jaxrl_approx.report.plotting.FlightWindow], ``jaxrl-approx fly``)
feeds it key events and calls [`KeyboardPilot.tick`][jaxrl_approx.pilots.KeyboardPilot.tick] in real time.

The keys (matplotlib's key names) fly by wire, as a joystick's stick would:

- ``up`` / ``down``: more / less thrust than the trim while held
  (``1 + boost`` and ``1 - boost`` times it);
- ``left`` / ``right``: tilt to the left / right while held (``tilt_rad``),
  level otherwise; a PD loop on the attitude gives the torque;
- ``w`` / ``s``: trim the thrust up / down by ``trim_step`` of hover, for good;
- ``q`` or ``escape``: stop the flight (the motors are cut for the rest of
  the horizon).

The thrust is divided by ``cos(theta)`` (a tilted craft keeps its lift). The
clock starts at the first flying key. The flight ends at a crash, at the end
of the horizon, or on ``q``; the recorded file has one line per step of the
horizon, the steps after the end holding the motors off.
"""

from __future__ import annotations

import os

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..core import Trajectory
from ..craft import Scenario
from ..craft import io as craft_io

#: What each key does (see the module docstring).
KEYS = {
    "up": "more thrust while held", "down": "less thrust while held", "left": "tilt left while held",
    "right": "tilt right while held", "w": "trim thrust up", "s": "trim thrust down", "q": "stop the flight",
    "escape": "stop the flight",
}
_FLYING_KEYS = ("up", "down", "left", "right", "w", "s")


@eqx.filter_jit
def _step(dynamics, crashed, x, u, t):
    x_next = dynamics(x, u, t)
    return x_next, crashed(x_next)


class KeyboardPilot:
    """The seat (see the module docstring): keys in, one real step per [`tick`][jaxrl_approx.pilots.KeyboardPilot.tick],
    a control file out.

    Args:
        scenario: the scenario flown (its real system, start state, horizon and control box).
        tilt_rad: the attitude held while ``left`` or ``right`` is down.
        boost: the fraction of the trim added (``up``) or taken away (``down``).
        trim_step: the step of ``w`` / ``s``, as a fraction of the model's hover thrust.
        attitude_gains: ``(kp, kd)`` of the attitude loop, per second squared and per second.

    Attributes:
        status: ``"waiting"`` (for the first key), ``"flying"``, ``"crashed"``,
            ``"finished"`` (the horizon is flown) or ``"stopped"`` (``q``).
        step: control steps flown.

    Examples:
        >>> seat = KeyboardPilot(Scenario.from_config({"horizon": 20}))
        >>> seat.press("up")
        >>> while seat.tick():
        ...     pass
        >>> seat.status, seat.step, seat.controls().shape
        ('finished', 20, (20, 2))
    """

    def __init__(self, scenario: Scenario, *, tilt_rad: float = 0.35, boost: float = 0.4, trim_step: float = 0.02,
                 attitude_gains: tuple[float, float] = (9.0, 4.8)):
        self.scenario = scenario
        system = scenario.real_system()
        self._dynamics, self._crashed = system.dynamics, system.crashed
        self.lower, self.upper = np.asarray(scenario.lower, float), np.asarray(scenario.upper, float)
        self.hover_N = float(np.asarray(scenario.approx.params.hover_control)[0])
        self.inertia = float(scenario.approx.params.inertia_kg_m2)
        self.tilt_rad, self.boost, self.trim_step = float(tilt_rad), float(boost), float(trim_step)
        self.kp, self.kd = (float(g) for g in attitude_gains)
        self.trim_N = self.hover_N
        self.held: set[str] = set()
        self.status = "waiting"
        self.xs = [np.asarray(scenario.x0, float)]
        self.us: list[np.ndarray] = []

    def warm_up(self) -> None:
        """Compile the step now rather than at the first key (seconds): the window does it once it knows it can
        open, so that ``fly`` with no display says so at once."""
        _step(self._dynamics, self._crashed, jnp.asarray(self.xs[0]), jnp.asarray(self.lower), jnp.asarray(0))

    # -- keys ---------------------------------------------------------------
    def press(self, key: str | None) -> None:
        """A key went down (matplotlib's name for it: ``"up"``, ``"w"``...); unknown keys are ignored."""
        if key in ("q", "escape"):
            if self.status in ("waiting", "flying"):
                self.status = "stopped"
            return
        if key not in _FLYING_KEYS:
            return
        if key in ("w", "s"):
            self.trim_N += (1 if key == "w" else -1) * self.trim_step * self.hover_N
        self.held.add(key)
        if self.status == "waiting":
            self.status = "flying"

    def release(self, key: str | None) -> None:
        """A key came up."""
        self.held.discard(key)

    # -- flying -------------------------------------------------------------
    @property
    def step(self) -> int:
        return len(self.us)

    @property
    def state(self) -> np.ndarray:
        """The craft's state now ``(x, y, theta, vx, vy, omega)``."""
        return self.xs[-1]

    @property
    def running(self) -> bool:
        """Whether the flight goes on (waiting for the first key, or flying)."""
        return self.status in ("waiting", "flying")

    def control(self) -> np.ndarray:
        """The control the keys held now ask for, in the actuator box: ``(thrust_N, torque_N_m)``."""
        x = self.state
        lift = 1.0 + self.boost * (("up" in self.held) - ("down" in self.held))
        thrust = self.trim_N * lift / max(float(np.cos(x[2])), 0.5)
        target = self.tilt_rad * (("left" in self.held) - ("right" in self.held))
        torque = self.inertia * (self.kp * (target - x[2]) - self.kd * x[5])
        return np.clip(np.array([thrust, torque]), self.lower, self.upper)

    def tick(self) -> bool:
        """Fly one control step when flying; return [`running`][jaxrl_approx.pilots.KeyboardPilot.running]."""
        if self.status != "flying":
            return self.running
        u = self.control()
        x_next, crashed = _step(self._dynamics, self._crashed, jnp.asarray(self.state), jnp.asarray(u),
                                  jnp.asarray(self.step))
        self.us.append(u)
        self.xs.append(np.asarray(x_next, float))
        if bool(crashed):
            self.status = "crashed"
        elif self.step >= self.scenario.horizon:
            self.status = "finished"
        return self.running

    # -- the record ---------------------------------------------------------
    def controls(self) -> np.ndarray:
        """The controls ``(H, 2)`` of the whole horizon: those flown, then the motors off."""
        rest = np.clip(np.zeros((self.scenario.horizon - self.step, 2)), self.lower, self.upper)
        flown = np.asarray(self.us, float).reshape(-1, 2)
        return np.concatenate([flown, rest])

    def flight(self) -> Trajectory:
        """The states and controls flown so far (up to the crash, the stop or the horizon's end)."""
        return Trajectory(xs=np.stack(self.xs), us=np.asarray(self.us, float).reshape(-1, 2))

    def write(self, path: str | os.PathLike):
        """Write [`controls`][jaxrl_approx.pilots.KeyboardPilot.controls] as a control file
        (``time_s thrust_N torque_N_m``); return its path."""
        return craft_io.write_controls(path, self.controls(), self.scenario.dt_s)
