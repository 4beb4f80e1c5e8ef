"""Scoring and presentation: Wilson intervals, the JSON summary, CSV rows,
comparison tables, a PNG bar chart, and an annotated GIF of an episode."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from predictors.outputs import atomic_path, write_json_atomic
from sims.episode import CSV_COLUMNS, EpisodeResult, jerk_percentile

Z_95 = 1.959963984540054  # two-sided 95 % standard normal quantile


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (e.g. the collision rate).

    Unlike the normal approximation it stays inside [0, 1] and is not empty at
    0 or ``trials`` successes: 0 collisions in 300 episodes gives [0, 0.0126].
    """
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in [0, {trials}], got {successes}")
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z / (1 + z2 / trials) * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials**2))
    # at 0 (or all) successes the bound is exactly 0 (1); the formula leaves round-off
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == trials else min(1.0, centre + half)
    return lo, hi


def paired_speed_gain(results: Sequence[EpisodeResult], reference: Sequence[EpisodeResult],
                      resamples: int = 2000, seed: int = 0) -> dict[str, Any]:
    """Mean-speed gain of ``results`` over ``reference`` on the same episode seeds,
    mean_speed / reference mean_speed - 1 (time-weighted as in :func:`summarize`), with
    a 95 % paired bootstrap interval: episodes are resampled together with their
    reference twins, so the traffic each seed brings cancels out of the spread. Seeded:
    the same results give the same interval."""
    mine = {r.seed: r for r in results}
    theirs = {r.seed: r for r in reference}
    seeds = sorted(set(mine) & set(theirs))
    if not seeds:
        raise ValueError("no episode seeds in common to compare")
    if resamples < 1:
        raise ValueError(f"resamples must be at least 1, got {resamples}")
    # per episode: distance (speed x duration) and duration, planner and reference
    d = np.array([[mine[k].mean_speed_mps * mine[k].duration_s, mine[k].duration_s,
                   theirs[k].mean_speed_mps * theirs[k].duration_s, theirs[k].duration_s]
                  for k in seeds])
    if not (np.all(d[:, [1, 3]] > 0) and d[:, 2].sum() > 0):
        # a zero-length episode, or a reference that never moved: no ratio to give
        raise ValueError("paired_speed_gain: every episode needs a positive duration and "
                         "the reference a positive distance")

    def gain(rows: np.ndarray) -> np.ndarray:
        sums = rows.sum(axis=-2)
        return (sums[..., 0] / sums[..., 1]) / (sums[..., 2] / sums[..., 3]) - 1.0

    picks = np.random.default_rng(seed).integers(0, len(seeds), size=(resamples, len(seeds)))
    with np.errstate(divide="ignore", invalid="ignore"):
        # a resample of only standing reference episodes has no ratio: left out
        samples = gain(d[picks])
    lo, hi = np.percentile(samples[np.isfinite(samples)], [2.5, 97.5])
    return {"reference": reference[0].planner, "episodes": len(seeds),
            "gain": float(gain(d)), "ci95": [float(lo), float(hi)]}


def speed_gain_table(summaries: Sequence[dict[str, Any]]) -> str:
    """One line per planner and scenario that carries a ``speed_vs_reference``."""
    lines = []
    for s in summaries:
        g = s.get("speed_vs_reference")
        if g:
            lines.append(f"{s['planner']} vs {g['reference']} on {s['scenario']}: mean speed "
                         f"{100 * g['gain']:+.1f} % (95 % paired bootstrap CI "
                         f"[{100 * g['ci95'][0]:+.1f}, {100 * g['ci95'][1]:+.1f}] %, "
                         f"{g['episodes']} episodes)")
    return "\n".join(lines)


def summarize(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    """The JSON summary of one planner on one scenario."""
    if not results:
        raise ValueError("no episode results to summarize")
    n = len(results)
    collisions = sum(r.collided for r in results)
    lo, hi = wilson_interval(collisions, n)
    times = np.concatenate([np.asarray(r.decision_ms, dtype=float) for r in results]) \
        if any(r.decision_ms for r in results) else np.zeros(1)
    duration = sum(r.duration_s for r in results)
    return {
        "planner": results[0].planner,
        "scenario": results[0].scenario,
        "episodes": n,
        "collisions": int(collisions),
        "collision_rate": collisions / n,
        "collision_rate_ci95": [lo, hi],
        # DiLu's metric: the share of episodes without a crash
        "success_rate": (n - collisions) / n,
        "success_rate_ci95": [1.0 - hi, 1.0 - lo],
        "ego_at_fault_collisions": int(sum(r.ego_at_fault for r in results)),
        # time-weighted: a crashed short episode counts for its duration only
        "mean_speed": float(sum(r.mean_speed_mps * r.duration_s for r in results)
                            / max(duration, 1e-9)),
        "distance_m": float(np.mean([r.distance_m for r in results])),
        "lane_changes_per_episode": float(np.mean([r.lane_changes for r in results])),
        "min_ttc_s_p5": float(np.percentile([r.min_ttc_s for r in results], 5)),
        "rms_jerk": float(np.mean([r.rms_jerk_mps3 for r in results])),
        # applied jerk over all steps of all episodes (the MPC's limit is the target)
        "jerk_p99_mps3": _pooled_jerk_p99(results),
        "decision_ms": {"p50": float(np.percentile(times, 50)),
                        "p99": float(np.percentile(times, 99))},
        "wall_s_per_episode": float(np.mean([r.wall_s for r in results])),
        # fallbacks after planner errors (an observation it could not act on, a failure)
        "planner_errors": int(sum(r.planner_errors for r in results)),
        "fallbacks": int(sum(r.fallbacks for r in results)),
        "best_efforts": int(sum(r.best_efforts for r in results)),
    }


def _pooled_jerk_p99(results: Sequence[EpisodeResult]) -> float:
    """99th percentile of |applied jerk| over every step of the ``results`` that carry
    their samples; if none does (results rebuilt from CSV rows), the largest episode p99
    (NaN if none has one)."""
    steps = [r.applied_jerk_mps3 for r in results if r.applied_jerk_mps3]
    if steps:
        return jerk_percentile(np.concatenate([np.asarray(s) for s in steps]), 99.0)
    own = [r.jerk_p99_mps3 for r in results if np.isfinite(r.jerk_p99_mps3)]
    return float(max(own)) if own else float("nan")


def write_csv(results: Sequence[EpisodeResult], path: str | Path) -> Path:
    """One row per episode, written atomically (never a half-written file)."""
    path = Path(path)
    with atomic_path(path) as temporary, temporary.open("x", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(CSV_COLUMNS))
        writer.writeheader()
        for result in results:
            writer.writerow(result.row())
    return path


def write_json(data: Any, path: str | Path) -> Path:
    """Strict JSON, written atomically: a NaN or infinity is written as null
    (:func:`predictors.outputs.to_strict_json`)."""
    return write_json_atomic(data, path)


TABLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("planner", "planner"), ("scenario", "scenario"), ("episodes", "n"),
    ("collisions", "crashes"), ("collision_rate", "rate"), ("collision_rate_ci95", "95% CI"),
    ("success_rate", "success"),
    ("ego_at_fault_collisions", "at fault"), ("mean_speed", "speed m/s"),
    ("lane_changes_per_episode", "LC/ep"), ("min_ttc_s_p5", "TTC p5 s"),
    ("rms_jerk", "jerk"), ("jerk_p99_mps3", "jerk p99"), ("decision_ms", "ms p50/p99"),
)


def comparison_table(summaries: Sequence[dict[str, Any]]) -> str:
    """An aligned plain-text table, one row per summary."""
    def cell(key: str, value: Any) -> str:
        if key == "collision_rate_ci95":
            return f"[{value[0]:.3f}, {value[1]:.3f}]"
        if key == "decision_ms":
            return f"{value['p50']:.1f}/{value['p99']:.1f}"
        if isinstance(value, float):
            return f"{value:.3f}" if key in ("collision_rate", "success_rate") else f"{value:.2f}"
        return str(value)

    rows = [[title for _, title in TABLE_COLUMNS]]
    rows += [[cell(key, s[key]) for key, _ in TABLE_COLUMNS] for s in summaries]
    widths = [max(len(r[i]) for r in rows) for i in range(len(TABLE_COLUMNS))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
             for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def bar_chart(summaries: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Collision rate with its Wilson 95 % interval and mean speed, per planner and
    scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    scenarios = list(dict.fromkeys(s["scenario"] for s in summaries))
    planners = list(dict.fromkeys(s["planner"] for s in summaries))
    by_key = {(s["planner"], s["scenario"]): s for s in summaries}
    width = 0.8 / len(planners)
    x = np.arange(len(scenarios))
    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 2.2 * len(scenarios) + 4), 4.0))
    for k, planner in enumerate(planners):
        rates, err_lo, err_hi, speeds = [], [], [], []
        for scenario in scenarios:
            s = by_key.get((planner, scenario))
            rate = s["collision_rate"] if s else np.nan
            lo, hi = s["collision_rate_ci95"] if s else (np.nan, np.nan)
            rates.append(rate)
            err_lo.append(rate - lo)
            err_hi.append(hi - rate)
            speeds.append(s["mean_speed"] if s else np.nan)
        offset = x + (k - (len(planners) - 1) / 2) * width
        axes[0].bar(offset, rates, width, yerr=[err_lo, err_hi], capsize=3, label=planner)
        axes[1].bar(offset, speeds, width, label=planner)
    axes[0].set_ylabel("collision rate (Wilson 95 % CI)")
    axes[1].set_ylabel("mean speed [m/s]")
    for ax in axes:
        ax.set_xticks(x, scenarios, rotation=20)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylim(bottom=0.0)
    axes[0].legend(fontsize=8)
    n = sorted({s["episodes"] for s in summaries})
    fig.suptitle(f"closed-loop highway-env, {', '.join(map(str, n))} episodes per bar")
    fig.tight_layout()
    with atomic_path(path) as temporary:
        fig.savefig(temporary, dpi=110)
    plt.close(fig)
    return path


# -- video ----------------------------------------------------------------------
class FrameRecorder:
    """A ``run_episode(on_step=...)`` hook: renders every ``every``-th step and draws
    the planned trajectory and the intent probabilities onto the frame."""

    def __init__(self, every: int = 1) -> None:
        self.every = every
        self.frames: list[np.ndarray] = []
        self._step = 0

    def __call__(self, world: Any, observation: Any, decision: Any) -> None:
        step = self._step
        self._step += 1
        if step % self.every:
            return
        frame = world.render()
        self.frames.append(annotate_frame(frame, world, observation, decision))

    def save(self, path: str | Path, fps: float = 10.0) -> Path:
        import imageio.v2 as imageio

        if not self.frames:
            raise ValueError("no frames were recorded")
        path = Path(path)
        with atomic_path(path) as temporary:
            if path.suffix.lower() == ".gif":
                imageio.mimsave(temporary, list[Any](self.frames), duration=1.0 / fps, loop=0)
            else:
                imageio.mimsave(temporary, list[Any](self.frames), fps=fps)
        return path


def annotate_frame(frame: np.ndarray, world: Any, observation: Any, decision: Any
                   ) -> np.ndarray:
    """The rendered frame with the planned path (green), each track's intent
    P(left)/P(keep)/P(right) and a status line."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(np.ascontiguousarray(frame))
    draw = ImageDraw.Draw(image)
    surface = getattr(getattr(world.base, "viewer", None), "sim_surface", None)
    half = 0.5 * world.lane_width_m
    if surface is not None:
        traj = decision.trajectory
        points = [surface.pos2pix(float(s), float(d) - half)
                  for s, d in zip(traj.s_m, traj.d_m, strict=True)]
        if len(points) >= 2:
            draw.line(points, fill=(0, 200, 0), width=3)
        for track in observation.tracks:
            intent = decision.intents.get(track.track_id)
            if intent is None:
                continue
            p = intent.probabilities
            x, y = surface.pos2pix(track.s - 2.5, track.d - half - 2.2)
            if 0 <= x < image.width and 0 <= y < image.height:
                draw.text((x, y), f"{p[0]:.1f}/{p[1]:.1f}/{p[2]:.1f}", fill=(255, 255, 255))
    ego = observation.ego
    status = (f"t={observation.time_s:4.1f}s  {decision.action:<5}  lane {ego.lane_id}"
              f"->{decision.target_lane_id}  v={ego.speed_mps:4.1f} m/s  "
              f"a={decision.acceleration_mps2:+.1f}  intents L/K/R")
    draw.rectangle([0, 0, image.width, 14], fill=(255, 255, 255))
    draw.text((4, 1), status, fill=(0, 0, 0))
    return np.asarray(image)
