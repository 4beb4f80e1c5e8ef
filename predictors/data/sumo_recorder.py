"""Record SUMO traffic as NGSIM-style trajectories: a second simulator beside highway-env.

SUMO (``pip install 'lanechange[sumo]'``: eclipse-sumo + libsumo) has its own
car-following models (Krauss, IDM, EIDM) and its own lane-change model
(LC2013 / SL2015: strategic, cooperative, speed-gain and keep-right motives, the
last of which highway-env's MOBIL lacks), so a model trained on both does not
learn one simulator's decision rule as "the" rule. The sublane model (SL2015,
``--lateral-resolution``) moves vehicles sideways continuously, with a limited
lateral speed and a lateral positioning imperfection (``lcSigma``).

What the recorder varies, per recording (seeded): lane width, lane count,
density, a set of randomly drawn driver types (car-following model and its
parameters, lane-change eagerness, lateral speed), and on top of SUMO's own
motion a slow per-vehicle lateral wander (an Ornstein-Uhlenbeck process, as
real drivers do not hold the lane centre) and Gaussian position noise (as
sensed or video-extracted trajectories). ``record_fraction`` < 1 writes only
that share of the vehicles (the others still drive): neighbours missing at
random, as in NGSIM extracts that hold only some of the vehicles.

Labels stay the simulator's: the lane id written is SUMO's lane of the vehicle
(its centre), taken before wander and noise, so the paper's labelling of the
recorded lane ids marks exactly SUMO's lane changes.

The road is one straight edge: vehicles enter ``lead_in_m`` upstream of the
recorded stretch (for the same reason as the highway-env recorder: entering
vehicles see empty lanes) and leave ``exit_tail_m`` past it.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from predictors.data.highway_recorder import CAR_CLASS, TRUCK_CLASS, with_preceding_following
from predictors.data.schema import FRAME_DT_S, Trajectories, make_trajectories
from predictors.road import LaneLayout
from predictors.settings import settings_from_dict

CAR_FOLLOWING_MODELS: tuple[str, ...] = ("Krauss", "IDM", "EIDM", "W99", "ACC", "KraussPS")
"""SUMO car-following models a recording may draw its driver types from."""
LANE_CHANGE_MODELS: tuple[str, ...] = ("SL2015", "LC2013")
"""SL2015: the sublane model (continuous lateral motion at a limited lateral speed);
LC2013: SUMO's default model, here with continuous manoeuvres of fixed duration."""
SUMO_MISSING = "SUMO is not installed: pip install 'lanechange[sumo]' (eclipse-sumo, libsumo)"


@dataclass(frozen=True)
class SumoSettings:
    """One SUMO recording's road, traffic and measurement imperfections."""

    lanes_count: int = 4
    lane_width_m: float = 3.7
    road_length_m: float = 600.0
    """Recorded stretch [m]."""
    lead_in_m: float = 300.0
    """Road upstream of the recorded stretch, where vehicles enter [m]."""
    exit_tail_m: float = 200.0
    """Road beyond the recorded stretch, so that vehicles near its end see traffic ahead [m]."""
    density_veh_per_km_per_lane: float = 20.0
    """Inflow = density x mean desired speed, per lane."""
    desired_speed_range_mps: tuple[float, float] = (22.0, 32.0)
    truck_fraction: float = 0.05
    driver_types: int = 12
    """Number of randomly drawn driver types (vTypes) in the mix."""
    max_lateral_speed_range_mps: tuple[float, float] = (0.6, 1.5)
    """Range of SL2015's maxSpeedLat: how briskly drivers move sideways [m/s]."""
    speed_gain_range: tuple[float, float] = (0.3, 2.0)
    """Range of lcSpeedGain: eagerness to change lanes for speed."""
    keep_right_range: tuple[float, float] = (0.2, 1.5)
    """Range of lcKeepRight: eagerness to return to the right."""
    lateral_sigma_range: tuple[float, float] = (0.0, 0.3)
    """Range of SL2015's lcSigma: lateral positioning imperfection."""
    wander_std_range_m: tuple[float, float] = (0.1, 0.4)
    """Per-vehicle std of the slow lateral wander added to SUMO's positions [m]
    (real US-101 lane keeping: 0.4-0.45 m std of the offset from the lane centre)."""
    wander_time_constant_range_s: tuple[float, float] = (5.0, 20.0)
    """Per-vehicle correlation time of the wander [s] (slow: real lane keeping has
    0.13-0.17 m/s std of the 1 s lateral speed at 0.4 m of offset)."""
    position_noise_m: float = 0.05
    """Std of white Gaussian noise on the recorded s and d [m]."""
    record_fraction: float = 1.0
    """Share of the vehicles written (drawn per vehicle); the rest drive unrecorded."""
    lateral_resolution_m: float = 0.4
    """SUMO's sublane width [m] (SL2015)."""
    car_following_models: tuple[str, ...] = ("Krauss", "IDM", "EIDM")
    """Car-following models the driver types are drawn from (CAR_FOLLOWING_MODELS)."""
    lane_change_model: str = "SL2015"
    """LANE_CHANGE_MODELS."""
    lane_change_duration_s: float = 3.0
    """LC2013: duration of every lane-change manoeuvre [s]."""

    def __post_init__(self) -> None:
        if self.lanes_count < 2:
            raise ValueError(f"lanes_count must be at least 2, got {self.lanes_count}")
        for name in ("lane_width_m", "road_length_m", "density_veh_per_km_per_lane",
                     "lateral_resolution_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("lead_in_m", "exit_tail_m", "position_noise_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("desired_speed_range_mps", "max_lateral_speed_range_mps",
                     "speed_gain_range", "keep_right_range", "lateral_sigma_range",
                     "wander_std_range_m", "wander_time_constant_range_s"):
            low, high = getattr(self, name)
            if not 0 <= low <= high:
                raise ValueError(f"{name} must be 0 <= low <= high, got {getattr(self, name)}")
        if not self.wander_time_constant_range_s[0] > 0:
            raise ValueError(f"wander_time_constant_range_s must be positive, got "
                             f"{self.wander_time_constant_range_s}")
        if not self.desired_speed_range_mps[0] > 0:
            raise ValueError(f"desired_speed_range_mps must be positive, got "
                             f"{self.desired_speed_range_mps}")
        if not 0 < self.record_fraction <= 1:
            raise ValueError(f"record_fraction must lie in (0, 1], got {self.record_fraction}")
        if not 0 <= self.truck_fraction <= 1:
            raise ValueError(f"truck_fraction must lie in [0, 1], got {self.truck_fraction}")
        unknown = sorted(set(self.car_following_models) - set(CAR_FOLLOWING_MODELS))
        if unknown or not self.car_following_models:
            raise ValueError(f"car_following_models must be a non-empty subset of "
                             f"{list(CAR_FOLLOWING_MODELS)}, got {list(self.car_following_models)}")
        if self.lane_change_model not in LANE_CHANGE_MODELS:
            raise ValueError(f"unknown lane_change_model {self.lane_change_model!r}; known: "
                             f"{list(LANE_CHANGE_MODELS)}")
        if not self.lane_change_duration_s > 0:
            raise ValueError(f"lane_change_duration_s must be positive, got "
                             f"{self.lane_change_duration_s}")
        if self.driver_types < 1:
            raise ValueError(f"driver_types must be at least 1, got {self.driver_types}")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> SumoSettings:
        settings: SumoSettings = settings_from_dict(cls, values, "sumo")
        return settings

    @property
    def lanes(self) -> LaneLayout:
        return LaneLayout.uniform(self.lanes_count, self.lane_width_m)

    @property
    def simulated_length_m(self) -> float:
        return self.lead_in_m + self.road_length_m + self.exit_tail_m


def load_sumo_scenario(path: str | Path) -> tuple[str, SumoSettings]:
    """(name, settings) of a YAML file ``{description: ..., sumo: {SumoSettings keys}}``."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no SUMO scenario file at {path}")
    try:
        values = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ValueError(f"{path}: invalid YAML ({error})") from None
    if not isinstance(values, dict):
        raise ValueError(f"{path}: expected a mapping with a 'sumo' section")
    unknown = sorted(set(values) - {"name", "description", "sumo"})
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {unknown}; known: name, description, sumo")
    try:
        settings = SumoSettings.from_dict(values.get("sumo"))
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path}: {error}") from None
    return str(values.get("name", path.stem)), settings


def sumo_available() -> bool:
    try:
        import libsumo  # noqa: F401
        import sumo  # noqa: F401
    except ImportError:
        return False
    return True


def _driver_types_xml(settings: SumoSettings, rng: np.random.Generator) -> list[str]:
    """vType elements of one vTypeDistribution, parameters drawn per type."""
    low, high = settings.desired_speed_range_mps
    types = []
    for k in range(settings.driver_types):
        truck = k == 0 and settings.truck_fraction > 0
        models = settings.car_following_models
        model = models[int(rng.integers(len(models)))]
        desired = float(rng.uniform(low, high)) * (0.85 if truck else 1.0)
        common = {
            "id": f"driver{k}",
            "vClass": "truck" if truck else "passenger",
            "length": f"{rng.uniform(10.0, 16.0) if truck else rng.uniform(4.0, 5.2):.2f}",
            "width": f"{2.5 if truck else rng.uniform(1.7, 2.0):.2f}",
            "maxSpeed": f"{desired:.2f}",
            "speedFactor": "1", "speedDev": f"{rng.uniform(0.0, 0.08):.3f}",
            "accel": f"{rng.uniform(1.0, 1.8) if truck else rng.uniform(1.5, 3.5):.2f}",
            "decel": f"{rng.uniform(3.0, 5.0):.2f}",
            "tau": f"{rng.uniform(0.8, 2.0):.2f}",
            "minGap": f"{rng.uniform(1.5, 3.5):.2f}",
            "carFollowModel": model,
            "lcModel": settings.lane_change_model,
            "lcStrategic": f"{rng.uniform(0.5, 2.0):.2f}",
            "lcCooperative": f"{rng.uniform(0.2, 1.0):.2f}",
            "lcSpeedGain": f"{rng.uniform(*settings.speed_gain_range):.2f}",
            "lcKeepRight": f"{rng.uniform(*settings.keep_right_range):.2f}",
            "lcAssertive": f"{rng.uniform(0.8, 2.0):.2f}",
            "lcSigma": f"{rng.uniform(*settings.lateral_sigma_range):.3f}",
            "maxSpeedLat": f"{rng.uniform(*settings.max_lateral_speed_range_mps):.2f}",
            "latAlignment": "center",
            "minGapLat": f"{rng.uniform(0.4, 0.8):.2f}",
            "probability": f"{settings.truck_fraction if truck else (1 - settings.truck_fraction) / max(settings.driver_types - 1, 1):.4f}",  # noqa: E501
        }
        if settings.lane_change_model == "LC2013":
            for key in ("lcSigma", "maxSpeedLat", "latAlignment", "minGapLat"):
                del common[key]
        if model in ("Krauss", "KraussPS"):
            common["sigma"] = f"{rng.uniform(0.1, 0.6):.2f}"
        types.append("<vType " + " ".join(f'{k}="{v}"' for k, v in common.items()) + "/>")
    return types


def _write_network(folder: Path, settings: SumoSettings) -> Path:
    import subprocess

    import sumo

    nodes = folder / "road.nod.xml"
    edges = folder / "road.edg.xml"
    nodes.write_text('<nodes><node id="a" x="0" y="0"/>'
                     f'<node id="b" x="{settings.simulated_length_m:.1f}" y="0"/></nodes>')
    edges.write_text(f'<edges><edge id="road" from="a" to="b" numLanes="{settings.lanes_count}" '
                     f'speed="40" width="{settings.lane_width_m:.3f}"/></edges>')
    net = folder / "road.net.xml"
    binary = Path(sumo.SUMO_HOME) / "bin" / "netconvert"
    result = subprocess.run(
        [str(binary), "--node-files", str(nodes), "--edge-files", str(edges), "-o", str(net),
         "--no-turnarounds", "true", "--no-warnings", "true"],
        capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"netconvert failed: {result.stderr.strip()}")
    return net


def _write_routes(folder: Path, settings: SumoSettings, minutes: float,
                  rng: np.random.Generator) -> Path:
    mean_speed = float(np.mean(settings.desired_speed_range_mps))
    per_hour = settings.density_veh_per_km_per_lane * settings.lanes_count * mean_speed * 3.6
    types = "\n".join(_driver_types_xml(settings, rng))
    routes = folder / "road.rou.xml"
    routes.write_text(
        f'<routes><vTypeDistribution id="drivers">{types}</vTypeDistribution>'
        '<route id="r" edges="road"/>'
        f'<flow id="f" type="drivers" route="r" begin="0" end="{minutes * 60.0 + 60.0:.1f}" '
        f'period="exp({per_hour / 3600.0:.6f})" departLane="random" departSpeed="desired" '
        'departPosLat="random"/></routes>')
    return routes


def _wander(previous: np.ndarray, std: np.ndarray, rng: np.random.Generator,
            time_constant_s: np.ndarray) -> np.ndarray:
    """One 10 Hz step of zero-mean Ornstein-Uhlenbeck processes with stationary std
    ``std`` and correlation time ``time_constant_s`` (arrays of one shape)."""
    decay = np.exp(-FRAME_DT_S / time_constant_s)
    return decay * previous + std * np.sqrt(1.0 - decay * decay) * rng.standard_normal(
        previous.size)


def record_sumo_traffic(settings: SumoSettings, minutes: float, seed: int,
                        progress: bool = False) -> Trajectories:
    """Simulate ``minutes`` of SUMO traffic (after a warm-up that fills the road)
    and return the recorded vehicles on the stretch at 10 Hz. The same settings
    and seed give the same table."""
    if not minutes > 0:
        raise ValueError(f"minutes must be positive, got {minutes}")
    if not sumo_available():
        raise RuntimeError(SUMO_MISSING)
    import libsumo
    import sumo
    from tqdm import tqdm

    rng = np.random.default_rng(seed)
    warmup_s = (settings.simulated_length_m / settings.desired_speed_range_mps[0]) + 10.0
    with tempfile.TemporaryDirectory(prefix="lanechange-sumo-") as tmp:
        folder = Path(tmp)
        net = _write_network(folder, settings)
        routes = _write_routes(folder, settings, minutes + warmup_s / 60.0, rng)
        lateral = (["--lateral-resolution", f"{settings.lateral_resolution_m}"]
                   if settings.lane_change_model == "SL2015"
                   else ["--lanechange.duration", f"{settings.lane_change_duration_s}"])
        libsumo.start([
            str(Path(sumo.SUMO_HOME) / "bin" / "sumo"), "-n", str(net), "-r", str(routes),
            "--step-length", f"{FRAME_DT_S}", *lateral, "--seed", str(seed % 2**31),
            "--no-step-log", "true", "--no-warnings", "true", "--collision.action", "remove",
            "--time-to-teleport", "-1", "--default.action-step-length", f"{FRAME_DT_S}"])
        try:
            columns = _run(libsumo, settings, minutes, warmup_s, rng, progress, tqdm)
        finally:
            libsumo.close()
    if not columns:
        raise ValueError("the SUMO simulation recorded no vehicle on the section")
    return _table(columns, settings, rng)


_VARIABLES = (66, 82, 184, 64, 114, 68, 77, 79)
"""traci constants: VAR_POSITION, VAR_LANE_INDEX, VAR_LANEPOSITION_LAT, VAR_SPEED,
VAR_ACCELERATION, VAR_LENGTH, VAR_WIDTH, VAR_TYPE."""


def _run(libsumo: Any, settings: SumoSettings, minutes: float, warmup_s: float,
         rng: np.random.Generator, progress: bool, tqdm: Any) -> list[dict[str, Any]]:
    position, lane_index, lateral, speed, acceleration, length, width, vtype = _VARIABLES
    warmup_frames = int(round(warmup_s / FRAME_DT_S))
    frames = int(round(minutes * 60.0 / FRAME_DT_S))
    ids: dict[str, int] = {}
    recorded: dict[str, bool] = {}
    wander_std: dict[str, float] = {}
    wander: dict[str, float] = {}
    wander_tau: dict[str, float] = {}
    rows: list[dict[str, Any]] = []
    start = settings.lead_in_m
    n = settings.lanes_count
    w = settings.lane_width_m
    for frame in tqdm(range(warmup_frames + frames), desc="simulating (sumo)", unit="frame",
                      disable=not progress, mininterval=1.0):
        libsumo.simulationStep()
        for name in libsumo.simulation.getDepartedIDList():
            libsumo.vehicle.subscribe(name, _VARIABLES)
            ids[name] = len(ids) + 1
            recorded[name] = bool(rng.random() < settings.record_fraction)
            wander_std[name] = float(rng.uniform(*settings.wander_std_range_m))
            wander_tau[name] = float(rng.uniform(*settings.wander_time_constant_range_s))
            wander[name] = float(rng.normal(0.0, wander_std[name]))
        results = libsumo.vehicle.getAllSubscriptionResults()
        names = sorted(results)
        if names:
            step = _wander(np.array([wander[v] for v in names]),
                           np.array([wander_std[v] for v in names]), rng,
                           np.array([wander_tau[v] for v in names]))
            wander.update(zip(names, step.tolist(), strict=True))
        if frame < warmup_frames:
            continue
        recorded_frame = frame - warmup_frames
        for name in names:
            values = results[name]
            centre_s = values[position][0] - 0.5 * values[length] - start
            if not 0.0 <= centre_s <= settings.road_length_m or not recorded[name]:
                continue
            index = int(values[lane_index])
            lane_id = n - index  # SUMO lane 0 is the rightmost; NGSIM lane 1 the leftmost
            d = (lane_id - 0.5) * w - float(values[lateral])  # lateral position: + to the left
            rows.append({
                "vehicle_id": ids[name], "frame": recorded_frame, "s_m": centre_s,
                "d_m": d + wander[name], "speed_mps": float(values[speed]),
                "acceleration_mps2": float(values[acceleration]), "lane_id": lane_id,
                "length_m": float(values[length]), "width_m": float(values[width]),
                "vehicle_class": TRUCK_CLASS if values[vtype] == "driver0"
                and settings.truck_fraction > 0 else CAR_CLASS})
    return rows


def _table(rows: list[dict[str, Any]], settings: SumoSettings,
           rng: np.random.Generator) -> Trajectories:
    table = pd.DataFrame(rows)
    if settings.position_noise_m > 0:
        noise = rng.normal(0.0, settings.position_noise_m, size=(2, len(table)))
        table["s_m"] = table["s_m"] + noise[0]
        table["d_m"] = table["d_m"] + noise[1]
    table["time_s"] = table["frame"] * FRAME_DT_S
    table["driver_style"] = ""
    trajectories = make_trajectories(table, settings.lanes)
    return with_preceding_following(trajectories)
