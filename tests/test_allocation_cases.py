"""Hand-checked allocations: closed forms, symmetry, the fronthaul cap, batching."""

from __future__ import annotations

import math

import pytest
import torch

from aeronet.allocation.dual_ascent import DualAscent
from aeronet.allocation.equal import EqualAllocator
from aeronet.allocation.exact import ExactAllocator
from aeronet.allocation.proportional_fair import ProportionalFair
from aeronet.allocation.qos_heuristic import QoSHeuristic
from aeronet.interfaces import Budget
from aeronet.registry import get_plugin

ALLOCATORS = {
    "qos_heuristic": QoSHeuristic,
    "dual_ascent": DualAscent,
    "exact": ExactAllocator,
    "equal": EqualAllocator,
    "proportional_fair": ProportionalFair,
}
B_HZ, P_W, RMIN = 20e6, 2.0, 1e6


def budget(cf: float = 500e6) -> Budget:
    return Budget(B_HZ, P_W, RMIN, cf)


def typical_gains(n: int, k: int = 22, seed: int = 0) -> torch.Tensor:
    """LoS-dominated cells: 100-180 m links, path-loss exponent 2.2, Rician K = 10 fading [Hz/W]."""
    g = torch.Generator().manual_seed(seed)
    d = 100.0 + 80.0 * torch.rand(n, k, generator=g, dtype=torch.float64)
    h = math.sqrt(10 / 11) + math.sqrt(0.5 / 11) * torch.randn(
        n, k, 2, generator=g, dtype=torch.float64
    )
    return 1e-5 * d**-2.2 * (h**2).sum(-1) / 1e-20


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
def test_registered_under_its_name(name: str) -> None:
    assert get_plugin("allocator", name) is ALLOCATORS[name]
    cls = ALLOCATORS[name]
    params = cls.Params()
    built = cls(params, None)
    assert isinstance(built, cls)
    # the plugin carries the typed Params it was given, and its defaults when given none
    assert built.params is params
    assert cls().params == cls.Params()


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
@pytest.mark.parametrize("cf", [500e6, 100e6])
def test_single_user_gets_everything(name: str, cf: float) -> None:
    a = torch.tensor([[3e9, 0.0]], dtype=torch.float64)
    active = torch.tensor([[True, False]])
    out = ALLOCATORS[name]().allocate(a, active, budget(cf))
    full = B_HZ * math.log2(1 + 3e9 * P_W / B_HZ)  # 302 Mbps
    assert float(out.rate_bps[0, 0]) == pytest.approx(min(cf, full), rel=1e-6)
    assert float(out.bandwidth_hz[0, 0]) == pytest.approx(B_HZ, rel=1e-6)
    if cf > full:
        assert float(out.power_w[0, 0]) == pytest.approx(P_W, rel=1e-6)
    assert float(out.rate_bps[0, 1]) == 0.0 and bool(out.feasible[0])


def test_two_equal_users_split_evenly_under_proportional_fair() -> None:
    a = torch.full((1, 2), 1e10, dtype=torch.float64)
    out = ProportionalFair().allocate(a, torch.ones(1, 2, dtype=torch.bool), budget())
    torch.testing.assert_close(out.bandwidth_hz, torch.full((1, 2), B_HZ / 2, dtype=torch.float64))
    torch.testing.assert_close(out.power_w, torch.full((1, 2), P_W / 2, dtype=torch.float64))


def test_proportional_fair_equalises_under_a_tight_fronthaul() -> None:
    """Equal rates C_f/K fit with room to spare: they maximise sum log R under sum R <= C_f."""
    a = typical_gains(1, 5)
    out = ProportionalFair().allocate(a, torch.ones(1, 5, dtype=torch.bool), budget(20e6))
    torch.testing.assert_close(out.rate_bps, torch.full((1, 5), 4e6, dtype=torch.float64))


def test_exact_structure() -> None:
    """All users but the strongest sit exactly at R_min; the strongest takes the rest."""
    a = typical_gains(4, 10)
    out = ExactAllocator().allocate(a, torch.ones(4, 10, dtype=torch.bool), budget())
    strongest = a.argmax(1)
    for i in range(4):
        r = out.rate_bps[i]
        others = torch.ones(10, dtype=torch.bool)
        others[strongest[i]] = False
        torch.testing.assert_close(r[others], torch.full((9,), RMIN, dtype=torch.float64))
        assert bool((r >= RMIN).all())  # exactly, not just within a tolerance
        assert float(r[strongest[i]]) > 10 * RMIN
        assert float(out.bandwidth_hz[i].sum()) == pytest.approx(B_HZ, rel=1e-12)
        assert float(out.power_w[i].sum()) == pytest.approx(P_W, rel=1e-12)


@pytest.mark.parametrize("name", ["exact", "qos_heuristic", "proportional_fair", "equal"])
def test_fronthaul_far_below_the_optimum_caps_the_sum_rate(name: str) -> None:
    a = typical_gains(3, 8)
    out = ALLOCATORS[name]().allocate(a, torch.ones(3, 8, dtype=torch.bool), budget(20e6))
    torch.testing.assert_close(out.rate_bps.sum(1), torch.full((3,), 20e6, dtype=torch.float64))
    assert bool(out.feasible.all())


@pytest.mark.parametrize("cf", [200e6, 15e6], ids=["loose", "binding_fronthaul"])
@pytest.mark.parametrize("name", sorted(ALLOCATORS))
def test_rows_do_not_depend_on_the_batch(name: str, cf: float) -> None:
    a = torch.cat(
        [typical_gains(3, 9), 10.0 ** torch.linspace(4.5, 10.0, 9, dtype=torch.float64)[None]]
    )
    active = torch.ones_like(a, dtype=torch.bool)
    active[1, ::3] = False
    alloc = ALLOCATORS[name]()
    whole = alloc.allocate(a, active, budget(cf))
    for i in range(a.shape[0]):
        alone = alloc.allocate(a[i : i + 1], active[i : i + 1], budget(cf))
        for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps"):
            torch.testing.assert_close(
                getattr(alone, field)[0], getattr(whole, field)[i], rtol=1e-12, atol=1e-6
            )
        assert bool(alone.feasible[0]) == bool(whole.feasible[i])


def test_heuristic_near_the_optimum_on_a_typical_slot() -> None:
    """LoS-dominated slot at C_f = 500 Mbps: Algorithm 1 reaches 80% of the optimum or more (it
    keeps the equal bandwidth split when QoS holds, while the optimum gives the strongest user
    most of the band); at 200 Mbps both hit the fronthaul."""
    a = typical_gains(8, 22, seed=3)
    act = torch.ones_like(a, dtype=torch.bool)
    for cf, floor in ((500e6, 0.8), (200e6, 1.0 - 1e-9)):
        h = QoSHeuristic().allocate(a, act, budget(cf))
        e = ExactAllocator().allocate(a, act, budget(cf))
        assert bool(h.feasible.all()) and bool(e.feasible.all())
        ratio = h.rate_bps.sum(1) / e.rate_bps.sum(1)
        assert bool((ratio >= floor).all()) and bool((ratio <= 1 + 1e-9).all()), ratio


def test_infeasible_slot_is_flagged_and_finite() -> None:
    """A user too weak for 0.9 R_min even alone: flagged; the others still get their QoS."""
    a = torch.tensor([[1e10, 5e9, 2e9, 1e4]], dtype=torch.float64)
    act = torch.ones_like(a, dtype=torch.bool)
    for name, cls in ALLOCATORS.items():
        out = cls().allocate(a, act, budget())
        assert not bool(out.feasible[0]), name
        assert bool(torch.isfinite(out.rate_bps).all())
    out = ExactAllocator().allocate(a, act, budget())
    assert bool((out.rate_bps[0, :3] >= 0.9 * RMIN * (1 - 1e-9)).all())
    assert float(out.slack_bps.max()) == pytest.approx(RMIN / 10)


def test_float32_in_float32_out() -> None:
    a = typical_gains(4, 22).float()
    act = torch.ones_like(a, dtype=torch.bool)
    ref = ExactAllocator().allocate(a.double(), act, budget())
    for name, cls in ALLOCATORS.items():
        out = cls().allocate(a, act, budget())
        assert out.rate_bps.dtype == torch.float32, name
        assert float(out.bandwidth_hz.sum(1).max()) <= B_HZ
    out = ExactAllocator().allocate(a, act, budget())
    torch.testing.assert_close(out.rate_bps.double(), ref.rate_bps, rtol=1e-5, atol=1.0)
    assert bool((out.rate_bps >= RMIN).all())  # QoS users compare >= R_min in float32 too


def test_params_are_validated() -> None:
    with pytest.raises(ValueError):
        QoSHeuristic.Params(delta_b_hz=0.0)
    with pytest.raises(ValueError):
        DualAscent.Params(recovery="best")
    with pytest.raises(ValueError):
        ExactAllocator.Params(unknown=1)


def test_math_helpers() -> None:
    from aeronet.allocation.common import cap_rates, costs_log, h, hinv, hinv_log, water_level
    from aeronet.allocation.dual_ascent import lambertw0

    y = torch.logspace(-30, 200, 2001, dtype=torch.float64)
    g = hinv(y)
    torch.testing.assert_close(h(g), y, rtol=1e-9, atol=0.0)
    g2, lg = hinv_log(torch.log(y))
    torch.testing.assert_close(g2, g, rtol=1e-10, atol=0.0)
    torch.testing.assert_close(lg, torch.log1p(g), rtol=1e-12, atol=0.0)
    bw, pw = costs_log(torch.log(y), torch.ones_like(y), accurate=False)
    torch.testing.assert_close(bw, math.log(2) / torch.log1p(g), rtol=1e-5, atol=0.0)
    torch.testing.assert_close(pw, bw * g, rtol=2e-5, atol=0.0)
    x = torch.cat(
        [
            -torch.logspace(-12, math.log10(1 / math.e), 500, dtype=torch.float64),
            torch.logspace(-12, 12, 500, dtype=torch.float64),
        ]
    )
    w = lambertw0(x)
    torch.testing.assert_close(w * torch.exp(w), x, rtol=1e-9, atol=1e-15)
    r = torch.tensor([[10.0, 1.0, 1.0], [3.0, 3.0, 1.0], [1.0, 1.0, 1.0]], dtype=torch.float64)
    torch.testing.assert_close(
        cap_rates(r, 5.0),
        torch.tensor([[3.0, 1.0, 1.0], [2.0, 2.0, 1.0], [1.0, 1.0, 1.0]], dtype=torch.float64),
    )
    c = torch.tensor([[0.0, 1.0, 3.0]], dtype=torch.float64)
    mu = water_level(
        c, torch.tensor([2.0], dtype=torch.float64), torch.ones_like(c, dtype=torch.bool)
    )
    torch.testing.assert_close(mu, torch.tensor([1.5], dtype=torch.float64))  # 1.5 + 0.5 = 2


@pytest.mark.parametrize(
    "alloc",
    [
        QoSHeuristic(QoSHeuristic.Params(bandwidth_update="inverse_chi")),
        QoSHeuristic(QoSHeuristic.Params(max_iters=0, delta_s_bps=3e4)),
        DualAscent(DualAscent.Params(iterations=30, gap_tol=1e-3)),
    ],
)
def test_options_give_valid_allocations(alloc) -> None:
    from aeronet.allocation.common import check_allocation

    a = torch.cat(
        [typical_gains(4, 12), 10.0 ** torch.linspace(4.0, 10.0, 12, dtype=torch.float64)[None]]
    )
    act = torch.ones_like(a, dtype=torch.bool)
    for cf in (500e6, 10e6):
        out = alloc.allocate(a, act, budget(cf))
        assert check_allocation(out, a, act, budget(cf), tol=1e-9) == {}


def test_check_allocation_names_each_violation_with_its_relative_size() -> None:
    """The validator itself (every allocator test leans on it): a valid allocation gives {},
    and each hand-made break is reported under its own key with its relative size."""
    from aeronet.allocation.common import check_allocation
    from aeronet.interfaces import Allocation

    bud = Budget(B_HZ, P_W, RMIN, 10e6)
    gain = torch.tensor([[3e6, 3e6, 3e6]], dtype=torch.float64)  # about 2 Mbit/s each below
    act = torch.tensor([[True, True, False]])

    def alloc(b=(8e6, 8e6, 0.0), p=(0.5, 0.5, 0.0), s=(0.0, 0.0, 0.0), r=None, feasible=True):
        b_t, p_t = torch.tensor([b], dtype=torch.float64), torch.tensor([p], dtype=torch.float64)
        if r is None:  # the achievable rate on active users, 0 elsewhere
            r = (b_t * torch.log2(1 + gain * p_t / b_t.clamp_min(1e-30))).tolist()[0]
        return Allocation(
            b_t,
            p_t,
            torch.tensor([s], dtype=torch.float64),
            torch.tensor([r]).double(),
            torch.tensor([feasible]),
        )

    ok = alloc()
    assert 2 * RMIN < float(ok.rate_bps.sum()) < 10e6 and float(ok.rate_bps[0, 2]) == 0.0
    assert check_allocation(ok, gain, act, bud) == {}
    rate_ok = ok.rate_bps[0].tolist()

    def only(key: str, value: float, got: dict[str, float]) -> None:
        assert set(got) == {key}, got
        assert got[key] == pytest.approx(value, rel=1e-6), got

    only("bandwidth", 0.5, check_allocation(alloc(b=(15e6, 15e6, 0.0)), gain, act, bud))
    only("power", 0.25, check_allocation(alloc(p=(1.25, 1.25, 0.0)), gain, act, bud))
    only("slack_range", 0.1, check_allocation(alloc(s=(2e5, 0.0, 0.0)), gain, act, bud))
    # an inactive user given a slack of R_min / 20: 0.05 of R_min
    only("inactive", 0.05, check_allocation(alloc(s=(0.0, 0.0, 5e4)), gain, act, bud))
    # no rows at all: nothing to violate
    none = torch.zeros(0, 3, dtype=torch.float64)
    empty = Allocation(none, none, none, none, torch.zeros(0, dtype=torch.bool))
    assert check_allocation(empty, none, act, bud) == {}
    # cells without users: nothing to violate either (this used to raise inside min())
    no_users = torch.zeros(2, 0, dtype=torch.float64)
    cells = Allocation(no_users, no_users, no_users, no_users, torch.ones(2, dtype=torch.bool))
    assert check_allocation(cells, no_users, torch.zeros(2, 0, dtype=torch.bool), bud) == {}
    # an inactive user given 2 MHz: 2e6 / B = 0.1 of the band
    got = check_allocation(alloc(b=(8e6, 8e6, 2e6)), gain, act, bud)
    only("inactive", 0.1, got)
    # a delivered rate 10 % above the Shannon rate of its band and power
    only(
        "achievable",
        0.1,
        check_allocation(alloc(r=(rate_ok[0] * 1.1, rate_ok[1], 0.0)), gain, act, bud),
    )
    # flagged feasible, one user at half of R_min: (R_min - R) / R_min = 0.5
    got = check_allocation(alloc(r=(rate_ok[0], 0.5 * RMIN, 0.0)), gain, act, bud)
    only("qos", 0.5, got)
    # the same rates flagged infeasible are valid
    assert (
        check_allocation(alloc(r=(rate_ok[0], 0.5 * RMIN, 0.0), feasible=False), gain, act, bud)
        == {}
    )
    only(
        "negative",
        0.5 / P_W,
        check_allocation(
            alloc(p=(-0.5, 0.5, 0.0), r=(0.0, rate_ok[1], 0.0), feasible=False), gain, act, bud
        ),
    )
    assert check_allocation(alloc(b=(8e6, 8e6), r=(1e6, 1e6, 0.0)), gain, act, bud) == {
        "shape": 1.0
    }
    nan = alloc(p=(float("nan"), 0.5, 0.0), r=(1e6, 1e6, 0.0))
    assert check_allocation(nan, gain, act, bud) == {"non_finite": 1.0}
    # the tolerance is strict: a violation of exactly tol is not reported
    edge = alloc(b=(10e6 + 10.0, 10e6 + 10.0, 0.0), r=(rate_ok[0], rate_ok[1], 0.0))
    assert check_allocation(edge, gain, act, bud, tol=1e-6) == {}
    only("bandwidth", 1e-6, check_allocation(edge, gain, act, bud, tol=0.5e-6))
    # NaN gains count as 0: every positive rate on them is unachievable
    nan_gain = gain.clone()
    nan_gain[0, 0] = float("nan")
    assert "achievable" in check_allocation(ok, nan_gain, act, bud)


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
def test_cells_with_no_users_are_empty_and_feasible(name: str) -> None:
    """N cells of K = 0 users: every field is (N, 0) in the gain's dtype, every cell feasible."""
    gain = torch.zeros(3, 0, dtype=torch.float32)
    out = ALLOCATORS[name]().allocate(gain, torch.zeros(3, 0, dtype=torch.bool), budget())
    for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps"):
        t = getattr(out, field)
        assert t.shape == (3, 0) and t.dtype == torch.float32, (name, field)
    assert out.feasible.tolist() == [True, True, True]


# ----------------------------------------------------------------------------------------
# Edge cases and contracts pinned by the mutation run of the allocators (issue #15)
# ----------------------------------------------------------------------------------------
PLAIN = ("exact", "proportional_fair", "equal", "qos_heuristic")


@pytest.mark.parametrize("name", PLAIN)
def test_integer_gains_give_float32_allocations(name: str) -> None:
    """Non-float gains (int64 Hz/W) are allocated as floats and returned as float32."""
    a = typical_gains(2, 6).round()
    act = torch.ones_like(a, dtype=torch.bool)
    alloc = ALLOCATORS[name]()
    out = alloc.allocate(a.to(torch.int64), act, budget())
    ref = alloc.allocate(a, act, budget())
    for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps"):
        got = getattr(out, field)
        assert got.dtype == torch.float32, field
        torch.testing.assert_close(got.double(), getattr(ref, field), rtol=1e-6, atol=1e-3)


@pytest.mark.parametrize("name", ["exact", "equal"])
def test_full_budget_snr_saturates_at_its_clamp(name: str) -> None:
    """A gain beyond the clamp is allocated as the clamp: one user with 1e300 Hz/W (full-band
    SNR 1e293) gets B log2(1 + A_BAR_MAX) under a fronthaul that does not bind."""
    from aeronet.allocation.common import A_BAR_MAX

    a = torch.tensor([[1e300, 1e9]], dtype=torch.float64)
    act = torch.tensor([[True, False]])
    out = ALLOCATORS[name]().allocate(a, act, budget(1e12))
    assert float(out.rate_bps[0, 0]) == pytest.approx(B_HZ * math.log2(A_BAR_MAX), rel=1e-12)
    assert float(out.rate_bps[0, 1]) == 0.0 and bool(out.feasible[0])


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
def test_slack_stays_below_a_tenth_of_a_tiny_r_min(name: str) -> None:
    """R_min = 1 bit/s: a zero-gain user is short by all of it, and its slack is 0.1 bit/s."""
    from aeronet.allocation.common import check_allocation

    bud = Budget(B_HZ, P_W, 1.0, 500e6)
    a = torch.tensor([[1e10, 0.0]], dtype=torch.float64)
    act = torch.ones_like(a, dtype=torch.bool)
    out = ALLOCATORS[name]().allocate(a, act, bud)
    assert float(out.slack_bps[0, 1]) == pytest.approx(0.1, rel=1e-9)
    assert not bool(out.feasible[0])
    assert check_allocation(out, a, act, bud, tol=1e-9) == {}


@pytest.mark.parametrize("name", PLAIN)
def test_budgets_hold_exactly_after_the_cast_to_float32(name: str) -> None:
    """Summed without rounding (fsum of the float32 values), band and power stay within their
    budgets: the shrink before the cast covers its rounding."""
    a = typical_gains(4, 22, seed=1).float()
    act = torch.ones_like(a, dtype=torch.bool)
    out = ALLOCATORS[name]().allocate(a, act, budget())
    for i in range(4):
        assert math.fsum(out.bandwidth_hz[i].double().tolist()) <= B_HZ
        assert math.fsum(out.power_w[i].double().tolist()) <= P_W


def test_h_matches_its_taylor_series_for_small_snr() -> None:
    """h(g) = sum_{n>=2} (-1)^n g^n / (n (n-1)), summed here to 12 terms (exact to an ulp for
    g < 1e-3, where h switches to its own short series)."""
    from aeronet.allocation.common import h

    g = torch.logspace(-6, math.log10(0.99e-3), 50, dtype=torch.float64)
    ref = torch.tensor(
        [math.fsum((-1) ** n * x**n / (n * (n - 1)) for n in range(2, 14)) for x in g.tolist()],
        dtype=torch.float64,
    )
    torch.testing.assert_close(h(g), ref, rtol=1e-9, atol=0.0)


def test_cost_tables_saturate_outside_their_range() -> None:
    """The interpolated per-bit costs are finite and constant beyond the tabulated v range."""
    from aeronet.allocation.common import costs_log

    for v in ([600.0, 1e3, 1e5], [-800.0, -1e4, -1e6]):
        vt = torch.tensor(v, dtype=torch.float64)
        bw, pw = costs_log(vt, torch.ones_like(vt), accurate=False)
        for c in (bw, pw):
            assert bool(torch.isfinite(c).all())
            assert float(c.max()) == float(c.min())


def test_check_allocation_reports_negative_slack_and_rate() -> None:
    from aeronet.allocation.common import check_allocation
    from aeronet.interfaces import Allocation

    bud = Budget(B_HZ, P_W, RMIN, 10e6)
    gain = torch.tensor([[3e6, 3e6]], dtype=torch.float64)
    act = torch.ones_like(gain, dtype=torch.bool)
    b = torch.tensor([[10e6, 10e6]], dtype=torch.float64)
    p = torch.tensor([[1.0, 1.0]], dtype=torch.float64)
    ok = (b * torch.log2(1 + gain * p / b)).tolist()[0]
    no = torch.tensor([False])

    def alloc(s, r) -> Allocation:
        f64 = torch.float64
        return Allocation(b, p, torch.tensor([s], dtype=f64), torch.tensor([r], dtype=f64), no)

    got = check_allocation(alloc((0.0, 0.0), (-0.5 * RMIN, ok[1])), gain, act, bud)
    assert set(got) == {"negative"} and got["negative"] == pytest.approx(0.5, rel=1e-9)
    got = check_allocation(alloc((-0.25 * RMIN, 0.0), ok), gain, act, bud)
    assert set(got) == {"negative"} and got["negative"] == pytest.approx(0.25, rel=1e-9)


def test_proportional_fair_under_a_tight_fronthaul_spends_only_what_the_rates_need() -> None:
    """Equal rates C_f/K are affordable with resources to spare: every user's (b, p) gives exactly
    its delivered rate, and most of the band and power stay unspent."""
    from aeronet.allocation.common import rate

    a = typical_gains(1, 5)
    out = ProportionalFair().allocate(a, torch.ones(1, 5, dtype=torch.bool), budget(20e6))
    torch.testing.assert_close(out.rate_bps, torch.full((1, 5), 4e6, dtype=torch.float64))
    torch.testing.assert_close(
        rate(out.bandwidth_hz, out.power_w, a), out.rate_bps, rtol=1e-9, atol=0.0
    )
    assert float(out.bandwidth_hz.sum()) < 0.5 * B_HZ and float(out.power_w.sum()) < 0.5 * P_W


def test_proportional_fair_holds_a_weak_user_at_qos() -> None:
    """A user whose fair share is below R_min is held at R_min, the others share the rest; sum log R
    beats the exact allocation (a valid one that maximises the sum rate instead)."""
    from aeronet.allocation.common import check_allocation

    a = torch.tensor([[1e10, 1e10, 8e9, 3e9, 1e6, 2e6]], dtype=torch.float64)
    act = torch.ones_like(a, dtype=torch.bool)
    pf = ProportionalFair().allocate(a, act, budget())
    ex = ExactAllocator().allocate(a, act, budget())
    assert check_allocation(pf, a, act, budget(), tol=1e-9) == {} and bool(pf.feasible[0])
    r = pf.rate_bps[0]
    assert float(r[4]) == pytest.approx(RMIN, rel=1e-9)
    assert bool((r[[0, 1, 2, 3, 5]] > 1.1 * RMIN).all())
    assert float(r[0]) == pytest.approx(float(r[1]), rel=1e-9)  # identical users, equal rates
    assert float(r.log().sum()) > float(ex.rate_bps.log().sum()) + 1.0


@pytest.mark.parametrize("name", ["exact", "proportional_fair"])
def test_zero_gain_user_gets_nothing_and_padding_changes_nothing(name: str) -> None:
    """An active user with zero gain cannot be served: it gets no band, no power, no rate and the
    full slack R_min/10 (the slot is infeasible); the others still get 0.9 R_min or more. An
    extra inactive user changes no one's allocation."""
    a = torch.tensor([[1e10, 5e9, 0.0, 2e9, 3e9]], dtype=torch.float64)
    act = torch.tensor([[True, True, True, True, False]])
    alloc = ALLOCATORS[name]()
    out = alloc.allocate(a, act, budget())
    assert not bool(out.feasible[0])
    for field in ("bandwidth_hz", "power_w", "rate_bps"):
        assert float(getattr(out, field)[0, 2]) == 0.0, field
        assert float(getattr(out, field)[0, 4]) == 0.0, field
    torch.testing.assert_close(
        out.slack_bps[0], torch.tensor([1e5, 1e5, 1e5, 1e5, 0.0], dtype=torch.float64)
    )
    assert bool((out.rate_bps[0, [0, 1, 3]] >= 0.9 * RMIN * (1 - 1e-9)).all())
    assert float(out.bandwidth_hz.sum()) == pytest.approx(B_HZ, rel=1e-9)
    alone = alloc.allocate(a[:, :4], act[:, :4], budget())
    for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps"):
        torch.testing.assert_close(
            getattr(alone, field)[0], getattr(out, field)[0, :4], rtol=1e-12, atol=1e-6
        )


@pytest.mark.parametrize("k", [4, 6])
def test_fronthaul_below_k_times_0_9_r_min_serves_the_strongest(k: int) -> None:
    """C_f = 3.2 Mbps < K 0.9 R_min: the three strongest users get 0.9 R_min (the most that fit),
    the other K - 3 share the remaining 0.5 Mbps equally (max-min); infeasible."""
    a = typical_gains(1, k, seed=4)
    out = ExactAllocator().allocate(a, torch.ones(1, k, dtype=torch.bool), budget(3.2e6))
    order = a[0].argsort(descending=True)
    expect = torch.full((k,), 0.5e6 / (k - 3), dtype=torch.float64)
    expect[:3] = 0.9 * RMIN
    torch.testing.assert_close(out.rate_bps[0, order], expect, rtol=1e-9, atol=0.0)
    assert not bool(out.feasible[0])
    assert float(out.slack_bps.min()) == pytest.approx(0.1 * RMIN, rel=1e-12)


@pytest.mark.parametrize("name", PLAIN)
def test_fronthaul_of_exactly_k_times_0_9_r_min_is_feasible(name: str) -> None:
    """C_f = K 0.9 R_min exactly: every user at 0.9 R_min with slack R_min/10 fits."""
    a = typical_gains(2, 6, seed=4)
    out = ALLOCATORS[name]().allocate(a, torch.ones(2, 6, dtype=torch.bool), budget(5.4e6))
    assert out.feasible.tolist() == [True, True]
    torch.testing.assert_close(out.rate_bps, torch.full((2, 6), 0.9e6, dtype=torch.float64))
    torch.testing.assert_close(out.slack_bps, torch.full((2, 6), 1e5, dtype=torch.float64))


def test_identical_users_keep_their_order_under_exact() -> None:
    """Ties are broken by the user index: of 240 identical strongest users the first one listed
    takes the spare resources, the others sit at R_min."""
    k = 300
    a = torch.full((1, k), 1e12, dtype=torch.float64)
    a[0, ::7] = 3e11
    act = torch.ones_like(a, dtype=torch.bool)
    act[0, ::5] = False
    out = ExactAllocator().allocate(a, act, budget(5e9))
    assert bool(out.feasible[0])
    assert int(out.rate_bps[0].argmax()) == 1  # user 0 is inactive
    assert float(out.rate_bps[0, 1]) > 2 * RMIN
