"""Scenario files: one YAML schema for recorded traffic and closed-loop runs.

    name: nominal                 # defaults to the file name
    description: free text
    env_id: highway-v0            # the highway-env environment of closed-loop runs
    env_config: {...}             # highway-env config overrides (lanes_count, ...)
    traffic: {...}                # the other drivers: RecorderSettings keys (driver_mix, ...),
                                  # or {native: true}: highway-env's own traffic, untouched
    sensing: {...}                # closed-loop perception: source (truth | tracker),
                                  # SensingSettings keys, tracker: {TrackerSettings keys}

``--scenario`` takes a name of a file in configs/scenarios/ or a path to any
YAML file in this schema. Unknown keys are errors that name the key, in every
section: ``env_config`` keys are checked against the ``default_config()`` of
``env_id``, ``traffic`` against RecorderSettings, ``sensing`` against
:class:`sims.perception.PerceptionSettings`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from predictors.data.highway_recorder import RecorderSettings
from sims.cut_in import CutInSettings
from sims.perception import PerceptionSettings

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "configs" / "scenarios"
CUT_IN_KEY = "cut_in"
"""``traffic.cut_in``: drivers who cut in front of the ego (:mod:`sims.cut_in`); closed
loop only, the recorder has no ego."""
NATIVE_TRAFFIC_KEY = "native"
"""``traffic: {native: true}``: the environment's vehicles exactly as highway-env makes them."""
SCENARIO_KEYS: tuple[str, ...] = ("name", "description", "env_id", "env_config", "traffic",
                                  "sensing")
DEFAULT_DENSITY_VEH_PER_KM_PER_LANE = 20.0
"""Recorder density at highway-env's ``vehicles_density`` 1 [veh/km/lane]."""


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str = ""
    env_id: str = "highway-v0"
    env_config: dict[str, Any] = field(default_factory=dict)
    traffic: dict[str, Any] = field(default_factory=dict)
    sensing: dict[str, Any] = field(default_factory=dict)

    @property
    def native_traffic(self) -> bool:
        """highway-env's own traffic: no driver mix, no start clearance, the ego as the
        environment spawns it (see :class:`sims.env.HighwayWorld`)."""
        return self.traffic.get(NATIVE_TRAFFIC_KEY) is True

    def recorder_settings(self) -> RecorderSettings:
        """The recorder's traffic: ``traffic`` keys, with lanes and density taken
        from ``env_config`` where ``traffic`` leaves them out. Native traffic has no
        recorder settings: it is whatever highway-env's environment makes."""
        if self.native_traffic:
            raise ValueError(f"scenario {self.name!r} has native highway-env traffic "
                             "(traffic: {native: true}), which the 600 m recorder cannot "
                             "reproduce; record a scenario with a traffic section instead")
        values = {k: v for k, v in self.traffic.items()
                  if k not in (NATIVE_TRAFFIC_KEY, CUT_IN_KEY)}
        if "lanes_count" in self.env_config:
            values.setdefault("lanes_count", int(self.env_config["lanes_count"]))
        if "vehicles_density" in self.env_config:
            values.setdefault("density_veh_per_km_per_lane",
                              DEFAULT_DENSITY_VEH_PER_KM_PER_LANE
                              * float(self.env_config["vehicles_density"]))
        try:
            return RecorderSettings.from_dict(values)
        except (TypeError, ValueError) as error:
            raise ValueError(f"scenario {self.name!r}: {error}") from error

    def cut_in_settings(self) -> CutInSettings | None:
        """The ``traffic.cut_in`` drivers, or None when the scenario has none."""
        if CUT_IN_KEY not in self.traffic:
            return None
        try:
            return CutInSettings.from_dict(self.traffic[CUT_IN_KEY])
        except (TypeError, ValueError) as error:
            raise ValueError(f"scenario {self.name!r}: {error}") from error

    def perception_settings(self) -> PerceptionSettings:
        """The closed-loop perception of the ``sensing`` section."""
        try:
            return PerceptionSettings.from_dict(self.sensing)
        except (TypeError, ValueError) as error:
            raise ValueError(f"scenario {self.name!r}: {error}") from error

    def env_default_config(self) -> dict[str, Any]:
        """highway-env's ``default_config()`` of ``env_id`` (imports highway-env)."""
        return env_default_config(self.env_id)

    def validate(self) -> None:
        """Check every section now rather than mid-run; ValueError naming the bad key."""
        defaults = self.env_default_config()
        unknown = sorted(set(self.env_config) - set(defaults))
        if unknown:
            raise ValueError(f"scenario {self.name!r}: unknown env_config key(s) {unknown} for "
                             f"{self.env_id}; known: {sorted(defaults)}")
        check_values(self, defaults)
        self._validate_traffic()
        self.perception_settings()

    def _validate_traffic(self) -> None:
        native = self.traffic.get(NATIVE_TRAFFIC_KEY, False)
        if not isinstance(native, bool):
            raise ValueError(f"scenario {self.name!r}: traffic.native must be true or false, "
                             f"got {native!r}")
        if not native:
            self.recorder_settings()
            self.cut_in_settings()
            return
        others = sorted(set(self.traffic) - {NATIVE_TRAFFIC_KEY})
        if others:
            raise ValueError(f"scenario {self.name!r}: traffic.native cannot be combined with "
                             f"other traffic keys {others}: native traffic is highway-env's "
                             "own, unchanged")


def env_class(env_id: str) -> Any:
    """The class of a registered highway-env environment."""
    import importlib

    import gymnasium as gym
    import highway_env  # noqa: F401 - registers the environments

    try:
        spec = gym.spec(env_id)
    except gym.error.Error as error:
        known = sorted(k for k, s in gym.registry.items()
                       if str(s.entry_point).startswith("highway_env"))
        raise ValueError(f"unknown env_id {env_id!r}; highway-env offers {known}") from error
    entry = spec.entry_point
    if isinstance(entry, str):
        module_name, _, class_name = entry.partition(":")
        entry = getattr(importlib.import_module(module_name), class_name)
    return entry


def env_default_config(env_id: str) -> dict[str, Any]:
    """The ``default_config()`` of a registered highway-env environment."""
    cls = env_class(env_id)
    if not callable(getattr(cls, "default_config", None)):
        raise ValueError(f"env_id {env_id!r} is not a highway-env environment (its class "
                         f"{cls.__name__} has no default_config())")
    config: dict[str, Any] = cls.default_config()
    return config


# Caps of absurd values, so that a typo fails here rather than hanging highway-env.
MAX_LANES = 10  # [-] highway-env draws and simulates any count; 10 is beyond any highway
MAX_VEHICLES_COUNT = 500  # [-] other vehicles: 60 (very_dense) already take 5 s per minute
MAX_VEHICLES_DENSITY = 10.0  # [-] highway-env's density factor: at 3 cars start 1-2 m apart
MAX_FREQUENCY_HZ = 1000  # [1/s] policy or simulation steps per second
DEFAULT_POLICY_FREQUENCY_HZ = 10  # what sims.env.SimSettings gives highway-env by default


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _yaml_float(text: str) -> str:
    """``text`` as PyYAML reads a float: a decimal point and a signed exponent
    (``1e9`` -> ``1.0e+9``)."""
    mantissa, _, exponent = text.strip().lower().partition("e")
    if "." not in mantissa:
        mantissa += ".0"
    if exponent and exponent[0] not in "+-":
        exponent = "+" + exponent
    return f"{mantissa}e{exponent}" if exponent else mantissa


def _number_error(key: str, value: Any, expected: str) -> ValueError:
    hint = ""
    if isinstance(value, str):
        try:
            float(value)
            hint = f" (YAML 1.1 reads {value} as text: write {_yaml_float(value)})"
        except ValueError:
            pass
        return ValueError(f"{key}: expected {expected}, got the string {value!r}{hint}")
    return ValueError(f"{key}: expected {expected}, got {value!r}")


def check_values(scenario: Scenario, defaults: dict[str, Any]) -> None:
    """Values highway-env cannot run, before it is built: a number given as text (the
    key named, e.g. ``vehicles_density: "dense"``), and ``duration``, ``lanes_count``,
    the frequencies, ``vehicles_count`` and ``vehicles_density`` out of range. The
    ``traffic`` and ``sensing`` numbers are type-checked against their settings'
    defaults. ValueError naming the section and key."""
    from predictors.tracking.sensing import SensingSettings
    from predictors.tracking.tracker import TrackerSettings

    config = scenario.env_config
    for key, value in config.items():
        default = defaults.get(key)
        if _is_number(default) and not (_is_number(value) and math.isfinite(value)):
            raise _number_error(f"env_config.{key}", value, f"a finite number like the "
                                f"default {default!r}")

    def whole(key: str, low: int, high: int) -> None:
        if key in config:
            value = config[key]
            if not (isinstance(value, int) and not isinstance(value, bool)
                    and low <= value <= high):
                raise _number_error(f"env_config.{key}", value,
                                    f"a whole number from {low} to {high}")

    whole("lanes_count", 1, MAX_LANES)
    whole("vehicles_count", 0, MAX_VEHICLES_COUNT)
    whole("policy_frequency", 1, MAX_FREQUENCY_HZ)
    whole("simulation_frequency", 1, MAX_FREQUENCY_HZ)
    if "duration" in config and not config["duration"] > 0:
        raise _number_error("env_config.duration", config["duration"],
                            "a positive number of seconds")
    if "vehicles_density" in config and not 0 < config["vehicles_density"] <= \
            MAX_VEHICLES_DENSITY:
        raise _number_error("env_config.vehicles_density", config["vehicles_density"],
                            f"a number in (0, {MAX_VEHICLES_DENSITY:g}]")
    policy = config.get("policy_frequency", DEFAULT_POLICY_FREQUENCY_HZ)
    if policy != DEFAULT_POLICY_FREQUENCY_HZ:
        # the loop counts time, speeds and jerk in 1 / SimSettings.decision_hz steps; any
        # other policy_frequency ran the simulator at another rate without a word (at 5 Hz
        # a 4 s episode was reported as 2 s)
        raise ValueError(f"env_config.policy_frequency: the closed loop decides at "
                         f"{DEFAULT_POLICY_FREQUENCY_HZ} Hz, got {policy}; leave it out (a "
                         "finer simulation: simulation_frequency, a multiple of 10)")
    simulation = config.get("simulation_frequency", DEFAULT_POLICY_FREQUENCY_HZ)
    if simulation % policy:
        raise ValueError(f"env_config.simulation_frequency: {simulation} is not a multiple of "
                         f"policy_frequency {policy}")
    sections = (("traffic", scenario.traffic, RecorderSettings()),
                ("sensing", scenario.sensing, SensingSettings()),
                ("sensing.tracker", scenario.sensing.get("tracker") or {}, TrackerSettings()))
    for section, values, typed in sections:
        if not isinstance(values, dict):
            continue
        for key, value in values.items():
            default = getattr(typed, key, None)
            if _is_number(default) and not (_is_number(value) and math.isfinite(value)):
                raise _number_error(f"{section}.{key}", value,
                                    f"a finite number like the default {default!r}")


def available_scenarios() -> list[str]:
    """Names ``--scenario`` takes: files of configs/scenarios/, with their sub-folder
    (``peers/dilu_5lanes_density3``)."""
    return sorted(p.relative_to(SCENARIO_DIR).with_suffix("").as_posix()
                  for p in SCENARIO_DIR.rglob("*.yaml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A scenario by name (configs/scenarios/NAME.yaml, e.g. ``dense`` or
    ``peers/dilu_5lanes_density3``) or by path to a YAML file."""
    path = Path(name_or_path)
    if path.suffix.lower() not in (".yaml", ".yml"):
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
        if not path.exists():
            raise ValueError(f"unknown scenario {name_or_path!r}; available: "
                             f"{available_scenarios()} (or give a path to a YAML file)")
    if not path.exists():
        raise FileNotFoundError(f"no such scenario file: {path}")
    with path.open() as handle:
        try:
            values = yaml.safe_load(handle)
        except yaml.YAMLError as error:
            raise ValueError(f"{path} is not valid YAML: {error}") from error
    if not isinstance(values, dict):
        raise ValueError(
            f"{path} must hold a mapping of scenario keys, got {type(values).__name__}")
    unknown = sorted(set(values) - set(SCENARIO_KEYS))
    if unknown:
        raise ValueError(f"{path}: unknown scenario key(s) {unknown}; known: {list(SCENARIO_KEYS)}")
    for key in ("env_config", "traffic", "sensing"):
        if not isinstance(values.get(key, {}), dict):
            raise ValueError(f"{path}: {key} must be a mapping")
    values.setdefault("name", path.stem)
    scenario = Scenario(**values)
    try:
        scenario.validate()  # every section now, not mid-run
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    return scenario
