"""Algorithm 1 (``qos_heuristic``) against the equal split, with oracles of the test's own.

Every rate below is recomputed here from the returned bandwidth and power with Shannon's
formula ``r = b log2(1 + a p / b)`` (``a`` = gain over noise PSD, Hz/W), and the budgets and
QoS targets are the test's own numbers, so a wrong allocator cannot grade itself.

The mutants these tests are written against: the heuristic replaced by the equal split, and
the heuristic without its bandwidth-transfer loop (Alg. 1 lines 2-13).
"""

from __future__ import annotations

import math

import pytest
import torch

from aeronet.interfaces import Budget
from aeronet.registry import get_plugin

B_HZ, P_W, RMIN_BPS = 20e6, 2.0, 1e6
STRONG_HZ_PER_W = 1e10  # a LoS user at ~100 m: tens of dB of SNR on a 1 MHz share


def shannon_bps(b_hz: torch.Tensor, p_w: torch.Tensor, a_hz_per_w: torch.Tensor) -> torch.Tensor:
    """The test's own rate formula (zero bandwidth -> zero rate)."""
    b = b_hz.double()
    snr = a_hz_per_w.double() * p_w.double() / b.clamp_min(1e-30)
    return torch.where(b > 0, b * torch.log2(1.0 + snr), torch.zeros_like(b))


def allocate(name: str, gain: torch.Tensor, cf_bps: float = 500e6, **params):
    cls = get_plugin("allocator", name)
    act = torch.ones_like(gain, dtype=torch.bool)
    return cls(cls.Params(**params)).allocate(gain, act, Budget(B_HZ, P_W, RMIN_BPS, cf_bps))


def one_weak_user(weak_hz_per_w: list[float], k: int = 20) -> torch.Tensor:
    """Rows of ``k - 1`` strong users and one weak user (last column)."""
    g = torch.full((len(weak_hz_per_w), k), STRONG_HZ_PER_W, dtype=torch.float64)
    g[:, -1] = torch.tensor(weak_hz_per_w, dtype=torch.float64)
    return g


def power_for_rmin_w(b_hz: float, a_hz_per_w: float) -> float:
    """Power a user needs for R_min on bandwidth ``b_hz``: ``b (2^{R/b} - 1) / a``."""
    return b_hz * (2.0 ** (RMIN_BPS / b_hz) - 1.0) / a_hz_per_w


# Weak users whose QoS needs more than P_max on the equal share B/K = 1 MHz (even at 0.9 R_min)
# but fits once the band moves to them: only the bandwidth transfer can serve them.
WEAK = [3.6e5, 3.8e5, 4.0e5]


def test_the_weak_users_are_out_of_reach_on_the_equal_share() -> None:
    """The premise, by hand: on B/K the weak user alone needs more than P_max, even with the
    whole slack R_min/10; on half the band it needs less than P_max."""
    for a in WEAK:
        assert power_for_rmin_w(B_HZ / 20, a) > P_W
        share = B_HZ / 20
        assert share * (2.0 ** (0.9 * RMIN_BPS / share) - 1.0) / a > P_W
        assert power_for_rmin_w(B_HZ / 2, a) < P_W


def test_heuristic_meets_qos_where_the_equal_split_cannot() -> None:
    gain = one_weak_user(WEAK)
    h = allocate("qos_heuristic", gain)
    e = allocate("equal", gain)
    rh, re = (
        shannon_bps(h.bandwidth_hz, h.power_w, gain),
        shannon_bps(e.bandwidth_hz, e.power_w, gain),
    )
    # Budgets hold.
    assert bool((h.bandwidth_hz.sum(1) <= B_HZ * (1 + 1e-9)).all())
    assert bool((h.power_w.sum(1) <= P_W * (1 + 1e-9)).all())
    assert bool((h.bandwidth_hz >= 0).all() and (h.power_w >= 0).all())
    # Every user at R_min, by the test's own formula, with no slack: QoS met.
    assert bool((rh >= RMIN_BPS * (1 - 1e-9)).all()), rh.min(1).values
    assert bool(h.feasible.all())
    torch.testing.assert_close(h.rate_bps, rh, rtol=1e-9, atol=1.0)
    # The bandwidth moved: the weak user holds more than its equal share B/K.
    assert bool((h.bandwidth_hz[:, -1] > 1.5 * B_HZ / 20).all()), h.bandwidth_hz[:, -1]
    # The equal split misses the weak user's QoS on every row, even with the slack.
    assert bool((re[:, -1] < 0.9 * RMIN_BPS).all()), re[:, -1]
    assert not bool(e.feasible.any())


def test_without_the_bandwidth_transfer_the_weak_users_stay_unserved() -> None:
    """The same slots with Alg. 1's for-loop switched off (``max_iters = 0``): the equal band
    stays and the weak user misses 0.9 R_min. So the tests above need the transfer."""
    gain = one_weak_user(WEAK)
    out = allocate("qos_heuristic", gain, max_iters=0)
    r = shannon_bps(out.bandwidth_hz, out.power_w, gain)
    assert bool((r[:, -1] < 0.9 * RMIN_BPS).all()) and not bool(out.feasible.any())


@pytest.mark.xfail(
    strict=True,
    reason="found by this test: the eq. (11) iteration b = B w / sum w oscillates on these "
    "cells (the weak user ends with ~1e-244 Hz and the row is infeasible); report, not fixed here",
)
def test_the_eq11_variant_also_moves_bandwidth_to_the_weak_user() -> None:
    gain = one_weak_user(WEAK)
    out = allocate("qos_heuristic", gain, bandwidth_update="inverse_chi")
    r = shannon_bps(out.bandwidth_hz, out.power_w, gain)
    assert bool((out.bandwidth_hz[:, -1] > 1.5 * B_HZ / 20).all())
    assert bool((r >= 0.9 * RMIN_BPS * (1 - 1e-9)).all()) and bool(out.feasible.all())


def test_one_eq11_step_is_the_band_in_proportion_to_one_over_chi() -> None:
    """The eq. (11) update itself, by hand (one step, before it can oscillate): from the equal
    band, b_k = B w_k / sum_j w_j with w_k = 1 / chi_k = (2^(R_min / b_k) - 1) / a_k."""
    a = [*STAIR, 3.8e5]
    b0 = B_HZ / len(a)
    w = [(2.0 ** (RMIN_BPS / b0) - 1.0) / x for x in a]
    want = torch.tensor([B_HZ * x / sum(w) for x in w], dtype=torch.float64)
    gain = torch.tensor([a], dtype=torch.float64)
    out = allocate("qos_heuristic", gain, max_iters=1, bandwidth_update="inverse_chi")
    torch.testing.assert_close(out.bandwidth_hz[0], want, rtol=1e-9, atol=1e-3)
    assert float(out.bandwidth_hz[0, -1]) > 0.99 * B_HZ  # almost all of it to the weak user


def cells_with_a_weak_user(n: int, k: int = 22, seed: int = 5) -> torch.Tensor:
    """``n`` cells: ``k - 1`` LoS users at 100-180 m (exponent 2.2, Rician K = 10) and one NLoS
    user at 150-250 m (exponent 3.5, Rayleigh). beta0 = -50 dB, N0 = -170 dBm/Hz."""
    g = torch.Generator().manual_seed(seed)
    d = 100.0 + 80.0 * torch.rand(n, k, generator=g, dtype=torch.float64)
    h = math.sqrt(10 / 11) + math.sqrt(0.5 / 11) * torch.randn(
        n, k, 2, generator=g, dtype=torch.float64
    )
    gain = 1e-5 * d**-2.2 * (h**2).sum(-1) / 1e-20
    d_weak = 150.0 + 100.0 * torch.rand(n, generator=g, dtype=torch.float64)
    rayleigh = -torch.log(torch.rand(n, generator=g, dtype=torch.float64))
    gain[:, 0] = 1e-5 * d_weak**-3.5 * rayleigh / 1e-20
    return gain


@pytest.mark.parametrize("cf_bps", [500e6, 200e6])
def test_heuristic_serves_qos_on_more_cells_than_the_equal_split(cf_bps: float) -> None:
    """Realistic cells with one NLoS user: wherever the equal split serves every user at 0.9
    R_min or more, so does Algorithm 1, and it serves most of the cells the equal split fails."""
    gain = cells_with_a_weak_user(64)
    h, e = allocate("qos_heuristic", gain, cf_bps), allocate("equal", gain, cf_bps)
    rh = torch.minimum(shannon_bps(h.bandwidth_hz, h.power_w, gain), h.rate_bps * (1 + 1e-9))
    re = torch.minimum(shannon_bps(e.bandwidth_hz, e.power_w, gain), e.rate_bps * (1 + 1e-9))
    ok_h = (rh >= 0.9 * RMIN_BPS * (1 - 1e-9)).all(1)
    ok_e = (re >= 0.9 * RMIN_BPS * (1 - 1e-9)).all(1)
    assert not bool((ok_e & ~ok_h).any())
    assert int(ok_h.sum()) >= int(ok_e.sum()) + 20, (int(ok_h.sum()), int(ok_e.sum()))
    # The reported flag agrees with the test's own check of the QoS targets.
    assert bool((h.feasible == ok_h).float().mean() >= 0.95)
    assert bool((h.rate_bps.sum(1) <= cf_bps * (1 + 1e-9)).all())


def test_on_an_easy_cell_the_heuristic_keeps_the_equal_band_and_water_fills() -> None:
    """Every user comfortably above R_min on the equal split: Alg. 1 moves no bandwidth (it
    stops as soon as p_min fits) and water-filling on that band is at least as good as equal
    power for the sum rate (eq. 12 maximises it for a fixed band)."""
    gain = one_weak_user([STRONG_HZ_PER_W / 3, STRONG_HZ_PER_W / 10], k=8)
    h, e = allocate("qos_heuristic", gain), allocate("equal", gain)
    torch.testing.assert_close(h.bandwidth_hz, torch.full_like(gain, B_HZ / 8))
    rh = shannon_bps(h.bandwidth_hz, h.power_w, gain)
    assert bool((rh.sum(1) >= shannon_bps(e.bandwidth_hz, e.power_w, gain).sum(1) - 1.0).all())
    torch.testing.assert_close(h.power_w.sum(1), torch.full((2,), P_W, dtype=torch.float64))
    # Eq. (12) on top of p_min: dp_k = [mu - b_k / a_k]^+, one water level mu per cell for
    # every user that gets power beyond its p_min (here all of them: the band is wide).
    b = h.bandwidth_hz
    p_min = b * (torch.exp2(RMIN_BPS / b) - 1.0) / gain
    extra = h.power_w - p_min
    assert bool((extra > 0).all())
    level = extra + b / gain
    torch.testing.assert_close(level, level[:, :1].expand_as(level), rtol=1e-9, atol=0.0)


def test_a_binding_fronthaul_takes_slack_up_to_rmin_over_10() -> None:
    """K = 20 users of R_min = 1 Mbps under C_f = 19 Mbps: Alg. 1 lines 4-6 add slack until the
    targets fit the fronthaul; every user keeps >= 0.9 R_min, the sum is C_f. Under 17 Mbps the
    slack would exceed R_min/10 for someone: flagged infeasible."""
    g = torch.full((2, 20), STRONG_HZ_PER_W, dtype=torch.float64)
    g[1] *= torch.linspace(0.1, 1.0, 20, dtype=torch.float64)
    for cf, ok in ((19e6, True), (18.5e6, True), (17e6, False)):
        out = allocate("qos_heuristic", g, cf)
        r = torch.minimum(shannon_bps(out.bandwidth_hz, out.power_w, g), out.rate_bps * (1 + 1e-9))
        torch.testing.assert_close(out.rate_bps.sum(1), torch.full((2,), cf, dtype=torch.float64))
        assert bool((r >= 0.9 * RMIN_BPS * (1 - 1e-9)).all()) == ok, cf
        assert out.feasible.tolist() == [ok, ok], cf
        # Honest slack: what each user lacks of R_min, never more than R_min/10.
        want = (RMIN_BPS - out.rate_bps).clamp(0.0, 0.1 * RMIN_BPS)
        torch.testing.assert_close(out.slack_bps, want, rtol=1e-9, atol=1e-3)


def test_an_impossible_cell_is_flagged_and_serves_the_cheapest_users_first() -> None:
    """Two users that no split can serve (each needs more than P_max even alone): flagged
    infeasible; the strong users keep R_min; no budget is exceeded."""
    gain = one_weak_user([1e4], k=6)
    gain[0, -2] = 2e4
    out = allocate("qos_heuristic", gain)
    r = shannon_bps(out.bandwidth_hz, out.power_w, gain)
    assert not bool(out.feasible[0])
    assert float(out.power_w.sum()) <= P_W * (1 + 1e-9)
    assert float(out.bandwidth_hz.sum()) <= B_HZ * (1 + 1e-9)
    assert bool((r[0, :-2] >= 0.9 * RMIN_BPS * (1 - 1e-9)).all()), r
    assert bool((r[0, -2:] < 0.9 * RMIN_BPS).all())
    assert bool(torch.isfinite(out.rate_bps).all() and torch.isfinite(out.power_w).all())


def alg1_reference(a: list[float], cf: float, imax: int, db: float = 0.2e6, ds: float = 1e4):
    """Algorithm 1 exactly as printed in the paper, one ``delta_b`` / ``delta_s`` step at a
    time in plain Python floats (slow, obviously right); slack capped at R_min/10 (SPEC 4).

    Returns ``(b, p, rates)`` lists in SI units, or None when a slack would pass R_min/10.
    Ties in argmin / argmax go to the lowest index; a band never drops below 1e-12 B.
    """
    k_all = range(len(a))
    b, s, smax = [B_HZ / len(a)] * len(a), [0.0] * len(a), RMIN_BPS / 10.0

    def p_min(k: int) -> float:  # eq. (9) with R_hat = R_min - s
        return (2.0 ** ((RMIN_BPS - s[k]) / b[k]) - 1.0) * b[k] / a[k]

    def chi(k: int) -> float:  # eq. (10)
        return a[k] / (2.0 ** ((RMIN_BPS - s[k]) / b[k]) - 1.0)

    def add_slack() -> bool:
        k = min(k_all, key=lambda j: (chi(j), j))
        if s[k] >= smax * (1 - 1e-12):
            return False
        s[k] = min(s[k] + ds, smax)
        return True

    while sum(RMIN_BPS - x for x in s) > cf * (1 + 1e-12):  # lines 4-6
        if not add_slack():
            return None
    for _ in range(imax):  # lines 2-13
        if sum(p_min(k) for k in k_all) <= P_W * (1 + 1e-12):
            break
        k1 = min(k_all, key=lambda j: (chi(j), j))
        k2 = max(k_all, key=lambda j: (chi(j), -j))
        b[k1] += db
        b[k2] = max(b[k2] - db, 1e-12 * B_HZ)
        total = sum(b)
        b = [x * B_HZ / total for x in b]
    while sum(p_min(k) for k in k_all) > P_W * (1 + 1e-12):  # lines 14-16
        if not add_slack():
            return None
    p0 = [p_min(k) for k in k_all]
    rem = P_W - sum(p0)

    def extra(mu: float) -> list[float]:  # eq. (12)
        return [max(mu - b[k] / a[k], 0.0) for k in k_all]

    def rates(mu: float) -> list[float]:
        return [b[k] * math.log2(1 + a[k] * (p0[k] + d) / b[k]) for k, d in zip(k_all, extra(mu))]

    lo, hi = 0.0, rem + max(b[k] / a[k] for k in k_all)
    for _ in range(200):  # the largest mu with sum dp <= P_rem and sum R <= C_f
        mid = 0.5 * (lo + hi)
        if sum(extra(mid)) <= rem and sum(rates(mid)) <= cf:
            lo = mid
        else:
            hi = mid
    return b, [x + d for x, d in zip(p0, extra(lo))], rates(lo)


STAIR = [1e10, 8e9, 6e9, 4.5e9, 3e9, 2e9, 1.5e9]
REFERENCE_CASES = {
    # the weak user needs the band of the strongest ones (the Delta-b loop runs ~7 times)
    "bandwidth transfer": ([*STAIR, 3.8e5], 500e6, 200),
    # three Delta-b steps are not enough: the power slack loop (lines 14-16) finishes the job
    "power slack": ([*STAIR, 3.8e5], 500e6, 3),
    # sum R_min = 6 Mbps over C_f: the fronthaul slack loop gives the weakest user 50 kbit/s
    "fronthaul slack": ([1e10, 5e9, 2e9, 1e9, 4e8, 2e8], 5.95e6, 200),
    "fronthaul slack, close gains": ([1e10, 9e9, 8e9, 7e9, 6e9, 5e9], 5.97e6, 200),
    # 30 kbit/s of fronthaul slack first, then the band still has to move to the weak user
    "fronthaul slack, then transfer": ([*STAIR, 3.8e5], 7.97e6, 200),
    # near-equal gains: the argmin of chi changes every few slack steps, so each loop takes
    # several passes over several users (fronthaul: 100 kbit/s over 4 users; power: I_max = 0)
    "fronthaul slack, the argmin changes": ([1.0e9, 1.03e9, 1.06e9, 1.09e9], 3.9e6, 200),
    "power slack, the argmin changes": ([1.42e6, 1.44e6, 1.46e6, 1.48e6], 500e6, 0),
    # one user short of power: no second chi bounds the jump, the need alone must stop it
    "power slack, one user": ([3.4e5], 500e6, 200),
    # an easy cell: equal band, water-filling alone, then capped by C_f
    "water-filling": ([1e10, 6e9, 3e9, 1.5e9, 7e8], 500e6, 200),
    "water-filling under C_f": ([1e10, 6e9, 3e9, 1.5e9, 7e8], 60e6, 200),
}


@pytest.mark.parametrize("case", sorted(REFERENCE_CASES))
def test_heuristic_matches_a_literal_step_by_step_algorithm_1(case: str) -> None:
    a, cf, imax = REFERENCE_CASES[case]
    ref = alg1_reference(a, cf, imax)
    assert ref is not None
    b, p, r = ref
    gain = torch.tensor([a], dtype=torch.float64)
    out = allocate("qos_heuristic", gain, cf, max_iters=imax)
    assert bool(out.feasible[0])
    torch.testing.assert_close(
        out.bandwidth_hz[0], torch.tensor(b, dtype=torch.float64), rtol=1e-9, atol=1e-3
    )
    torch.testing.assert_close(
        out.power_w[0], torch.tensor(p, dtype=torch.float64), rtol=1e-6, atol=1e-9
    )
    torch.testing.assert_close(
        out.rate_bps[0], torch.tensor(r, dtype=torch.float64), rtol=1e-6, atol=1e-3
    )


def test_cells_no_split_can_serve_get_the_least_violating_allocation() -> None:
    """Rows whose wideband power floor ``sum_k 0.9 R_min ln2 / a_k`` exceeds P_max (SPEC: no
    allocation serves them) keep the equal band; at 0.9 R_min on it, users are served at their
    p_min cheapest first while the power lasts, the others share the rest in proportion to
    their p_min; the power budget is used exactly. Computed here by hand, in a batch with
    ordinary rows and an inactive user, so the rows must not leak into each other."""
    strong = [1e10, 5e9, 2e9, 1e9]
    impossible = [[1e10, 5e9, 1e5, 5e4, 0.0], [1e10, 2e9, 1e9, 3e5, 0.0]]
    gain = torch.tensor([[*strong, 0.0]] * 4 + impossible, dtype=torch.float64)
    active = torch.ones_like(gain, dtype=torch.bool)
    active[:, -1] = False
    out = get_plugin("allocator", "qos_heuristic")().allocate(
        gain, active, Budget(B_HZ, P_W, RMIN_BPS, 500e6)
    )
    # the floors, by hand: 6.2 W + 12.5 W, and 2.1 W + ... (> P_max) for the two last rows
    for row in impossible:
        assert sum(0.9 * RMIN_BPS * math.log(2) / a for a in row[:4]) > P_W
    assert out.feasible.tolist() == [True] * 4 + [False, False]
    for i, row in zip((4, 5), impossible):
        share = B_HZ / 4
        p_min = [share * (2.0 ** (0.9 * RMIN_BPS / share) - 1.0) / a for a in row[:4]]
        order = sorted(range(4), key=lambda k: p_min[k])
        want, used = [0.0] * 5, 0.0
        for n, k in enumerate(order):
            if used + p_min[k] > P_W:
                rest = [order[j] for j in range(n, 4)]
                frac = (P_W - used) / sum(p_min[j] for j in rest)
                for j in rest:
                    want[j] = p_min[j] * frac
                break
            want[k], used = p_min[k], used + p_min[k]
        torch.testing.assert_close(
            out.bandwidth_hz[i], torch.tensor([share] * 4 + [0.0], dtype=torch.float64)
        )
        torch.testing.assert_close(
            out.power_w[i], torch.tensor(want, dtype=torch.float64), rtol=1e-9, atol=1e-12
        )
        assert float(out.power_w[i].sum()) == pytest.approx(P_W, rel=1e-9)
        assert float(out.rate_bps[i, -1]) == 0.0
    # the ordinary rows are untouched by their neighbours
    alone = get_plugin("allocator", "qos_heuristic")().allocate(
        gain[:1], active[:1], Budget(B_HZ, P_W, RMIN_BPS, 500e6)
    )
    torch.testing.assert_close(out.power_w[:4], alone.power_w.expand(4, -1))


def test_a_cell_with_no_users_is_empty_and_feasible() -> None:
    gain = torch.zeros(3, 0, dtype=torch.float32)
    out = get_plugin("allocator", "qos_heuristic")().allocate(
        gain, torch.zeros(3, 0, dtype=torch.bool), Budget(B_HZ, P_W, RMIN_BPS, 500e6)
    )
    for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps"):
        t = getattr(out, field)
        assert t.shape == (3, 0) and t.dtype == torch.float32, field
    assert out.feasible.tolist() == [True, True, True]
