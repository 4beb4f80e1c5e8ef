"""The risk bound over the whole plan: the others' predictive model, the budget's
allocation over vehicles and modes, and a Monte Carlo check of the bound
(pure functions).

**The predictive model.** Vehicle i in intent mode m moves as

    s_i(t) = mean_s_im(t) + ds0 + dv0 t + a t^2 / 2,       d_i(t) = mean_d_im(t) + sigma_d_i(t) xi

with (ds0, dv0) ~ N(0, P_i) (the tracker's covariance of s and s_dot), an unknown
acceleration a ~ N(0, sigma_a^2) held over the horizon and one lateral factor
xi, a standard normal truncated to |xi| <= LATERAL_BOUND_STD: within a mode a car
keeps to its lane (or its lane change), leaving it is another mode. All are
independent, and independent between vehicles. The mode itself is drawn with
the (left, keep, right) probabilities p_im.

**Why a finite number of random variables.** Every position above is a linear
form c_k . w of one Gaussian vector w = (ds0, dv0, a) of dimension
``RANDOM_DIMENSIONS`` = 3, whose std at step k is sigma_k = |c_k| in whitened
coordinates. If a plan keeps every gap constraint of pair (i, m) tightened by
``r sigma_k`` at every step where the two can overlap laterally (for some
admissible xi), then the plan holds for every w in the ball |w| <= r at once: the
pair's probability of a violation at *any* step of the horizon is at most
P(chi^2_3 > r^2). A white-noise acceleration (the former model) has one random
variable per step and no such bound: per-step tightening gave 5 % per step and
13 % over 5 s.

**The budget.** Boole's inequality over pairs:

    P(any gap promise broken over the plan) <= sum_im p_im P(violation | i, m) <= epsilon.

The promises: to stay behind every vehicle ahead of the ego now while the two can
overlap laterally, and ahead of every vehicle behind it outside the lane its lane
change started from while its footprint is outside that lane. Not promised (neither
constrained nor charged): keeping ahead of a car that follows the ego in its origin
lane, whatever that car does (its headway is its own). The target-lane follower's
response to the plan shifts its mean motion (a deterministic part of the model).

Each pair is either constrained at conditional risk delta_im (radius
``joint_radius(delta_im)``), charged in full (p_im: no constraint), or screened
out (it cannot come near the ego even at radius ``SCREEN_RADIUS``: charged
``p_im * SCREEN_RISK``). :func:`allocate_risk` charges the modes no plan can
respect first, then the least likely ones while they fit in a share of the
budget, and splits the rest equally (water-filling: a pair whose share would
exceed its probability is charged instead).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri
from scipy.stats import norm

RANDOM_DIMENSIONS = 3
"""(ds0, dv0, a): the Gaussian vector behind one vehicle's longitudinal motion."""

LATERAL_BOUND_STD = 2.0
"""[std] the lateral factor's bound: with the 0.5 m saturation of the lateral spread
a car wanders at most 1 m off its mode's path (a 4 m lane, highway-env's, leaves 1 m
either side of a 2 m car: more is a lane change, another mode)."""

MIN_CONDITIONAL_RISK = 1e-9
"""[-] the smallest conditional risk a constrained pair gets (radius ~ 6.6)."""

SCREEN_RISK = 1e-6
"""[-] P(violation | mode) of a pair that cannot reach the ego even at SCREEN_RADIUS."""


def joint_radius(risk: np.ndarray | float) -> np.ndarray:
    """Radius r of the whitened ball that holds w with probability 1 - risk:
    r^2 = chi^2_3 quantile (a plan that keeps a pair's constraints at r sigma_k at
    every step violates them with probability <= risk over the whole horizon).
    risk >= 1 gives 0 (the mean motion)."""
    p = np.asarray(risk, dtype=float)
    if not (p > 0.0).all():  # NaN fails this too
        raise ValueError(f"risk must be positive, got {risk}")
    # scipy.special's inverse survival function directly: chi2.isf is the same call
    # (the same bits) behind ~50 us of argument handling, on 3 values a solve
    return np.sqrt(chdtri(RANDOM_DIMENSIONS, np.minimum(p, 1.0)))


SCREEN_RADIUS = float(joint_radius(SCREEN_RISK))
"""[std] spread of the screening test (about 5.5 for 1e-6)."""


@dataclass(frozen=True)
class RiskAllocation:
    """How one manoeuvre's budget is spent, (n, 3) arrays over (vehicle, mode).

    conditional_risk: delta_im of each constrained pair (NaN elsewhere);
    constrained: pairs with a gap constraint at radius ``joint_radius(delta)``;
    charged: pairs without one, their probability counted in full (charged_mass);
    screened_mass: probability of the screened-out pairs (charged SCREEN_RISK each);
    bound: the resulting bound on P(any violation over the plan), <= budget when
    feasible; feasible: False when the modes no plan can respect already exceed the
    budget (the rest is then allocated as if they were not there: bound > budget).
    """

    conditional_risk: np.ndarray
    constrained: np.ndarray
    charged: np.ndarray
    charged_mass: float
    screened_mass: float
    bound: float
    budget: float
    feasible: bool


def allocate_risk(
    mode_probabilities: np.ndarray,
    active: np.ndarray,
    budget: float,
    *,
    probability_floor: float,
    drop_share: float,
    unavoidable: np.ndarray | None = None,
    order_key: np.ndarray | None = None,
) -> RiskAllocation:
    """Split ``budget`` over the (vehicle, mode) pairs.

    mode_probabilities: (n, 3); active: (n, 3) pairs that can come near the ego
    (the others are screened: SCREEN_RISK each); unavoidable: (n, 3) active pairs
    no plan can respect even at the mean motion (charged first; if their mass
    exceeds the budget the allocation is infeasible). Then active pairs below
    ``probability_floor`` are charged, the least likely first, while everything
    charged stays within ``drop_share * budget``. The rest share what is left
    equally (a pair whose share would be >= its probability is charged instead).
    order_key: (n,) ties between equally likely pairs are broken by this
    (a property of the vehicle, e.g. its distance to the ego: never by track order).
    """
    p = np.asarray(mode_probabilities, dtype=float)
    positive = p > 0.0
    act = np.asarray(active, dtype=bool) & positive
    if p.shape != act.shape or p.ndim != 2:
        raise ValueError(f"mode_probabilities {p.shape} and active {act.shape} differ in shape")
    if not 0.0 < budget < 1.0:
        raise ValueError(f"risk budget must lie in (0, 1), got {budget}")
    must = (np.zeros(p.shape, dtype=bool) if unavoidable is None
            else np.asarray(unavoidable, dtype=bool) & act)
    screened_mass = float(p[~act & positive].sum())
    unavoidable_mass = float(p[must].sum())
    spent = screened_mass * SCREEN_RISK + unavoidable_mass
    charged = must.copy()
    over = spent > budget
    if over:
        # the unavoidable modes alone break the budget: the manoeuvre is infeasible, but
        # the rest is still allocated (as if they were not there) so that its plan and
        # its bound, above the budget, can be compared with the others' when no
        # manoeuvre is feasible
        spent -= unavoidable_mass
    key = (np.zeros(p.shape[0]) if order_key is None
           else np.asarray(order_key, dtype=float))
    flat = np.flatnonzero((act & ~must & (p < probability_floor)).ravel())
    if flat.size:  # (none: nothing to drop, and spent + 0.0 is spent)
        rows = flat // 3
        # least likely first; equal probabilities by the vehicle's key, then the mode
        order = np.lexsort((flat % 3, key[rows], p.ravel()[flat]))
        flat = flat[order]
        room = drop_share * budget - spent
        fits = np.cumsum(p.ravel()[flat]) <= room + 1e-15
        charged.ravel()[flat[fits]] = True
        spent += float(p.ravel()[flat[fits]].sum())
    constrained = act & ~charged
    # water-filling: an equal share that a pair's probability does not need is
    # better spent on charging that pair in full
    while True:
        n = int(np.count_nonzero(constrained))
        if n == 0:
            break
        share = (budget - spent) / n
        cheap = constrained & (p <= share)
        if not cheap.any():
            break
        charged |= cheap
        constrained &= ~cheap
        spent += float(p[cheap].sum())
    risk = np.full(p.shape, np.nan)
    n = int(np.count_nonzero(constrained))
    if n:
        share = max(budget - spent, 0.0) / n
        # nothing left (the unavoidable modes used it all): the tightest radius allowed
        p_kept = p[constrained]
        risk_kept = np.maximum(share / p_kept, MIN_CONDITIONAL_RISK)
        risk[constrained] = risk_kept
        spent += float((p_kept * risk_kept).sum())
    return RiskAllocation(risk, constrained, charged, float(p[charged].sum()), screened_mass,
                          min(spent + (unavoidable_mass if over else 0.0), 1.0), budget, not over)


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
    radius: float = SCREEN_RADIUS,
    follower_sigma_m: np.ndarray | None = None,
) -> np.ndarray:
    """(n,) whether a vehicle's gap constraint could bind on some ego plan within
    the horizon at ``radius`` spreads; one that cannot is screened out (charged
    SCREEN_RISK per mode when radius is SCREEN_RADIUS).

    rel_s_m, speed_mps, sigma_s_m: (n, N) predicted position relative to the
    ego's current one, speed and position std at ``t_s`` (N,); half_lengths_m:
    (n,); ahead: (n,) leader (True) or follower; ego_s_range_m: the ego's
    least and greatest reachable position (N,) each under its dynamic limits,
    ego_speed_max_mps (N,) its speed on the fastest plan. A leader can bind if
    the fastest ego plan comes within its gap (at the leader headway), a
    follower if the slowest ego plan lets it come within its gap while it
    accelerates at ``follower_acceleration_mps2`` (its best response never exceeds
    that). follower_sigma_m: (n, N) std of the follower's constraint form, s + headway
    * s_dot (planner.motion.position_std with the headway); default sigma_s_m.
    """
    s_lo, s_hi = ego_s_range_m
    half = np.asarray(half_lengths_m, dtype=float)[:, None]
    spread = radius * sigma_s_m
    leader_room = rel_s_m - half - min_gap_m - spread
    leader = (s_hi[None, :] + leader_headway_s * ego_speed_max_mps[None, :] >= leader_room)
    boost = 0.5 * follower_acceleration_mps2 * np.asarray(t_s, dtype=float)[None, :] ** 2
    follower_spread = spread if follower_sigma_m is None else radius * follower_sigma_m
    follower_need = (rel_s_m + boost + half + min_gap_m + follower_spread
                     + follower_headway_s * (speed_mps + follower_acceleration_mps2 * t_s))
    follower = s_lo[None, :] <= follower_need
    return np.where(np.asarray(ahead, dtype=bool), leader.any(axis=1), follower.any(axis=1))


@dataclass(frozen=True)
class PlanRiskModel:
    """Everything needed to sample the others' motion around one returned plan and
    judge it against the planner's promises (what `lanechange bench risk` checks).

    track_ids: the others, in the order of every (n, ...) array below.
    Ego plan on t_s (N+1,): s_m, d_m, speed_mps (absolute road coordinates).
    Others, (n, 3, N+1) per mode: mean_s_m, mean_d_m, mean_speed_mps (the follower's
    assumed response included); sigma_d_m (n, N+1) the lateral factor's profile;
    covariance (n, 2, 2) of (s, s_dot); acceleration_std_mps2; probabilities (n, 3);
    leader (n, 3) per mode, the ones the plan must stay behind (ahead of the ego at
    t = 0, or the leader of the gap chosen); follower (n, 3) per mode, the ones behind
    (or the follower of the gap chosen) and outside the ego's origin lane, which the
    plan must stay ahead of while it overlaps them at the steps of follower_steps
    (N+1,), where the ego's footprint is outside that lane;
    branch_step (n, 3): for a mode the plan leaves to a braking branch
    (planner.contingency), the step from which the ego brakes when that mode comes
    (-1: the ego follows the plan); branch_s_m, branch_speed_mps (N+1, N+1): row b is
    the ego braking from step b (NaN for rows no mode uses);
    reach_m (n,) lateral distance below which the two overlap (half widths + margin);
    half_length_m (n,); min_gap_m, leader_headway_s, follower_headway_s: the gap rule.
    """

    track_ids: tuple[int, ...]
    t_s: np.ndarray
    ego_s_m: np.ndarray
    ego_d_m: np.ndarray
    ego_speed_mps: np.ndarray
    mean_s_m: np.ndarray
    mean_d_m: np.ndarray
    mean_speed_mps: np.ndarray
    sigma_d_m: np.ndarray
    covariance: np.ndarray
    acceleration_std_mps2: float
    probabilities: np.ndarray
    leader: np.ndarray
    follower: np.ndarray
    follower_steps: np.ndarray
    branch_step: np.ndarray
    branch_s_m: np.ndarray
    branch_speed_mps: np.ndarray
    reach_m: np.ndarray
    half_length_m: np.ndarray
    min_gap_m: float
    leader_headway_s: float
    follower_headway_s: float
    bound: float


def monte_carlo_violation(model: PlanRiskModel, samples: int,
                          rng: np.random.Generator, chunk: int = 2000) -> float:
    """Fraction of ``samples`` draws of everyone's (mode, w) in which the ego breaks a
    gap promise at some step 1..N: a leader within min_gap + leader_headway * v_ego
    ahead while the two overlap laterally, or a follower within min_gap +
    follower_headway * v_follower behind while they overlap at a step of
    ``follower_steps``. The ego follows the plan, or, when a draw has a mode with a
    braking branch, the branch of the earliest such mode (the policy the planner
    promises: it brakes once the cut-in shows). Steps only (between grid points the
    check is not made)."""
    n = model.probabilities.shape[0]
    if n == 0:
        return 0.0
    t = model.t_s[1:]
    ego_d = model.ego_d_m[1:]
    # the ego's motion per branch step: row N+1 (never a branch step) is the plan itself
    ego_s_rows = np.vstack([model.branch_s_m, model.ego_s_m[None, :]])[:, 1:]
    ego_v_rows = np.vstack([model.branch_speed_mps, model.ego_speed_mps[None, :]])[:, 1:]
    plan_row = ego_s_rows.shape[0] - 1
    branch_step = np.where(model.branch_step < 0, plan_row, model.branch_step)  # (n, 3)
    cum = np.cumsum(model.probabilities, axis=1)
    cum[:, -1] = 1.0
    chol = np.linalg.cholesky(model.covariance + 1e-12 * np.eye(2))  # (n, 2, 2)
    violations = 0
    done = 0
    while done < samples:
        m = min(chunk, samples - done)
        u = rng.random((m, n, 1))
        mode = (u > cum[None, :, :]).sum(axis=2)  # (m, n)
        z = rng.standard_normal((m, n, 3))
        ds_dv = np.einsum("nij,mnj->mni", chol, z[..., :2])  # (m, n, 2)
        acc = model.acceleration_std_mps2 * z[..., 2]
        xi = truncated_normal(rng, (m, n), LATERAL_BOUND_STD)
        idx_n = np.arange(n)[None, :]
        row = branch_step[idx_n, mode].min(axis=1)  # (m,) the earliest branch drawn
        ego_s, ego_v = ego_s_rows[row][:, None, :], ego_v_rows[row][:, None, :]  # (m, 1, N)
        mean_s = model.mean_s_m[idx_n, mode][..., 1:]  # (m, n, N)
        mean_v = model.mean_speed_mps[idx_n, mode][..., 1:]
        mean_d = model.mean_d_m[idx_n, mode][..., 1:]
        s = (mean_s + ds_dv[..., 0, None] + ds_dv[..., 1, None] * t
             + 0.5 * acc[..., None] * t * t)
        v = mean_v + ds_dv[..., 1, None] + acc[..., None] * t
        d = mean_d + model.sigma_d_m[None, :, 1:] * xi[..., None]
        overlap = np.abs(d - ego_d) < model.reach_m[None, :, None]
        half = model.half_length_m[None, :, None]
        lead_break = (model.leader[idx_n, mode][..., None]
                      & (s - half - model.min_gap_m < ego_s + model.leader_headway_s * ego_v))
        follow_break = (model.follower[idx_n, mode][..., None]
                        & model.follower_steps[None, None, 1:]
                        & (ego_s - half - model.min_gap_m < s + model.follower_headway_s * v))
        broken = (overlap & (lead_break | follow_break)).any(axis=(1, 2))
        violations += int(broken.sum())
        done += m
    return violations / samples


def truncated_normal(rng: np.random.Generator, shape: tuple[int, ...], bound: float
                     ) -> np.ndarray:
    """Standard normal draws conditioned on |x| <= bound (inverse-CDF sampling)."""
    lo = norm.cdf(-bound)
    return np.asarray(norm.ppf(lo + (1.0 - 2.0 * lo) * rng.random(shape)))
