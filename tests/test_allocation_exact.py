"""``exact`` (and ``proportional_fair``) against cvxpy + Clarabel on random instances of P2.

The reference solves P2 in convex form in MHz / W / Mbps: variables ``b, p, r, s``,
``r_k <= b_k log2(1 + a_k p_k / b_k)`` as ``-rel_entr(b, b + a p) / ln 2``, ``sum r <= C_f``,
``r_k >= R_min - s_k``, ``0 <= s <= R_min/10``, then lexicographically: least ``sum s`` first,
then the largest ``sum r`` with ``sum s`` held at ``exact``'s own total slack (a bound that
``exact``'s feasible point meets, so the second solve is never numerically infeasible; the
first check already holds that total slack at cvxpy's minimum). All instances of one fronthaul
value are solved by ``exact`` in one padded batch (inactive padding users).

Solver numerics (issue 12): a new cvxpy or Clarabel release may fail or flag "inaccurate" on a
few of these badly scaled instances (gains span eight decades). ``solve`` tries a short chain
of solvers and accepts only a certain answer ("optimal" or "infeasible"); an instance that no
solver settles is counted as ``unsolved`` and skipped, and every test asserts that count stays
at most ``MAX_UNSOLVED`` of its instances, so the check cannot quietly turn into no check.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from aeronet.allocation.common import check_allocation
from aeronet.allocation.exact import ExactAllocator
from aeronet.interfaces import Budget

cp = pytest.importorskip("cvxpy")

LN2 = math.log(2.0)
B_HZ, P_W, RMIN = 20e6, 2.0, 1e6

# Tried in order until one is sure. Clarabel's default equilibration is what makes 0.11 report
# "inaccurate" or fail on instances whose gains span many decades; without it Clarabel settles
# most of those. SCS (first-order, installed with cvxpy) is the last resort.
SOLVERS: tuple[dict, ...] = (
    {"solver": "CLARABEL"},
    {"solver": "CLARABEL", "equilibrate_enable": False},
    {"solver": "SCS", "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 20_000},
)
MAX_UNSOLVED = 0.1  # share of a test's instances that may go unsettled by every solver


class Unsolved(Exception):
    """No solver in ``SOLVERS`` returned a certain status for this problem."""


def solve(prob) -> bool:
    """Solve ``prob`` with the first solver of ``SOLVERS`` that is sure of its answer.

    Returns True (optimal; ``prob.value`` is set) or False (infeasible); raises ``Unsolved``
    when every solver errs or is only "inaccurate".
    """
    for opts in SOLVERS:
        try:
            with warnings.catch_warnings():  # "may be inaccurate": the status says it, handled
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(**opts)
        except cp.SolverError:
            continue
        if prob.status == "optimal":
            return True
        if prob.status == "infeasible":
            return False
    raise Unsolved(prob.status)


def assert_few_unsolved(unsolved: int, total: int) -> None:
    """The skipped share stays small: a broken solver must not hollow out the check."""
    assert unsolved <= MAX_UNSOLVED * total, f"{unsolved} of {total} instances unsolved"


def channel_gains(rng: np.random.Generator, k: int, nlos: float) -> np.ndarray:
    """``a_k`` [Hz/W]: 100-224 m links, LoS (2.2, Rician K=10) or NLoS (3.5, Rayleigh)."""
    d = np.sqrt(rng.uniform(0.0, 200.0, k) ** 2 + 100.0**2)
    los = rng.random(k) > nlos
    kf = 10.0
    h_los = np.sqrt(kf / (kf + 1)) + np.sqrt(0.5 / (kf + 1)) * (
        rng.normal(size=k) + 1j * rng.normal(size=k)
    )
    fading = np.where(los, np.abs(h_los) ** 2, rng.exponential(size=k))
    return 1e-5 * d ** np.where(los, -2.2, -3.5) * fading / 1e-20


def _resources(a_mhz: np.ndarray, cf_mbps: float):
    """Variables ``b, p, r`` and the rate, fronthaul and budget constraints (MHz, W, Mbps)."""
    k = a_mhz.size
    b, p, r = cp.Variable(k, nonneg=True), cp.Variable(k, nonneg=True), cp.Variable(k)
    cons = [
        r <= -cp.rel_entr(b, b + cp.multiply(a_mhz, p)) / LN2,
        cp.sum(r) <= cf_mbps,
        cp.sum(b) <= B_HZ / 1e6,
        cp.sum(p) <= P_W,
    ]
    return r, cons


def _constraints(a_mhz: np.ndarray, cf_mbps: float):
    r, cons = _resources(a_mhz, cf_mbps)
    s = cp.Variable(a_mhz.size)
    return r, s, [*cons, r >= 1.0 - s, s >= 0, s <= 0.1]


def least_slack(a_hz: np.ndarray, cf_bps: float) -> float | None:
    """Least total slack in Mbps, or None if infeasible (raises ``Unsolved``)."""
    _, s, cons = _constraints(a_hz / 1e6, cf_bps / 1e6)
    first = cp.Problem(cp.Minimize(cp.sum(s)), cons)
    return max(float(first.value), 0.0) if solve(first) else None


def largest_sum_rate(a_hz: np.ndarray, cf_bps: float, slack_mbps: float) -> float:
    """Largest sum rate in Mbps with total slack at most ``slack_mbps`` (raises ``Unsolved``).

    ``slack_mbps`` is ``exact``'s own total slack: its point is feasible here, so this solve
    cannot be infeasible (cvxpy's own minimum, a hair low when "inaccurate", could make it so).
    """
    r, s, cons = _constraints(a_hz / 1e6, cf_bps / 1e6)
    second = cp.Problem(cp.Maximize(cp.sum(r)), [*cons, cp.sum(s) <= slack_mbps + 1e-9])
    if not solve(second):
        raise Unsolved("infeasible at exact's own slack")
    return float(second.value)


def solve_batch(gains: list[np.ndarray], cf_bps: float):
    """``exact`` on one padded batch (padding spread among the users); users in input order."""
    k = max(g.size for g in gains)
    a = torch.zeros(len(gains), k, dtype=torch.float64)
    act = torch.zeros(len(gains), k, dtype=torch.bool)
    for i, g in enumerate(gains):
        a[i, : g.size] = torch.from_numpy(g)
        act[i, : g.size] = True
    perm = torch.randperm(k, generator=torch.Generator().manual_seed(1))
    a, act = a[:, perm], act[:, perm]  # padding spread among the users
    budget = Budget(B_HZ, P_W, RMIN, cf_bps)
    out = ExactAllocator().allocate(a, act, budget)
    assert check_allocation(out, a, act, budget, tol=1e-9) == {}
    inv = torch.argsort(perm)
    for name in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps"):
        setattr(out, name, getattr(out, name)[:, inv])
    return out


def compare(gains: list[np.ndarray], cf_bps: float) -> dict[str, int]:
    """Check ``exact`` row by row; counts of the kinds of rows (``unsolved``: skipped)."""
    out = solve_batch(gains, cf_bps)
    counts = {"feasible": 0, "infeasible": 0, "slack": 0, "cap": 0, "unsolved": 0}
    for i, g in enumerate(gains):
        feasible = bool(out.feasible[i])
        slack = float(out.slack_bps[i].sum()) / 1e6
        total = float(out.rate_bps[i].sum()) / 1e6
        try:
            s_min = least_slack(g, cf_bps)
            r_max = largest_sum_rate(g, cf_bps, slack) if s_min is not None and feasible else 0.0
        except Unsolved:
            counts["unsolved"] += 1
            continue
        if s_min is None:
            assert not feasible, f"row {i}: cvxpy says infeasible, exact feasible"
            counts["infeasible"] += 1
            continue
        assert feasible, f"row {i}: cvxpy feasible (slack {s_min}), exact infeasible"
        assert slack == pytest.approx(s_min, abs=1e-4 * max(1.0, s_min)), f"row {i} slack"
        assert total == pytest.approx(r_max, rel=1e-4), f"row {i} sum rate"
        counts["feasible"] += 1
        counts["slack"] += s_min > 1e-6
        counts["cap"] += abs(r_max - cf_bps / 1e6) < 1e-6 * cf_bps / 1e6
    assert_few_unsolved(counts["unsolved"], len(gains))
    return counts


@pytest.mark.parametrize("cf_bps", [500e6, 200e6, 30e6, 6e6])
def test_exact_matches_clarabel_on_random_slots(cf_bps: float) -> None:
    rng = np.random.default_rng(int(cf_bps) % 9973)
    gains = []
    for _ in range(45):
        k = int(rng.integers(1, 8))
        g = channel_gains(rng, k, nlos=float(rng.uniform(0.1, 0.9)))
        if rng.random() < 0.3:  # harder slots: everything a few dB weaker
            g = g * 10 ** rng.uniform(-2.0, 0.0)
        gains.append(g)
    counts = compare(gains, cf_bps)
    assert counts["feasible"] >= 20 and counts["infeasible"] >= 1
    if cf_bps <= 30e6:
        assert counts["cap"] >= 10  # the fronthaul binds


def test_exact_least_slack_matches_clarabel() -> None:
    """Slots that need some but not full slack (a narrow band): scale gains into it."""
    rng = np.random.default_rng(7)
    n = 24
    sizes = rng.integers(2, 8, n)
    base = torch.zeros(n, 7, dtype=torch.float64)
    act = torch.arange(7).unsqueeze(0) < torch.from_numpy(sizes).unsqueeze(1)
    for i, k in enumerate(sizes):
        base[i, :k] = torch.from_numpy(channel_gains(rng, int(k), nlos=0.7))
    goal = torch.from_numpy(rng.uniform(0.1, 0.9, n))  # wanted share of the full slack
    lo, hi = (
        torch.full((n, 1), -8.0, dtype=torch.float64),
        torch.full((n, 1), 8.0, dtype=torch.float64),
    )
    for _ in range(24):  # bisect every row's gain scale at once
        mid = 0.5 * (lo + hi)
        out = ExactAllocator().allocate(base * 10**mid, act, Budget(B_HZ, P_W, RMIN, 500e6))
        share = out.slack_bps.sum(1) / (torch.from_numpy(sizes) * RMIN / 10)
        share = torch.where(out.feasible, share, torch.full_like(share, 2.0)).unsqueeze(1)
        lo, hi = (
            torch.where(share > goal.unsqueeze(1), mid, lo),
            torch.where(share > goal.unsqueeze(1), hi, mid),
        )
    gains = [(base[i, :k] * 10 ** hi[i]).numpy() for i, k in enumerate(sizes)]
    counts = compare(gains, 500e6)
    assert counts["slack"] >= 20


def test_exact_fronthaul_slack() -> None:
    """``C_f`` between ``0.9 K R_min`` and ``K R_min``: slack comes from the fronthaul."""
    rng = np.random.default_rng(3)
    gains = [channel_gains(rng, 6, nlos=0.0) for _ in range(10)]
    counts = compare(gains, 5.7e6)
    assert counts["slack"] == counts["feasible"] >= 8


def _max_min(a_hz: np.ndarray, served: int) -> float | None:
    """cvxpy: the strongest ``served`` users at >= 0.9 R_min, the largest common floor ``t``
    of the others (None if even the served ones do not fit)."""
    r, cons = _resources(a_hz / 1e6, 500.0)
    t = cp.Variable()
    if served < a_hz.size:
        cons += [r[served:] >= t, t >= 0]
    if served:
        cons += [r[:served] >= 0.9]
    prob = cp.Problem(cp.Maximize(t if served < a_hz.size else cp.Constant(0.0)), cons)
    if not solve(prob):
        return None
    return float(t.value) if served < a_hz.size else 0.0


def test_least_violating_is_max_min_over_the_unserved() -> None:
    """Infeasible slots: the strongest ``m`` users at 0.9 R_min (``m`` as large as fits), the
    others at one common rate that cvxpy cannot raise."""
    rng = np.random.default_rng(11)
    gains, unsolved, tried = [], 0, 0
    while len(gains) < 8:
        g = np.sort(channel_gains(rng, 5, nlos=0.9) * 10 ** rng.uniform(-2.5, -0.5))[::-1].copy()
        tried += 1
        try:
            if least_slack(g, 500e6) is None:
                gains.append(g)
        except Unsolved:
            unsolved += 1
    out = solve_batch(gains, 500e6)
    for i, g in enumerate(gains):
        assert not bool(out.feasible[i])
        r = out.rate_bps[i].numpy() / 1e6
        m = int((r >= 0.9 * (1 - 1e-9)).sum())
        assert (r[:m] >= 0.9 * (1 - 1e-9)).all(), "the served users are the strongest"
        try:
            assert _max_min(g, m + 1) is None, "one more user could have been served"
            if m < g.size:
                floor = _max_min(g, m)
                assert floor is not None, f"row {i}: cvxpy cannot serve exact's {m} users"
                assert r[m:].min() == pytest.approx(floor, rel=1e-4, abs=1e-9)
        except Unsolved:
            unsolved += 1
    assert_few_unsolved(unsolved, tried + len(gains))


def pf_reference(a_hz: np.ndarray, cf_bps: float) -> float | None:
    """cvxpy: ``max sum log r`` (Mbps) with every ``r_k >= R_min`` (None if that is infeasible)."""
    r, cons = _resources(a_hz / 1e6, cf_bps / 1e6)
    prob = cp.Problem(cp.Maximize(cp.sum(cp.log(r))), [*cons, r >= 1.0])
    return float(prob.value) if solve(prob) else None


@pytest.mark.parametrize("cf_bps", [500e6, 200e6, 40e6, 10e6])
def test_proportional_fair_matches_clarabel(cf_bps: float) -> None:
    """``proportional_fair`` on QoS-feasible slots: ``sum log R`` (Mbps) within 1e-6 of cvxpy."""
    from aeronet.allocation.proportional_fair import ProportionalFair

    rng = np.random.default_rng(int(cf_bps) % 7919)
    gains = [channel_gains(rng, int(rng.integers(1, 8)), nlos=0.3) for _ in range(20)]
    k = max(g.size for g in gains)
    a = torch.zeros(len(gains), k, dtype=torch.float64)
    act = torch.zeros(len(gains), k, dtype=torch.bool)
    for i, g in enumerate(gains):
        a[i, : g.size], act[i, : g.size] = torch.from_numpy(g), True
    budget = Budget(B_HZ, P_W, RMIN, cf_bps)
    out = ProportionalFair().allocate(a, act, budget)
    assert check_allocation(out, a, act, budget, tol=1e-9) == {}
    checked = unsolved = 0
    for i, g in enumerate(gains):
        try:
            ref = pf_reference(g, cf_bps)
        except Unsolved:
            unsolved += 1
            continue
        if ref is None:
            continue
        assert bool(out.feasible[i])
        mine = float(torch.log(out.rate_bps[i, : g.size] / 1e6).sum())
        assert mine == pytest.approx(ref, abs=1e-6), f"row {i}"
        checked += 1
    assert_few_unsolved(unsolved, len(gains))
    assert checked >= 15
