"""Chance-constraint tightening and risk allocation (pure functions).

A gap constraint with vehicle i in intent mode m at step k,
``gap_k >= g_min``, holds with probability at least ``1 - eps_im`` when the
other vehicle's position is Gaussian with std ``sigma_im(k)`` if the
deterministic constraint is tightened to

    gap_k >= g_min + z_{1 - eps_im} * sigma_im(k),    z_q = Phi^{-1}(q).

The risk budget ``epsilon`` of one manoeuvre is split over the (vehicle, mode)
pairs that can come near the ego with Boole's inequality:

    P(any violation) <= sum_i sum_m p_im P(violation_i | m) <= epsilon.

Modes whose probability is below a floor get no constraint at all (the least
likely first, up to half the budget); their probability mass is charged to the
budget as if they always violated it, and the rest is shared equally among the
kept pairs, so a kept pair gets the conditional risk
``eps_im = (epsilon - charged) / (n_kept * p_im)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri

MAX_CONDITIONAL_RISK = 0.5
"""Conditional risks are capped here so that a tightening is never negative."""


def gaussian_quantile(probability: np.ndarray | float) -> np.ndarray:
    """z with Phi(z) = probability (the standard normal quantile)."""
    p = np.asarray(probability, dtype=float)
    if np.any((p <= 0.0) | (p >= 1.0)):
        raise ValueError(f"quantile probability must lie in (0, 1), got {probability}")
    return np.asarray(ndtri(p))


def tightening(sigma_m: np.ndarray | float, risk: np.ndarray | float) -> np.ndarray:
    """Back-off [m] so that P(violation) <= risk for a Gaussian error of std sigma_m:
    ``z_{1 - risk} * sigma_m`` (broadcasts)."""
    sigma = np.asarray(sigma_m, dtype=float)
    if np.any(sigma < 0):
        raise ValueError("sigma must be non-negative")
    return gaussian_quantile(1.0 - np.asarray(risk, dtype=float)) * sigma


@dataclass(frozen=True)
class RiskAllocation:
    """conditional_risk: (n, 3) P(violation | mode) allowed per kept pair, NaN where
    the pair gets no constraint; kept: (n, 3) bool; charged: probability mass of
    the dropped modes; budget: the manoeuvre's total risk."""

    conditional_risk: np.ndarray
    kept: np.ndarray
    charged: float
    budget: float


def allocate_risk(
    mode_probabilities: np.ndarray,
    active: np.ndarray,
    budget: float,
    probability_floor: float,
) -> RiskAllocation:
    """Split ``budget`` over the active (vehicle, mode) pairs (Boole's inequality).

    mode_probabilities: (n, 3) intent probabilities; active: (n, 3) bool, the
    pairs that come laterally close to the ego within the horizon. Active pairs
    with probability below ``probability_floor`` are dropped and charged, the least
    likely first, while the dropped mass stays within half the budget.
    """
    p = np.asarray(mode_probabilities, dtype=float)
    act = np.asarray(active, dtype=bool) & (p > 0.0)
    if p.shape != act.shape:
        raise ValueError(f"mode_probabilities {p.shape} and active {act.shape} differ in shape")
    if not 0.0 < budget < 1.0:
        raise ValueError(f"risk budget must lie in (0, 1), got {budget}")
    # Drop the least likely modes first, as long as their mass fits in half the
    # budget: dropping all or none would turn a 1e-4 cut-in right beside the ego into
    # a hard constraint as soon as the other small modes add up to half the budget.
    candidates = np.flatnonzero((act & (p < probability_floor)).ravel())
    candidates = candidates[np.argsort(p.ravel()[candidates], kind="stable")]
    fits = np.cumsum(p.ravel()[candidates]) <= 0.5 * budget
    flat_dropped = np.zeros(p.size, dtype=bool)
    flat_dropped[candidates[fits]] = True
    dropped = flat_dropped.reshape(p.shape)
    charged = float(p[dropped].sum())
    kept = act & ~dropped
    risk = np.full(p.shape, np.nan)
    n_kept = int(kept.sum())
    if n_kept:
        share = (budget - charged) / n_kept
        risk[kept] = np.minimum(share / p[kept], MAX_CONDITIONAL_RISK)
    return RiskAllocation(risk, kept, charged, budget)


REACH_QUANTILE = 5.0
"""Least spread of the reachability test [std] (z = 5: a conditional risk of 3e-7);
see :func:`reach_quantile` for the one that covers a given budget."""


def reach_quantile(budget: float, vehicles: int) -> float:
    """A spread [std] beyond any tightening :func:`allocate_risk` can ask for with
    ``budget`` over ``vehicles`` x 3 modes: a kept pair gets a conditional risk of at
    least (budget / 2) / (3 n) (at most half the budget is charged, p <= 1)."""
    smallest_risk = 0.5 * budget / (3 * max(vehicles, 1))
    return max(REACH_QUANTILE, float(gaussian_quantile(1.0 - smallest_risk)))


def can_reach_ego(
    rel_s_m: np.ndarray,
    speed_mps: np.ndarray,
    sigma_s_m: np.ndarray,
    half_lengths_m: np.ndarray,
    ahead: np.ndarray,
    ego_s_range_m: tuple[np.ndarray, np.ndarray],
    ego_speed_max_mps: np.ndarray,
    t_s: np.ndarray,
    *,
    min_gap_m: float,
    leader_headway_s: float,
    follower_headway_s: float,
    follower_acceleration_mps2: float,
    quantile: float = REACH_QUANTILE,
) -> np.ndarray:
    """(n,) whether a vehicle's gap constraint could bind on some ego plan within
    the horizon; a vehicle that cannot reach the ego needs no intent and no share
    of the risk budget (Boole's sum only runs over events that can happen).

    rel_s_m, speed_mps, sigma_s_m: (n, N) predicted position relative to the
    ego's current one, speed and position std at ``t_s`` (N,); half_lengths_m:
    (n,); ahead: (n,) leader (True) or follower; ego_s_range_m: the ego's
    least and greatest reachable position (N,) each under its dynamic limits,
    ego_speed_max_mps (N,) its speed on the fastest plan. A leader can bind if
    the fastest ego plan comes within its gap (at the leader headway), a
    follower if the slowest ego plan lets it come within its gap while it
    accelerates at ``follower_acceleration_mps2`` (its best response never exceeds
    that), both with ``quantile`` spreads (:func:`reach_quantile`).
    """
    s_lo, s_hi = ego_s_range_m
    half = np.asarray(half_lengths_m, dtype=float)[:, None]
    spread = quantile * sigma_s_m
    leader_room = rel_s_m - half - min_gap_m - spread
    leader = (s_hi[None, :] + leader_headway_s * ego_speed_max_mps[None, :] >= leader_room)
    boost = 0.5 * follower_acceleration_mps2 * np.asarray(t_s, dtype=float)[None, :] ** 2
    follower_need = (rel_s_m + boost + half + min_gap_m + spread
                     + follower_headway_s * (speed_mps + follower_acceleration_mps2 * t_s))
    follower = s_lo[None, :] <= follower_need
    return np.where(np.asarray(ahead, dtype=bool), leader.any(axis=1), follower.any(axis=1))
