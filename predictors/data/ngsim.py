"""Read and write the NGSIM vehicle-trajectory CSV layout (US-101, I-80,
Peachtree, Lankershim exports and what the highway-env recorder writes).

NGSIM is in feet: ``Local_Y`` is the longitudinal position, ``Local_X`` the
lateral position from the left road edge, ``Lane_ID`` 1 the leftmost lane.
Everything is converted to SI at this edge.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from predictors.data.schema import FRAME_DT_S, Trajectories, estimate_lane_layout, make_trajectories
from predictors.outputs import atomic_path
from predictors.road import LaneLayout

FOOT_M = 0.3048  # [m] one international foot

NGSIM_COLUMNS: tuple[str, ...] = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y",
    "Global_X", "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID",
    "O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement", "Preceding",
    "Following", "Space_Headway", "Time_Headway", "Location",
)
"""The 25 columns of the combined NGSIM export, in its order (what the writer writes)."""

REQUIRED_NGSIM_COLUMNS: tuple[str, ...] = (
    "Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "v_Length", "v_Width", "v_Class",
    "v_Vel", "v_Acc", "Lane_ID",
)
"""What the reader needs; everything else in the layout is optional."""

DRIVER_STYLE_COLUMN = "Driver_Style"
"""Extra column the highway-env recorder appends: the simulated driver's style."""

_MAX_SNIFF_BYTES = 4096
_TAIL_BYTES = 65536

# Plausibility of the data once in SI units: outside these, the file is not NGSIM feet
# (a metric file read as feet gives 1.1 m lanes and 1.5 m cars) or is corrupt.
PLAUSIBLE_LANE_WIDTH_M = (2.5, 5.5)  # [m] median lane width (US freeways: 3.6 m)
PLAUSIBLE_VEHICLE_LENGTH_M = (3.0, 20.0)  # [m] median vehicle length (cars ~4.5 m)
MAX_PLAUSIBLE_SPEED_MPS = 70.0  # [m/s] 250 km/h: beyond any recorded highway traffic


def read_ngsim(
    path: str | os.PathLike[str],
    location: str | None = None,
    lanes: LaneLayout | None = None,
) -> Trajectories:
    """Read an NGSIM-layout CSV into SI trajectories.

    location: keep only rows of this ``Location`` (case-insensitive); required
        when the file holds several locations, since their coordinates differ.
    lanes: the lane layout; by default inferred from where vehicles drive.
        Rows whose Lane_ID lies outside that layout (turn bays, ramps with
        non-consecutive ids) get the lane under their lateral position.
    """
    path = Path(path)
    raw = _read_csv(path)
    _check_last_line(path, len(raw.columns), len(raw))
    columns = _resolve_columns(raw, path)
    raw = raw.rename(columns=columns)
    raw = _filter_location(raw, location, path)

    numeric = {}
    for name in REQUIRED_NGSIM_COLUMNS + ("Preceding", "Following"):
        if name in raw.columns:
            numeric[name] = _numeric_column(raw, name, path)
    frame = numeric["Frame_ID"]
    table = pd.DataFrame({
        "vehicle_id": numeric["Vehicle_ID"],
        "frame": frame,
        "time_s": frame * FRAME_DT_S,
        "s_m": numeric["Local_Y"] * FOOT_M,
        "d_m": numeric["Local_X"] * FOOT_M,
        "speed_mps": numeric["v_Vel"] * FOOT_M,
        "acceleration_mps2": numeric["v_Acc"] * FOOT_M,
        "lane_id": numeric["Lane_ID"],
        "length_m": numeric["v_Length"] * FOOT_M,
        "width_m": numeric["v_Width"] * FOOT_M,
        "vehicle_class": numeric["v_Class"],
    })
    for source, target in (("Preceding", "preceding_id"), ("Following", "following_id")):
        if source in numeric:
            table[target] = numeric[source]
    if DRIVER_STYLE_COLUMN in raw.columns:
        table["driver_style"] = raw[DRIVER_STYLE_COLUMN].fillna("").astype(str).to_numpy()

    duplicated = table.duplicated(["vehicle_id", "frame"]).sum()
    if duplicated:
        warnings.warn(f"{path}: dropped {duplicated} duplicated (Vehicle_ID, Frame_ID) rows",
                      stacklevel=2)
    _check_ids(table, path)
    lane_id = table["lane_id"].to_numpy(dtype=np.int64)
    d_m = table["d_m"].to_numpy(dtype=float)
    if lanes is None:
        try:
            lanes = estimate_lane_layout(lane_id, d_m)
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None
        _check_lane_width(lanes, path)
    _check_plausible(table, path)
    outside = (lane_id < 1) | (lane_id > lanes.lane_count)
    if outside.any():
        lane_id = lane_id.copy()
        lane_id[outside] = lanes.lane_at(d_m[outside])
        table["lane_id"] = lane_id
    return make_trajectories(table, lanes)


def _read_csv(path: Path) -> pd.DataFrame:
    if not path.exists():
        raise FileNotFoundError(f"no such trajectory file: {path}")
    if path.is_dir():
        raise ValueError(f"{path} is a directory, not an NGSIM CSV file")
    with path.open("rb") as handle:
        head = handle.read(_MAX_SNIFF_BYTES)
    if not head.strip():
        raise ValueError(f"{path} is empty: expected an NGSIM CSV with a header row")
    if b"\x00" in head:
        raise ValueError(f"{path} is not a CSV text file (it holds binary data)")
    try:
        # utf-8-sig drops the byte-order mark NGSIM exports carry; thousands=","
        # reads quoted numbers such as "1,156".
        return pd.read_csv(path, encoding="utf-8-sig", thousands=",", low_memory=False)
    except UnicodeDecodeError as error:
        raise ValueError(f"{path} is not a UTF-8 CSV text file ({error.reason})") from error
    except pd.errors.EmptyDataError as error:
        raise ValueError(f"{path} is empty: expected an NGSIM CSV with a header row") from error
    except pd.errors.ParserError as error:
        raise ValueError(f"{path} is not a well-formed CSV file: {error}") from error


def _resolve_columns(raw: pd.DataFrame, path: Path) -> dict[str, str]:
    """Map the file's column names onto the documented spelling, ignoring case
    and surrounding blanks (exports differ: ``v_length`` vs ``v_Length``)."""
    documented = {name.lower(): name for name in NGSIM_COLUMNS + (DRIVER_STYLE_COLUMN,)}
    mapping = {}
    for column in raw.columns:
        key = str(column).strip().lower()
        if key in documented:
            mapping[column] = documented[key]
    missing = [name for name in REQUIRED_NGSIM_COLUMNS if name not in mapping.values()]
    if missing:
        raise ValueError(
            f"{path} is missing NGSIM column(s) {missing} (found columns: "
            f"{[str(c) for c in raw.columns][:30]})"
        )
    return mapping


def _filter_location(raw: pd.DataFrame, location: str | None, path: Path) -> pd.DataFrame:
    if len(raw) == 0:
        raise ValueError(f"{path} has a header but no data rows")
    if "Location" not in raw.columns:
        if location is not None:
            raise ValueError(f"{path} has no Location column, so it cannot be filtered to "
                             f"location {location!r}")
        return raw
    names = raw["Location"].fillna("").astype(str).str.strip().str.lower()
    available = sorted(names.unique().tolist())
    if location is None:
        if len(available) > 1:
            raise ValueError(f"{path} holds several locations {available}; choose one "
                             "(location=..., --location)")
        return raw
    keep = names == location.strip().lower()
    if not keep.any():
        raise ValueError(f"unknown location {location!r}: {path} holds {available}")
    return raw[keep.to_numpy()]


def _check_last_line(path: Path, columns: int, rows: int) -> None:
    """A file cut off mid-line (an interrupted download or copy) ends without a newline
    in a row with fewer fields than the header: refused, rather than read with a row of
    missing values."""
    import csv
    import io

    with path.open("rb") as handle:
        handle.seek(max(0, path.stat().st_size - _TAIL_BYTES))
        tail = handle.read()
    if not tail or tail.endswith((b"\n", b"\r")):
        return
    last = tail.splitlines()[-1].decode("utf-8", errors="replace")
    fields = next(csv.reader(io.StringIO(last)), [])
    if len(fields) < columns:
        raise ValueError(
            f"{path}: the last line (data row {rows}) is cut off after {len(fields)} of "
            f"{columns} fields, with no line end: the file looks truncated (an interrupted "
            "download or copy?); fetch it again")


def _first_bad(values: np.ndarray, bad: np.ndarray) -> str:
    first = int(np.flatnonzero(bad)[0])
    return f"{int(bad.sum())} value(s), first at data row {first + 1} ({values[first]:g})"


def _check_ids(table: pd.DataFrame, path: Path) -> None:
    """Vehicle, frame and lane ids are whole numbers; vehicle and frame ids are not
    negative (negated frame ids would run time backwards, swapping left and right)."""
    for column, source in (("vehicle_id", "Vehicle_ID"), ("frame", "Frame_ID"),
                           ("lane_id", "Lane_ID")):
        values = table[column].to_numpy(dtype=float)
        fractional = values != np.round(values)
        if fractional.any():
            found = _first_bad(values, fractional)
            raise ValueError(f"{path}: column {source!r} has fractional {found}; expected "
                             "whole-number ids")
        if column != "lane_id" and (values < 0).any():
            found = _first_bad(values, values < 0)
            raise ValueError(f"{path}: column {source!r} has negative {found}; expected ids "
                             "counting up from 0 (negated?)")


def _metric_hint(value_m: float, plausible_m: tuple[float, float]) -> str:
    """A hint when ``value_m``, implausible as read from feet, is plausible as metres."""
    low, high = plausible_m
    return (" - the file looks metric (NGSIM columns are in feet)"
            if low <= value_m / FOOT_M <= high else "")


def _check_lane_width(lanes: LaneLayout, path: Path) -> None:
    if lanes.lane_count < 2:  # one lane: its width is not measured, only assumed
        return
    width = float(np.median(lanes.lane_widths_m))
    low, high = PLAUSIBLE_LANE_WIDTH_M
    if not low <= width <= high:
        hint = _metric_hint(width, PLAUSIBLE_LANE_WIDTH_M)
        raise ValueError(f"{path}: lanes are {width:.2f} m wide (median, from Local_X read "
                         f"as feet); expected {low}-{high} m{hint}")


def _check_plausible(table: pd.DataFrame, path: Path) -> None:
    """Speeds and vehicle sizes a highway can hold, in SI after the feet conversion."""
    speed = table["speed_mps"].to_numpy()
    if (speed < 0).any():
        raise ValueError(f"{path}: column 'v_Vel' has negative "
                         f"{_first_bad(speed / FOOT_M, speed < 0)}; expected speeds >= 0")
    if (speed > MAX_PLAUSIBLE_SPEED_MPS).any():
        found = _first_bad(speed / FOOT_M, speed > MAX_PLAUSIBLE_SPEED_MPS)
        limit_fps = MAX_PLAUSIBLE_SPEED_MPS / FOOT_M
        raise ValueError(
            f"{path}: column 'v_Vel' has {found} above {limit_fps:.0f} ft/s "
            f"({MAX_PLAUSIBLE_SPEED_MPS:g} m/s); expected speeds in feet per second")
    lengths = table.groupby("vehicle_id")["length_m"].median().to_numpy()
    length = float(np.median(lengths))
    low, high = PLAUSIBLE_VEHICLE_LENGTH_M
    if not low <= length <= high:
        hint = _metric_hint(length, PLAUSIBLE_VEHICLE_LENGTH_M)
        raise ValueError(f"{path}: vehicles are {length:.2f} m long (median of v_Length read "
                         f"as feet); expected {low:g}-{high:g} m{hint}")


def _numeric_column(raw: pd.DataFrame, name: str, path: Path) -> np.ndarray:
    values = pd.to_numeric(raw[name], errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{path}: column {name!r} has {int(bad.sum())} missing or non-numeric value(s), "
            f"first at data row {first + 1} ({raw[name].iloc[first]!r})"
        )
    return values


def write_ngsim(
    trajectories: Trajectories, path: str | os.PathLike[str], location: str = "highway-env"
) -> Path:
    """Write trajectories in the 25-column NGSIM layout (feet), plus
    ``Driver_Style`` when the table knows the drivers' styles.

    The file is written to a temporary sibling and moved into place, so an
    existing file is never left half-written.
    """
    path = Path(path)
    table = trajectories.table
    frames_per_vehicle = table.groupby("vehicle_id")["frame"].transform("size")
    speed_fps = table["speed_mps"].to_numpy() / FOOT_M
    s_ft = table["s_m"].to_numpy() / FOOT_M
    preceding = table["preceding_id"].to_numpy()
    space_headway_ft = _space_headway_ft(table, s_ft)
    time_headway_s = np.where(
        (preceding > 0) & (speed_fps > 0.1), space_headway_ft / np.maximum(speed_fps, 0.1), 0.0
    )
    zeros = np.zeros(len(table), dtype=np.int64)
    out = pd.DataFrame({
        "Vehicle_ID": table["vehicle_id"],
        "Frame_ID": table["frame"],
        "Total_Frames": frames_per_vehicle,
        "Global_Time": np.round(table["time_s"].to_numpy() * 1000).astype(np.int64),
        "Local_X": np.round(table["d_m"].to_numpy() / FOOT_M, 4),
        "Local_Y": np.round(s_ft, 4),
        "Global_X": np.round(table["d_m"].to_numpy() / FOOT_M, 4),
        "Global_Y": np.round(s_ft, 4),
        "v_Length": np.round(table["length_m"].to_numpy() / FOOT_M, 4),
        "v_Width": np.round(table["width_m"].to_numpy() / FOOT_M, 4),
        "v_Class": table["vehicle_class"],
        "v_Vel": np.round(speed_fps, 4),
        "v_Acc": np.round(table["acceleration_mps2"].to_numpy() / FOOT_M, 4),
        "Lane_ID": table["lane_id"],
        "O_Zone": zeros, "D_Zone": zeros, "Int_ID": zeros, "Section_ID": zeros,
        "Direction": zeros, "Movement": zeros,
        "Preceding": preceding,
        "Following": table["following_id"],
        "Space_Headway": np.round(space_headway_ft, 4),
        "Time_Headway": np.round(time_headway_s, 4),
        "Location": location,
    })
    if (table["driver_style"] != "").any():
        out[DRIVER_STYLE_COLUMN] = table["driver_style"]
    with atomic_path(path) as temporary, temporary.open("x", newline="") as stream:
        out.to_csv(stream, index=False)
    return path


def _space_headway_ft(table: pd.DataFrame, s_ft: np.ndarray) -> np.ndarray:
    """Front-to-front distance to the preceding vehicle [ft] (NGSIM's definition), 0 if none."""
    preceding = table["preceding_id"].to_numpy()
    keys = pd.MultiIndex.from_arrays([table["vehicle_id"], table["frame"]])
    wanted = pd.MultiIndex.from_arrays([preceding, table["frame"].to_numpy()])
    rows = keys.get_indexer(wanted)
    found = (preceding > 0) & (rows >= 0)
    headway = np.zeros(len(table))
    headway[found] = s_ft[rows[found]] - s_ft[found]
    return headway
