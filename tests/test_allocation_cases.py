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
    assert isinstance(cls(cls.Params(), None), cls)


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
