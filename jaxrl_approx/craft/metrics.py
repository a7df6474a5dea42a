r"""The thesis's evaluation criteria (chapter 5) for one recorded flight.

A flight is a [`Trajectory`][jaxrl_approx.core.Trajectory] on the control grid of a
[`Scenario`][jaxrl_approx.craft.Scenario]: states ``xs (K+1, 6)`` at ``t_k = k dt_s``,
``k = 0..K``, state ``(x, y, theta, vx, vy, omega)``, and the executed controls
``us (K, 2)`` = ``(thrust_N, torque_N_m)`` held over ``[t_k, t_{k+1})``. ``us``
may be ``None`` (a state log with unknown controls): the two work criteria are
then ``nan``. ``K`` need not equal the scenario's horizon: past its end the
reference holds still at its last point ([`resample`][jaxrl_approx.craft.resample]).

Events (thresholds are keyword arguments of [`evaluate`][jaxrl_approx.craft.evaluate]; defaults in
brackets). "Height" is the centre of mass's height above its resting height on
a pad (``Deck.resting_xy``); "over a pad" means ``|x - pad.x_m| <= half_width_m``.

- *On a pad*: over the pad and height ``<= pad_height_m`` [1.0 m].
- *Lift-off* ``k_lift``: the first sample not on the start pad.
- *Arrival* ``k_arr``: the first sample at or after lift-off that is on the
  landing pad.
- *Contact*: hull clearance (``Deck.clearance``) ``<= contact_tol_m``
  [0.1 m].
- *Touchdown* ``k_td``: the first sample at or after lift-off over the landing
  pad in contact with it, if the vertical speed there is
  ``|vy| <= landing_speed_m_s`` [1.5 m/s, ``LANDING_SPEED_M_S``, the same
  threshold as the real system's [`DeckContact`][jaxrl_approx.craft.DeckContact]]. A faster
  first contact is a crash, not a touchdown. The pure true simulator has no
  ground reaction (the real system adds one), so whatever is recorded after
  touchdown is ignored: the *flight* is samples ``0..k_end``
  with ``k_end = k_td``, or ``K`` if the craft never touches down.
- *Crash* ``k_crash``: the first sample with hull clearance ``< 0``, where the
  real system's crash test (``Deck.collides``) ends the trial and holds the
  state; the flight ends there too (``k_end = k_crash`` when it comes first),
  so a crashed trial's full record and the record cut at the crash
  ([`flight`][jaxrl_approx.pilots.PilotResult.flight]) get the same criteria.

Criteria (the keys of [`evaluate`][jaxrl_approx.craft.evaluate]'s dict, all over the flight):

- ``stop_error`` (bool): the speed ``|v_k|`` falls below ``stop_speed_m_s``
  [0.05 m/s] at some ``k_lift <= k < k_arr`` (``k_arr = k_end + 1`` if the
  craft never arrives); also ``True`` if it never leaves the start pad.
- ``collision`` (bool): the hull goes below the deck surface (clearance
  ``< 0``) at a recorded sample or at any of ``collision_substeps - 1`` [7]
  states linearly interpolated between consecutive samples, except where it
  is over a pad (start or landing) with ``|vy| <= landing_speed_m_s``: a gentle
  landing is not a collision. A first contact with the landing pad faster
  than that (a crash landing) is one.
- ``deviation_mean_m``, ``deviation_max_m`` (m): mean and largest of
  ``|p_k - p_ref[k]|``, ``p = (x, y)``.
- ``mean_jerk_m_s3`` (m/s^3): mean over the flight of
  ``|p_{k+3} - 3 p_{k+2} + 3 p_{k+1} - p_k| / dt^3``, the third difference of
  position, a second-order estimate of the jerk at ``t_k + 1.5 dt``
  (``nan`` for a flight shorter than 3 steps).
- ``work_thrust_J``, ``work_torque_J`` (J): net mechanical work
  ``sum_k P_k dt`` of the commanded thrust and torque, with powers
  ``P_thrust = T_k b(theta_k) . v_k``, ``b(theta) = (-sin theta, cos theta)``,
  and ``P_torque = tau_k omega_k`` taken at the start of each step. The energy
  spent, ``sum_k |P_k| dt``, and the per-step series are in
  [`evaluate_series`][jaxrl_approx.craft.evaluate_series].
- ``duration_s`` (s): ``k_end dt``, the time of touchdown or crash (or the record's
  length).
- ``length_m`` (m): path length ``sum_{k < k_end} |p_{k+1} - p_k|``.
- ``theta_std_rad``, ``omega_std_rad_s``: population standard deviation of
  ``theta`` and ``omega``.
- ``landing_error_m`` (m): ``|p_{k_end} - Deck.landing_xy|``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..core import check_int
from ._deck import LANDING_SPEED_M_S
from ._reference import resample

METRIC_KEYS = (
    "stop_error",
    "collision",
    "deviation_mean_m",
    "deviation_max_m",
    "mean_jerk_m_s3",
    "work_thrust_J",
    "work_torque_J",
    "duration_s",
    "length_m",
    "theta_std_rad",
    "omega_std_rad_s",
    "landing_error_m",
)


@dataclasses.dataclass(frozen=True)
class Thresholds:
    """Event thresholds used by [`evaluate`][jaxrl_approx.craft.evaluate] (see the module docstring).

    Attributes:
        stop_speed_m_s: below this speed the craft counts as stopped.
        pad_height_m: height above resting on a pad that still counts as on it.
        contact_tol_m: hull clearance at or below which the hull touches the deck.
        landing_speed_m_s: largest vertical speed of a gentle touchdown.
        collision_substeps: states checked per step for collisions (>= 1).
    """

    stop_speed_m_s: float = 0.05
    pad_height_m: float = 1.0
    contact_tol_m: float = 0.1
    landing_speed_m_s: float = LANDING_SPEED_M_S
    collision_substeps: int = 8

    def __post_init__(self):
        for name in ("stop_speed_m_s", "pad_height_m", "landing_speed_m_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite positive number, got {v!r}.")
        if not (np.isfinite(self.contact_tol_m) and self.contact_tol_m >= 0):
            raise ValueError(f"contact_tol_m must be finite and >= 0, got {self.contact_tol_m!r}.")
        check_int(self.collision_substeps, "collision_substeps")


@dataclasses.dataclass(frozen=True, eq=False)
class FlightSeries:
    """Per-sample and per-step series of one evaluated flight (numpy arrays).

    Sample series have ``k_end + 1`` entries at ``time_s``; per-step series have
    ``k_end`` entries at ``step_time_s`` (the start of each step); the jerk has
    ``k_end - 2`` entries at ``jerk_time_s``.

    Attributes:
        time_s: sample times ``k dt``.
        x_m, y_m, theta_rad, vx_m_s, vy_m_s, omega_rad_s: the state.
        speed_m_s: ``|v|``.
        deviation_m: distance from the reference position.
        clearance_m: hull clearance from the deck.
        step_time_s: start time of each step.
        work_thrust_J, work_torque_J: work per step ``P_k dt`` (nan without controls).
        jerk_time_s: ``t_k + 1.5 dt``; jerk_m_s3: jerk magnitude there.
        lift_index: lift-off sample (``None`` if it never leaves the start pad).
        arrival_index: first sample on the landing pad (``None`` if never).
        touchdown_index: gentle touchdown sample (``None`` if it never lands).
        end_index: last sample of the flight, ``k_end``.
        dt_s: control step.
    """

    time_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    theta_rad: np.ndarray
    vx_m_s: np.ndarray
    vy_m_s: np.ndarray
    omega_rad_s: np.ndarray
    speed_m_s: np.ndarray
    deviation_m: np.ndarray
    clearance_m: np.ndarray
    step_time_s: np.ndarray
    work_thrust_J: np.ndarray
    work_torque_J: np.ndarray
    jerk_time_s: np.ndarray
    jerk_m_s3: np.ndarray
    lift_index: int | None
    arrival_index: int | None
    touchdown_index: int | None
    end_index: int
    dt_s: float

    @property
    def landed(self) -> bool:
        """Whether the flight ended in a gentle touchdown on the landing pad."""
        return self.touchdown_index is not None

    @property
    def energy_thrust_J(self) -> float:
        """Energy spent by the thrust, ``sum_k |P_k| dt`` (J)."""
        return float(np.sum(np.abs(self.work_thrust_J)))

    @property
    def energy_torque_J(self) -> float:
        """Energy spent by the torque, ``sum_k |P_k| dt`` (J)."""
        return float(np.sum(np.abs(self.work_torque_J)))


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """The criteria of one flight (fields as in ``METRIC_KEYS``) and its series."""

    stop_error: bool
    collision: bool
    deviation_mean_m: float
    deviation_max_m: float
    mean_jerk_m_s3: float
    work_thrust_J: float
    work_torque_J: float
    duration_s: float
    length_m: float
    theta_std_rad: float
    omega_std_rad_s: float
    landing_error_m: float
    series: FlightSeries = dataclasses.field(repr=False, compare=False)

    def as_dict(self) -> dict[str, Any]:
        """The criteria as a plain dict of Python bools and floats."""
        return {k: getattr(self, k) for k in METRIC_KEYS}


def _states_and_controls(trajectory) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        xs, us = trajectory.xs, trajectory.us
    except AttributeError:
        raise TypeError(
            f"trajectory must be a Trajectory (with .xs and .us), got {type(trajectory).__name__}; "
            "for a state log use Trajectory(xs=xs, us=None)."
        ) from None
    xs = np.asarray(xs, dtype=np.float64)
    if xs.ndim != 2 or xs.shape[1] != 6 or xs.shape[0] < 2:
        raise ValueError(
            f"trajectory.xs must have shape (K+1 >= 2, 6) (x, y, theta, vx, vy, omega), got {xs.shape}."
        )
    if not np.all(np.isfinite(xs)):
        k = int(np.argmin(np.all(np.isfinite(xs), axis=1)))
        raise ValueError(f"trajectory.xs is not finite at sample {k}; a diverged flight cannot be evaluated.")
    if us is not None:
        us = np.asarray(us, dtype=np.float64)
        if us.shape != (xs.shape[0] - 1, 2):
            raise ValueError(
                f"trajectory.us must have shape ({xs.shape[0] - 1}, 2) to match trajectory.xs {xs.shape}, "
                f"got {us.shape}; pass us=None if the controls are unknown."
            )
    return xs, us


def _first(mask: np.ndarray, start: int = 0) -> int | None:
    idx = np.flatnonzero(mask[start:])
    return None if idx.size == 0 else int(idx[0]) + start


def _over(pad, x: np.ndarray) -> np.ndarray:
    return np.abs(x - pad.x_m) <= pad.half_width_m


def _analyse(trajectory, scenario, th: Thresholds):
    """The flight's series, plus the dense collision samples ``(dense, clearance)``."""
    xs, us = _states_and_controls(trajectory)
    deck, dt = scenario.deck, scenario.dt_s
    K = xs.shape[0] - 1
    p, theta, v, omega = xs[:, :2], xs[:, 2], xs[:, 3:5], xs[:, 5]

    start_rest = np.asarray(deck.start_xy, dtype=np.float64)
    land_rest = np.asarray(deck.landing_xy, dtype=np.float64)
    on_start = _over(deck.start_pad, p[:, 0]) & (p[:, 1] - start_rest[1] <= th.pad_height_m)
    on_land = _over(deck.landing_pad, p[:, 0]) & (p[:, 1] - land_rest[1] <= th.pad_height_m)

    # Hull clearance at the samples and at states interpolated between them.
    n_sub = th.collision_substeps
    s = (np.arange(n_sub) / n_sub)[None, :, None]
    dense = (xs[:-1, None, :] * (1.0 - s) + xs[1:, None, :] * s).reshape(-1, 6)
    dense = np.concatenate([dense, xs[-1:]], axis=0)
    # Padded to a power of two so that flights of similar length share one compilation.
    n_pad = max(256, 1 << (dense.shape[0] - 1).bit_length())
    padded = np.concatenate([dense, np.repeat(dense[-1:], n_pad - dense.shape[0], axis=0)], axis=0)
    dense_clear = np.asarray(deck.clearances(jnp.asarray(padded)), dtype=np.float64)[: dense.shape[0]]
    clear = dense_clear[::n_sub]

    lift = _first(~on_start)
    touchdown, hard_landing = None, False
    if lift is not None:
        contact = _first(_over(deck.landing_pad, p[:, 0]) & (clear <= th.contact_tol_m), lift)
        if contact is not None:
            if abs(v[contact, 1]) <= th.landing_speed_m_s:
                touchdown = contact
            else:
                hard_landing = True
    crash = _first(clear < 0.0)  # the real system's crash test (deck.collides) ends the trial there
    end = min(k for k in (K, touchdown, crash) if k is not None)
    arrival = None if lift is None else _first(on_land[: end + 1], lift)

    ref = resample(scenario.waypoints, dt, K)
    deviation = np.linalg.norm(p - np.asarray(ref.xy, dtype=np.float64), axis=1)

    if us is None:
        w_thrust = np.full(K, np.nan)
        w_torque = np.full(K, np.nan)
    else:
        b = np.stack([-np.sin(theta[:-1]), np.cos(theta[:-1])], axis=1)
        w_thrust = us[:, 0] * np.sum(b * v[:-1], axis=1) * dt
        w_torque = us[:, 1] * omega[:-1] * dt

    pf = p[: end + 1]
    jerk = np.linalg.norm(pf[3:] - 3.0 * pf[2:-1] + 3.0 * pf[1:-2] - pf[:-3], axis=1) / dt**3
    t = np.arange(K + 1) * dt
    sl = slice(0, end + 1)
    return FlightSeries(
        time_s=t[sl], x_m=p[sl, 0], y_m=p[sl, 1], theta_rad=theta[sl], vx_m_s=v[sl, 0], vy_m_s=v[sl, 1],
        omega_rad_s=omega[sl], speed_m_s=np.linalg.norm(v[sl], axis=1), deviation_m=deviation[sl],
        clearance_m=clear[sl], step_time_s=t[:end], work_thrust_J=w_thrust[:end], work_torque_J=w_torque[:end],
        jerk_time_s=t[: max(end - 2, 0)] + 1.5 * dt, jerk_m_s3=jerk,
        lift_index=lift, arrival_index=arrival, touchdown_index=touchdown, end_index=end, dt_s=dt,
    ), dense, dense_clear, hard_landing


def evaluate_series(trajectory, scenario, **thresholds) -> FlightSeries:
    """Per-sample and per-step series of a flight, truncated at touchdown.

    Args:
        trajectory: the recorded flight (``us`` may be ``None``).
        scenario: the scenario it flew (deck, reference, ``dt_s``).
        **thresholds: overrides of ``Thresholds`` fields.

    Returns:
        A ``FlightSeries``.
    """
    return _analyse(trajectory, scenario, Thresholds(**thresholds))[0]


def _collision(series: FlightSeries, dense, dense_clear, deck, th: Thresholds) -> bool:
    n = series.end_index * th.collision_substeps + 1
    d, c = dense[:n], dense_clear[:n]
    excused = (_over(deck.start_pad, d[:, 0]) | _over(deck.landing_pad, d[:, 0])) & (
        np.abs(d[:, 4]) <= th.landing_speed_m_s
    )
    return bool(np.any((c < 0.0) & ~excused))


def evaluate_flight(trajectory, scenario, **thresholds) -> Evaluation:
    """The chapter-5 criteria of a flight, with its series.

    Args:
        trajectory: the recorded flight, a [`Trajectory`][jaxrl_approx.core.Trajectory]
            (``us`` may be ``None`` for a state log; the work criteria are then ``nan``).
        scenario: the scenario it flew.
        **thresholds: overrides of ``Thresholds`` fields.

    Returns:
        An ``Evaluation``; ``.as_dict()`` gives [`evaluate`][jaxrl_approx.craft.evaluate]'s dict.
    """
    th = Thresholds(**thresholds)
    sr, dense, dense_clear, hard_landing = _analyse(trajectory, scenario, th)
    land_rest = np.asarray(scenario.deck.landing_xy, dtype=np.float64)
    k_end = sr.end_index
    if sr.lift_index is None:
        stop = True
    else:
        k_arr = k_end + 1 if sr.arrival_index is None else sr.arrival_index
        stop = bool(np.any(sr.speed_m_s[sr.lift_index:k_arr] < th.stop_speed_m_s))
    p = np.stack([sr.x_m, sr.y_m], axis=1)
    return Evaluation(
        stop_error=stop,
        collision=hard_landing or _collision(sr, dense, dense_clear, scenario.deck, th),
        deviation_mean_m=float(np.mean(sr.deviation_m)),
        deviation_max_m=float(np.max(sr.deviation_m)),
        mean_jerk_m_s3=float(np.mean(sr.jerk_m_s3)) if sr.jerk_m_s3.size else float("nan"),
        work_thrust_J=float(np.sum(sr.work_thrust_J)),
        work_torque_J=float(np.sum(sr.work_torque_J)),
        duration_s=float(k_end * sr.dt_s),
        length_m=float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))),
        theta_std_rad=float(np.std(sr.theta_rad)),
        omega_std_rad_s=float(np.std(sr.omega_rad_s)),
        landing_error_m=float(np.linalg.norm(p[-1] - land_rest)),
        series=sr,
    )


def evaluate(trajectory, scenario, **thresholds) -> dict[str, Any]:
    """The chapter-5 criteria of a flight as a plain dict (keys: ``METRIC_KEYS``).

    Args:
        trajectory: the recorded flight, ``xs (K+1, 6)`` and ``us (K, 2)`` or ``None``.
        scenario: the scenario it flew.
        **thresholds: overrides of ``Thresholds`` fields, e.g. ``stop_speed_m_s=0.1``.

    Returns:
        ``{"stop_error": bool, "collision": bool, "deviation_mean_m": float, ...}``
        as defined in the module docstring.
    """
    return evaluate_flight(trajectory, scenario, **thresholds).as_dict()
