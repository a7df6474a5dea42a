r"""Scenarios: craft, true craft, deck, reference, costs, start state and horizon.

A [`Scenario`][jaxrl_approx.craft.Scenario] is built from a plain configuration (nested dicts of
numbers, the same shape as a TOML or JSON scenario file)::

    name = "default"
    horizon = 600            # optional: default round(duration / dt_s)
    [craft]                  # CraftParams: the approximate model
    [true_craft]             # TrueCraftParams: the real craft (mismatch = ...)
    [deck]                   # vertices = [[x, y], ...], start_pad / landing_pad = {x_m, half_width_m}, hull
    [waypoints]              # t_s = [...], xy_m = [[x, y], ...]
    [costs.tracking] [costs.effort] [costs.smoothness] [costs.clearance] [costs.landing]
    [wind]                   # level = "none" | "light" | "moderate" | "strong", and any WindParams value
    start = [x, y, theta, vx, vy, omega]   # optional: default at rest on the start pad

Sections and keys that are left out take the defaults of [`default_config`][jaxrl_approx.craft.default_config];
an unknown key is an error that names it, and so is a value out of range
(``RULES``: finite, positive masses and steps, non-negative weights of the
right length, saturation in (0, 1]), a craft that cannot hover within its
thrust limit (the model's, and the real one's at its mismatch and saturation),
a waypoint inside the terrain, or a horizon whose DDP arrays would not fit in
memory (checked before anything is allocated). The ``[wind]`` section's values
default to those of its ``level`` (``WIND_LEVELS``);
with any wind or noise the real system is random, one ``jax.random`` key per
trial ([`Scenario.real_system`][jaxrl_approx.craft.Scenario.real_system]); at level ``none`` it is exactly the
deterministic true craft. [`Scenario.variant`][jaxrl_approx.craft.Scenario.variant] builds a
variant from Python with the same keys, for example
``Scenario.default().variant(true_craft={"mismatch": 0.5})``.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import tomllib
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..core import ControlProblem, ResourceError, check_int, check_real
from ..core._resources import check_ddp_memory
from ..systems import JaxSystem
from ._autopilot import fly_autopilot
from ._costs import ClearanceCost, EffortCost, LandingCost, RunningCost, SmoothnessCost, TrackingCost
from ._craft import ApproxCraft, CraftParams, TrueCraft, TrueCraftParams, physical_parameters
from ._deck import Deck, DeckContact, Pad, default_deck, default_hull
from ._reference import Reference, Waypoints, default_waypoints, resample
from ._wind import WIND_LEVELS, WindParams, WindyCraft, wind_level


class ScenarioError(ValueError):
    """A scenario configuration or file that cannot be used (the message says why)."""


def _defaults(cls, *skip: str) -> dict[str, Any]:
    """The keyword defaults of ``cls.__init__`` (tuples as lists): the one place a craft or cost default is written."""
    params = inspect.signature(cls.__init__).parameters.values()
    out = {p.name: p.default for p in params if p.default is not inspect.Parameter.empty and p.name not in skip}
    return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def default_config(wind: str = "none") -> dict[str, Any]:
    """The built-in default scenario as a plain, editable configuration.

    The craft's, the true craft's and the costs' values are the defaults of their
    classes ([`CraftParams`][jaxrl_approx.craft.CraftParams], [`TrueCraftParams`][jaxrl_approx.craft.TrueCraftParams],
    the cost terms); the wind's those of the level ``wind`` (``WIND_LEVELS``).
    """
    try:
        wind_values = {"level": wind, **wind_level(wind)}
    except ValueError as e:
        raise ScenarioError(f"scenario key 'wind.level': {e}") from None
    deck = default_deck()
    wp = default_waypoints()
    return {
        "name": "default",
        "craft": _defaults(CraftParams),
        "true_craft": _defaults(TrueCraftParams),
        "deck": {
            "vertices": np.asarray(deck.vertices).tolist(),
            "start_pad": {"x_m": deck.start_pad.x_m, "half_width_m": deck.start_pad.half_width_m},
            "landing_pad": {"x_m": deck.landing_pad.x_m, "half_width_m": deck.landing_pad.half_width_m},
            "hull": default_hull().tolist(),
        },
        "waypoints": {"t_s": wp.t_s.tolist(), "xy_m": wp.xy_m.tolist()},
        "costs": {
            "tracking": _defaults(TrackingCost, "reference"),
            "effort": _defaults(EffortCost, "u_hover"),
            "smoothness": _defaults(SmoothnessCost, "mass_kg"),
            "clearance": _defaults(ClearanceCost, "deck"),
            "landing": _defaults(LandingCost, "target_xy"),
        },
        "wind": wind_values,
        "horizon": None,
        "start": None,
    }


_POSITIVE = dict(low=0.0, low_open=True)
_NONNEGATIVE = dict(low=0.0)
_WEIGHTS = {"costs.tracking": ("w_pos", "w_vel", "w_theta"), "costs.smoothness": ("w_jerk", "w_omega"),
            "costs.landing": ("w_pos", "w_vel", "w_theta", "w_omega")}
#: Every number of a configuration's craft, true craft and costs, and the interval it must lie in.
RULES: dict[str, dict[str, Any]] = {
    "craft": {k: _POSITIVE for k in ("mass_kg", "inertia_kg_m2", "gravity_m_s2", "thrust_max_N", "torque_max_N_m",
                                     "dt_s")}
              | {"drag_N_s_m": _NONNEGATIVE, "rot_drag_N_m_s": _NONNEGATIVE, "misalignment_m": {}},
    "true_craft": {"gravity_m_s2": _POSITIVE, "mass_kg": _POSITIVE, "inertia_kg_m2": _POSITIVE,
                   "drag_N_s_m": _NONNEGATIVE, "rot_drag_N_m_s": _NONNEGATIVE, "misalignment_m": {},
                   "saturation": dict(low=0.0, low_open=True, high=1.0), "mismatch": _NONNEGATIVE,
                   "substeps": "int"},
    **{section: {k: _NONNEGATIVE for k in keys} for section, keys in _WEIGHTS.items()},
    "wind": {"gust_std_m_s": _NONNEGATIVE, "correlation_time_s": _POSITIVE, "shear_exponent": _NONNEGATIVE,
             "reference_height_m": _POSITIVE, "thrust_noise_N": _NONNEGATIVE, "torque_noise_N_m": _NONNEGATIVE,
             "mean_m_s": ("signed", 2)},
    "costs.effort": {"weights": ("vector", 2)},
    "costs.clearance": {"weight": _NONNEGATIVE, "margin_m": _NONNEGATIVE, "sharpness_per_m": _POSITIVE,
                        "pad_fade_m": _POSITIVE},
}


def _number(value, path: str, **interval) -> float:
    if isinstance(value, (str, bytes, bool, np.bool_)) or np.ndim(value) != 0:
        raise ScenarioError(f"scenario key '{path}' must be a number, got {value!r}.")
    try:
        return check_real(value, f"scenario key '{path}'", **interval)
    except ValueError as e:
        raise ScenarioError(str(e)) from None


def _check_value(value, path: str, rule) -> None:
    if rule == "int":
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ScenarioError(f"scenario key '{path}' must be an integer >= 1, got {value!r}.")
    elif isinstance(rule, tuple):  # ("vector", length): non-negative weights; ("signed", length): any numbers
        if isinstance(value, (str, bytes)) or np.ndim(value) != 1 or len(value) != rule[1]:
            raise ScenarioError(f"scenario key '{path}' must be a list of {rule[1]} numbers, got {value!r}.")
        for i, v in enumerate(value):
            _number(v, f"{path}[{i}]", **(_NONNEGATIVE if rule[0] == "vector" else {}))
    else:
        _number(value, path, **rule)


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs) -> dict:
    """A JSON object's pairs as a dict, refusing a key given twice (``json`` would keep the last)."""
    out = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def check_config(cfg: dict) -> None:
    """Every number of the craft, the true craft and the costs (``RULES``), the name and the horizon;
    a [`ScenarioError`][jaxrl_approx.craft.ScenarioError] names the key."""
    if not isinstance(cfg["name"], str):
        raise ScenarioError(f"scenario key 'name' must be a string, got {cfg['name']!r}.")
    if not cfg["name"].strip() or len(cfg["name"]) > 200 or not cfg["name"].isprintable():
        raise ScenarioError(f"scenario key 'name' must be one printable line of at most 200 characters (it heads "
                            f"the report), got {cfg['name']!r}.")
    for section, rules in RULES.items():
        table = cfg
        for part in section.split("."):
            table = table[part]
        for key, rule in rules.items():
            _check_value(table[key], f"{section}.{key}", rule)
    if cfg["horizon"] is not None:
        try:
            check_int(cfg["horizon"], "horizon", what="steps")
        except ValueError as e:
            raise ScenarioError(str(e)) from None


def _check_vertices(vertices) -> None:
    """``deck.vertices`` is a list of ``[x_m, y_m]`` pairs (NumPy's message for a ragged list names no key)."""
    if not isinstance(vertices, (list, tuple)):
        raise ScenarioError(f"scenario key 'deck.vertices' must be a list of [x_m, y_m] pairs, got {vertices!r}.")
    for i, v in enumerate(vertices):
        if not (isinstance(v, (list, tuple)) and len(v) == 2):
            raise ScenarioError(f"scenario key 'deck.vertices' must be a list of [x_m, y_m] pairs; item {i} is "
                                f"{v!r}.")


def _check_thrust(nominal: CraftParams, true: TrueCraft) -> None:
    """Both crafts can hover within their thrust limit (the real one at its mismatch and saturation)."""
    hover = float(nominal.hover_thrust_N)
    if not hover < float(nominal.thrust_max_N):
        raise ScenarioError(f"scenario key 'craft.thrust_max_N' = {float(nominal.thrust_max_N):g} N is not above the "
                            f"model's hover thrust craft.mass_kg x craft.gravity_m_s2 = {hover:g} N; the model craft "
                            "could not climb. Raise the thrust limit or lower the mass.")
    e = {k: float(v) for k, v in true.effective().items()}
    mismatch = float(true.true.mismatch)
    for key in ("mass_kg", "inertia_kg_m2", "gravity_m_s2", "thrust_max_N", "torque_max_N_m"):
        if not e[key] > 0:
            own = getattr(true.true, key, None)
            given = "" if own is None else f"scenario key 'true_craft.{key}' = {float(own):g} with "
            raise ScenarioError(f"{given}scenario key 'true_craft.mismatch' = {mismatch:g} makes the real craft's "
                                f"{key} {e[key]:g}; it must stay positive (raise "
                                f"{'true_craft.' + key if own is not None else 'it'} or lower the mismatch).")
    weight = e["mass_kg"] * e["gravity_m_s2"]
    if not weight < e["thrust_max_N"]:
        raise ScenarioError(f"the real craft cannot hover: its weight (true_craft.mass_kg x true_craft.gravity_m_s2 at "
                            f"mismatch {mismatch:g}) is {weight:g} N, not below its thrust limit (craft.thrust_max_N "
                            f"x true_craft.saturation) of {e['thrust_max_N']:g} N. Raise 'craft.thrust_max_N' or "
                            "'true_craft.saturation'.")


def _check_clear(deck: Deck, x0: Array, reference: Reference, wp: Waypoints) -> None:
    """The start state, the reference's first point and every waypoint (the upright hull at each) clear of the
    deck; their clearances in one compiled call."""
    xy = np.concatenate([np.asarray(reference.xy)[:1], np.asarray(wp.xy_m)])
    states = np.concatenate([np.asarray(x0)[None], np.concatenate([xy, np.zeros((xy.shape[0], 4))], axis=1)])
    start, first, *points = np.asarray(deck.clearances(jnp.asarray(states, jnp.asarray(x0).dtype)))
    if start < -1e-6:
        raise ScenarioError(f"the start state {np.asarray(x0[:2]).tolist()} puts the hull inside the deck "
                            f"(clearance {start:.3f} m); raise it above the terrain.")
    if first < -1e-6:
        raise ScenarioError(f"the reference starts inside the deck at {np.asarray(reference.xy[0]).tolist()} m "
                            f"(hull clearance {first:.3f} m); move the first waypoint above the terrain.")
    for i in np.flatnonzero(np.asarray(points) < -1e-6):
        raise ScenarioError(f"scenario key 'waypoints.xy_m[{i}]' = {wp.xy_m[i].tolist()} puts the hull inside the "
                            f"deck (clearance {points[i]:.3f} m); move the waypoint above the terrain.")


def _check_size(horizon: int) -> None:
    try:
        check_ddp_memory(horizon, 6, 2)
    except ResourceError as e:
        raise ScenarioError(f"scenario key 'horizon' = {horizon:,}: {e}") from None


def _merge(base: dict, override: dict, where: str) -> dict:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if key not in base:
            known = ", ".join(sorted(base))
            raise ScenarioError(f"unknown scenario key '{where}{key}'; known keys here: {known}.")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ScenarioError(f"scenario key '{where}{key}' must be a table/object, got {type(value).__name__}.")
            out[key] = _merge(base[key], value, f"{where}{key}.")
        else:
            out[key] = copy.deepcopy(value)
    return out


def _level_of(config: dict) -> str:
    """The wind level a (partial) configuration names (``none`` when it names none), checked."""
    wind = config.get("wind", {})
    level = wind.get("level", "none") if isinstance(wind, dict) else "none"
    if level not in WIND_LEVELS:
        raise ScenarioError(f"scenario key 'wind.level' must be one of {', '.join(WIND_LEVELS)}, got {level!r}; "
                            "pick one of those (and override single values of it in the [wind] section).")
    return level


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """Everything one flight task needs, built from a configuration.

    Attributes:
        name: the scenario's name.
        config: the full configuration it was built from (plain dicts).
        approx: the approximate model ``f_hat`` ([`ApproxCraft`][jaxrl_approx.craft.ApproxCraft]).
        true: the true simulator ``f`` ([`TrueCraft`][jaxrl_approx.craft.TrueCraft]).
        deck: terrain, pads and hull.
        waypoints: the hand-placed reference waypoints.
        reference: the reference on the control grid.
        running_cost: ``l(x, u, t)``; terminal_cost: ``l_f(x)``.
        x0: start state ``(6,)``; horizon: number of control steps ``H``.
        wind: the wind and actuator noise of the real craft ([`WindParams`][jaxrl_approx.craft.WindParams]);
        wind_level: the level it was built from (``none``, ``light``, ``moderate``, ``strong``).
    """

    name: str
    config: dict
    approx: ApproxCraft
    true: TrueCraft
    deck: Deck
    waypoints: Waypoints
    reference: Reference
    running_cost: RunningCost
    terminal_cost: LandingCost
    x0: Array
    horizon: int
    wind: WindParams = dataclasses.field(default_factory=WindParams)
    wind_level: str = "none"

    # -- construction -------------------------------------------------------
    @classmethod
    def default(cls) -> "Scenario":
        """The built-in default scenario (``default_config()``)."""
        return cls.from_config({})

    @classmethod
    def from_config(cls, config: dict) -> "Scenario":
        """Build from a (partial) configuration merged over the defaults."""
        if not isinstance(config, dict):
            raise ScenarioError(f"a scenario configuration must be a dict, got {type(config).__name__}.")
        cfg = _merge(default_config(_level_of(config)), config, "")
        try:
            return cls._build(cfg)
        except ScenarioError:
            raise
        except (ValueError, TypeError) as e:
            raise ScenarioError(f"scenario '{cfg.get('name')}': {e}") from e

    @classmethod
    def from_file(cls, path) -> "Scenario":
        """Read a TOML (``.toml``) or JSON (``.json``) scenario file; without a ``name`` key its name is the
        file's name without its extension (``scenarios/hop.toml``: ``hop``)."""
        path = Path(path)
        if not path.is_file():
            raise ScenarioError(f"scenario file '{path}' does not exist or is not a file.")
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise ScenarioError(f"scenario file '{path}' is not UTF-8 text (byte {e.start}: {e.reason}); save it "
                                "as UTF-8.") from None
        try:
            if path.suffix.lower() == ".toml":
                data = tomllib.loads(text)
            elif path.suffix.lower() == ".json":
                data = json.loads(text, object_pairs_hook=_unique_keys)
            else:
                raise ScenarioError(f"scenario file '{path}' must end in .toml or .json.")
        except tomllib.TOMLDecodeError as e:
            raise ScenarioError(f"scenario file '{path}' is not valid TOML: {e}") from e
        except json.JSONDecodeError as e:
            raise ScenarioError(f"scenario file '{path}' is not valid JSON: line {e.lineno}: {e.msg}") from e
        except RecursionError:
            raise ScenarioError(f"scenario file '{path}' is nested too deeply to be a scenario (a scenario has "
                                "at most three levels of tables).") from None
        except _DuplicateKey as e:
            raise ScenarioError(f"scenario file '{path}': the key {e.args[0]!r} appears twice in one object; "
                                "keep one.") from None
        if isinstance(data, dict) and "name" not in data:
            data["name"] = path.stem  # an edited copy of a dump reports its own name, not the default's
        return cls.from_config(data)

    def variant(self, **overrides) -> "Scenario":
        """A new scenario with some configuration keys replaced.

        Example: ``sc.variant(true_craft={"mismatch": 0.3}, name="mild")``. A new wind level
        (``wind={"level": "moderate"}``) takes that level's values, with the other keys given there.
        """
        base = self.config
        if isinstance(overrides.get("wind"), dict) and "level" in overrides["wind"]:
            base = {**base, "wind": default_config(_level_of(overrides))["wind"]}
        return type(self).from_config(_merge(base, overrides, ""))

    def to_config(self) -> dict:
        return copy.deepcopy(self.config)

    @classmethod
    def _build(cls, cfg: dict) -> "Scenario":
        check_config(cfg)
        nominal = CraftParams(**cfg["craft"])
        true_params = TrueCraftParams(**cfg["true_craft"])
        _check_thrust(nominal, TrueCraft(nominal, true_params))
        d = cfg["deck"]
        _check_vertices(d["vertices"])
        deck = Deck(d["vertices"], Pad(**d["start_pad"]), Pad(**d["landing_pad"]), d["hull"])
        wp = Waypoints(cfg["waypoints"]["t_s"], cfg["waypoints"]["xy_m"])
        dt = float(cfg["craft"]["dt_s"])
        horizon = cfg["horizon"]
        _check_size(int(horizon) if horizon is not None else int(round(wp.duration_s / dt)))
        reference = resample(wp, dt, horizon)
        horizon = reference.horizon
        if cfg["start"] is None:
            x0 = jnp.concatenate([deck.start_xy, jnp.zeros(4)])
        else:
            x0 = jnp.asarray(cfg["start"], dtype=float)
            if x0.shape != (6,):
                raise ScenarioError(f"start must be a state [x, y, theta, vx, vy, omega] of 6 numbers, got shape "
                                    f"{x0.shape}.")
        if not bool(np.all(np.isfinite(x0))):
            raise ScenarioError(f"start state must be finite, got {np.asarray(x0).tolist()}.")
        _check_clear(deck, x0, reference, wp)
        c = cfg["costs"]
        running = RunningCost(
            TrackingCost(reference, **c["tracking"]),
            EffortCost(nominal.hover_control, **c["effort"]),
            SmoothnessCost(nominal.mass_kg, **c["smoothness"]),
            ClearanceCost(deck, **c["clearance"]),
        )
        terminal = LandingCost(deck.landing_xy, **c["landing"])
        wind = WindParams(**{k: v for k, v in cfg["wind"].items() if k != "level"})
        return cls(
            name=str(cfg["name"]), config=cfg, approx=ApproxCraft(nominal), true=TrueCraft(nominal, true_params),
            deck=deck, waypoints=wp, reference=reference, running_cost=running, terminal_cost=terminal,
            x0=x0, horizon=int(horizon), wind=wind, wind_level=str(cfg["wind"]["level"]),
        )

    # -- conveniences -------------------------------------------------------
    @property
    def dt_s(self) -> float:
        return float(self.approx.params.dt_s)

    @property
    def lower(self) -> Array:
        return self.approx.params.lower

    @property
    def upper(self) -> Array:
        return self.approx.params.upper

    def hover_controls(self) -> Array:
        """``(H, m)`` controls that hover in the approximate model: a cold start."""
        return jnp.tile(self.approx.params.hover_control, (self.horizon, 1))

    def initial_controls(self) -> Array:
        """``(H, m)`` warm start for DDP: the hand-tuned autopilot flown in the approximate model.

        A cold start from hover leaves single shooting far from the reference,
        where box-DDP can stop in a poor local minimum; the autopilot's flight
        is already near it.
        """
        return fly_autopilot(self, self.approx).us

    def problem(self, dynamics=None, events: bool = False) -> ControlProblem:
        """The control problem every pilot shares: the approximate model (or ``dynamics``, for example
        ``true`` for the oracle), the costs, the start state,
        [`initial_controls`][jaxrl_approx.craft.Scenario.initial_controls] as the initial guess, and the actuator box.
        The approximate model's gravity, mass, inertia, drag and misalignment are marked learnable
        ([`physical_parameters`][jaxrl_approx.craft.physical_parameters]), so the learning loop identifies them by
        default. With ``events`` the model carries the real system's crash test, ``{"crash": deck.collides}``
        ([`ControlProblem`][jaxrl_approx.core.ControlProblem]: the learning loop's model-side costs then end a rollout
        where it enters the deck and charge ``event_costs["crash"]``)."""
        return ControlProblem(self.approx if dynamics is None else dynamics, self.running_cost, self.terminal_cost,
                              self.x0, self.initial_controls(), self.lower, self.upper,
                              learnable=physical_parameters if dynamics is None else None,
                              events={"crash": self.deck.collides} if events else None)

    @property
    def windy(self) -> bool:
        """Whether the real craft is random (any wind, gust or actuator noise)."""
        return not self.wind.is_calm()

    def random_dynamics(self, ground: bool = False) -> WindyCraft:
        """The true craft in this scenario's wind ([`WindyCraft`][jaxrl_approx.craft.WindyCraft]): ``realise(key)``
        is one draw; with ``ground`` inside the deck's ground (as the real system flies it)."""
        contact = DeckContact(self.true, self.deck) if ground else None
        return WindyCraft(self.true, self.wind, self.horizon, contact)

    def mean_wind_dynamics(self):
        """The true craft in this scenario's mean wind, without gusts or noise: deterministic ``f(x, u, t)``
        (the true craft itself when calm). The sample-average oracle plans its gains in it."""
        if not self.windy:
            return self.true
        return WindyCraft(self.true, self.wind.mean_only(), self.horizon).realise(jax.random.PRNGKey(0))

    def real_system(self, seed: int = 0) -> JaxSystem:
        """The true simulator as a real system: with a ground (gentle touchdowns on a
        pad come to rest) and a crash test (any other contact ends the trial). In wind
        ([`windy`][jaxrl_approx.craft.Scenario.windy]) every trial flies in the draw of its ``jax.random`` key (given to
        ``run``, or drawn from a stream seeded by ``seed``); without, exactly the deterministic craft."""
        dynamics = self.random_dynamics(ground=True) if self.windy else DeckContact(self.true, self.deck)
        return JaxSystem(dynamics, self.x0, self.horizon, self.lower, self.upper, crashed=self.deck.collides,
                         seed=seed)

    def summary(self) -> dict:
        return {"name": self.name, "horizon": self.horizon, "dt_s": self.dt_s,
                "duration_s": self.horizon * self.dt_s, "reference_length_m": float(self.reference.length_m),
                "mismatch": float(self.true.true.mismatch), "wind": self.wind_level,
                "true_craft": dict(self.config["true_craft"])}
