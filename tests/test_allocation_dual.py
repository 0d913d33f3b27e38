"""``dual_ascent`` (issue 11, point 3): feasible wherever ``exact`` is, within 2 % of its sum rate
on the paper's slots, stopping on its duality-gap tolerance; its batched Lambert W and steps."""

from __future__ import annotations

import math

import pytest
import torch

from aeronet.allocation.common import costs_log, hinv
from aeronet.allocation.dual_ascent import DualAscent
from aeronet.allocation.dual_ascent_steps import (
    chain_slack,
    lambertw0,
    least_chain_slack,
    snr_at_bandwidth_price,
    sort_users,
)
from aeronet.allocation.exact import ExactAllocator
from aeronet.interfaces import Budget

B_HZ, P_W, RMIN = 20e6, 2.0, 1e6


def paper_slots(csi: str, envs: int = 32, steps: int = 4, seed: int = 3) -> torch.Tensor:
    """Gains ``(envs*steps, 22)`` [Hz/W] the allocator sees in scenarios/paper.yaml (K = 22,
    one UAV, 100 m), the UAV moved by seeded random displacements; ``csi`` as named."""
    from aeronet.core.simulator import Simulator

    sim = Simulator.from_scenario(
        "scenarios/paper.yaml", num_envs=envs, overrides=[f"channel.csi={csi}"]
    )
    sim.reset(seeds=torch.arange(seed, seed + envs))
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(steps):
        move = (torch.rand(envs, sim.num_uavs, 2, generator=gen) * 2.0 - 1.0) * sim.step_max_m
        sim.step(move)
        r = sim.record
        fading = torch.ones_like(r.fading_power) if csi == "mean" else r.fading_power
        out.append(r.pathloss_gain.double() * fading.double() / sim.noise_psd_w_per_hz)
    return torch.cat(out).reshape(-1, sim.num_users)


@pytest.fixture(scope="module", params=["mean", "instantaneous"])
def slots(request) -> tuple[str, torch.Tensor]:
    return request.param, paper_slots(request.param)


@pytest.mark.parametrize("cf", [500e6, 200e6])
def test_feasible_where_exact_is_and_near_its_sum_rate(slots, cf: float) -> None:
    """Issue 11's targets: feasible in >= 95 % of exact's feasible slots, mean gap <= 2 %."""
    csi, gain = slots
    act = torch.ones_like(gain, dtype=torch.bool)
    bud = Budget(B_HZ, P_W, RMIN, cf)
    ref = ExactAllocator().allocate(gain, act, bud)
    out = DualAscent().allocate(gain, act, bud)
    ok = ref.feasible
    assert int(ok.sum()) >= 64, csi  # enough feasible slots for the share to mean something
    share = float(out.feasible[ok].double().mean())
    both = ok & out.feasible
    gap = 1.0 - out.rate_bps.sum(1)[both] / ref.rate_bps.sum(1)[both]
    assert share >= 0.95, (csi, cf, share)
    assert float(gap.mean()) <= 0.02, (csi, cf, float(gap.mean()))
    # Much tighter in fact (certified gap 1e-6 by default); slack rows may beat exact by the
    # phase-1 tolerance only.
    assert float(gap.abs().max()) <= 1e-3, (csi, cf, float(gap.abs().max()))
    # Infeasible slots are flagged by both and serve as many users at 0.9 R_min as exact does.
    bad = ~ref.feasible
    assert not bool(out.feasible[bad].any())
    if bool(bad.any()):
        served = (out.rate_bps[bad] >= 0.9 * RMIN * (1 - 1e-9)).sum(1)
        served_ref = (ref.rate_bps[bad] >= 0.9 * RMIN * (1 - 1e-9)).sum(1)
        assert float(served.double().mean()) >= float(served_ref.double().mean()) - 0.5


def test_stops_on_the_gap_tolerance_not_the_cap() -> None:
    gain = paper_slots("mean", envs=16, steps=2)
    act = torch.ones_like(gain, dtype=torch.bool)
    bud = Budget(B_HZ, P_W, RMIN, 500e6)
    opt = ExactAllocator().allocate(gain, act, bud).rate_bps.sum(1)
    iters = []
    for tol in (1e-3, 1e-6, 1e-9):
        alloc = DualAscent(DualAscent.Params(gap_tol=tol, iterations=500))
        out, info = alloc.solve(gain, act, bud)
        assert bool(info.converged.all())
        assert float(info.iterations.max()) < 500  # stopped by the tolerance
        assert float(info.gap.max()) <= tol
        got = out.rate_bps.sum(1)
        assert bool((got <= opt * (1 + 1e-9)).all())
        assert bool((got >= opt * (1 - tol - 1e-9)).all())  # the certificate holds
        # Weak duality: the reported prices bound the optimum from above, within tol.
        t, c = RMIN / B_HZ, 500e6 / B_HZ
        dual = info.lam_b + info.lam_p + info.eta * c - t * info.nu.sum(1)
        assert bool((dual * B_HZ >= opt * (1 - 1e-9)).all())
        assert bool((info.nu >= 0).all()) and bool((info.lam_b > 0).all())
        iters.append(float(info.iterations.mean()))
    assert iters[0] <= iters[1] <= iters[2] and iters[0] < iters[2]
    # A cap that binds is reported as not converged, and the result is still valid.
    out, info = DualAscent(DualAscent.Params(iterations=1, gap_tol=1e-12)).solve(gain, act, bud)
    assert not bool(info.converged.all()) and float(info.iterations.max()) <= 1
    assert bool(out.feasible.all())


def test_fronthaul_binding_slots_stop_at_once() -> None:
    """Where the optimum exceeds C_f the bound min(C_f, .) meets the recovered C_f at once."""
    gain = paper_slots("mean", envs=16, steps=2)
    act = torch.ones_like(gain, dtype=torch.bool)
    out, info = DualAscent().solve(gain, act, Budget(B_HZ, P_W, RMIN, 50e6))
    torch.testing.assert_close(out.rate_bps.sum(1), torch.full((gain.shape[0],), 50e6).double())
    assert float(info.iterations.max()) <= 2 and bool((info.eta == 1).all())


def test_slack_rows_match_exact() -> None:
    """Slots that need slack get exact's least slack (weakest users first), to the tolerance."""
    gain = paper_slots("instantaneous", envs=64, steps=4, seed=11)
    act = torch.ones_like(gain, dtype=torch.bool)
    bud = Budget(B_HZ, P_W, RMIN, 500e6)
    ref = ExactAllocator().allocate(gain, act, bud)
    out = DualAscent().allocate(gain, act, bud)
    rows = ref.feasible & (ref.slack_bps.sum(1) > 1e3)
    assert int(rows.sum()) >= 2  # the batch has slots that need slack
    assert bool(out.feasible[rows].all())
    torch.testing.assert_close(
        out.slack_bps.sum(1)[rows], ref.slack_bps.sum(1)[rows], rtol=1e-4, atol=10.0
    )
    torch.testing.assert_close(
        out.rate_bps.sum(1)[rows], ref.rate_bps.sum(1)[rows], rtol=1e-3, atol=0.0
    )


def test_lambertw_identity_and_scipy() -> None:
    x = torch.cat(
        [
            torch.tensor([-1.0 / math.e, -0.3678794, 0.0, 1.0, math.e], dtype=torch.float64),
            -torch.logspace(-300, math.log10(1 / math.e) - 1e-12, 800, dtype=torch.float64),
            torch.logspace(-300, 250, 800, dtype=torch.float64),
        ]
    )
    w = lambertw0(x)
    assert bool(torch.isfinite(w).all()) and bool((w >= -1.0).all())
    torch.testing.assert_close(w * torch.exp(w), x, rtol=1e-12, atol=1e-15)
    assert float(w[0]) == -1.0 and float(w[2]) == 0.0 and float(w[4]) == pytest.approx(1.0)
    special = pytest.importorskip("scipy.special")
    ref = torch.from_numpy(special.lambertw(x[1:].numpy(), 0).real)
    torch.testing.assert_close(w[1:], ref, rtol=1e-10, atol=1e-12)


def test_lambertw_starts_close_and_converges_cubically() -> None:
    """The docstring's claims one by one: inputs below -1/e are clamped to the branch point
    (W = -1), and from its starting guesses (a few per cent off) two Halley steps already give
    1e-9 relative error over [-1/e, 1e6] (Newton steps or a poor start would not)."""
    from scipy import special

    assert lambertw0(torch.tensor([-5.0, -1.0 / math.e - 1e-3])).tolist() == [-1.0, -1.0]
    x = torch.cat(
        [
            -torch.logspace(-6, math.log10(1 / math.e) - 1e-9, 300, dtype=torch.float64),
            torch.logspace(-6, 6, 300, dtype=torch.float64),
        ]
    )
    ref = torch.from_numpy(special.lambertw(x.numpy(), 0).real)
    torch.testing.assert_close(lambertw0(x, iters=2), ref, rtol=1e-9, atol=1e-12)
    start = lambertw0(x, iters=0)
    assert float(((start - ref).abs() / ref.abs().clamp_min(1e-3)).max()) < 0.1


def test_lambertw_odd_inputs_are_finite() -> None:
    x = torch.tensor([float("nan"), float("inf"), -float("inf"), -5.0, 1e300])
    w = lambertw0(x)
    assert bool(torch.isfinite(w).all())


def test_block_steps_agree_at_projected_prices() -> None:
    """At prices on the dual domain's boundary the water-filling SNR and the Lambert-W SNR are
    one and the same: the root of h(gamma) = a / theta (why one pass per iteration suffices)."""
    a = 10.0 ** torch.linspace(-1.0, 4.0, 41, dtype=torch.float64)
    for theta in (0.05, 0.3, 2.0):
        gamma = hinv(a / theta, steps=4)
        bw, pw = costs_log(torch.log(a / theta), 1.0 / a, accurate=True)
        lam_b = 1.0
        w = lam_b * (bw + theta * pw)  # QoS-priced weight on the boundary: w = c(lam)
        lam_p = theta * lam_b
        g_wf = w * a / (lam_p * math.log(2.0)) - 1.0  # water-filling at fixed bandwidth
        g_lw = snr_at_bandwidth_price(lam_b * math.log(2.0) / w)  # Lambert W at fixed power
        torch.testing.assert_close(g_wf, gamma, rtol=1e-9, atol=1e-12)
        torch.testing.assert_close(g_lw, gamma, rtol=1e-8, atol=1e-10)


def test_least_chain_slack_is_the_least_that_fits() -> None:
    gen = torch.Generator().manual_seed(0)
    a = 10 ** (4 * torch.rand(300, 9, generator=gen, dtype=torch.float64))
    reach = (torch.rand(300, 9, generator=gen) < 0.8).double()
    s = sort_users(a, reach)
    c = 5 * torch.rand(300, 9, generator=gen, dtype=torch.float64) * s.reach
    t, smax = 0.05, 0.005
    sig = least_chain_slack(c, t, smax, s)

    def use(x: torch.Tensor) -> torch.Tensor:
        return ((t - chain_slack(x, smax, s)) * c).sum(1)

    inside = (sig > 0) & (sig <= s.n * smax)
    assert int(inside.sum()) > 5
    torch.testing.assert_close(use(sig)[inside], torch.ones(int(inside.sum())).double())
    assert bool((use(sig * (1 - 1e-9))[inside] > 1.0).all())
    assert bool(((t * c.sum(1) <= 1.0) == (sig == 0)).all())
    assert bool((sig[(~inside) & (sig > 0)] > s.n[(~inside) & (sig > 0)] * smax).all())


def _random_sorted(rows: int, k: int, seed: int):
    gen = torch.Generator().manual_seed(seed)
    a = 10 ** (4 * torch.rand(rows, k, generator=gen, dtype=torch.float64))
    reach = (torch.rand(rows, k, generator=gen) < 0.8).double()
    s = sort_users(a, reach)
    bw = 3 * torch.rand(rows, k, generator=gen, dtype=torch.float64) * s.reach
    pw = 3 * torch.rand(rows, k, generator=gen, dtype=torch.float64) * s.reach
    return s, bw, pw


def test_strongest_count_by_hand() -> None:
    """How many of the strongest users fit one budget at ``low`` each, the last one counted by
    the share of its bits that still fit: a plain loop over the users of each row."""
    from aeronet.allocation.dual_ascent_steps import strongest_count

    s, c, _ = _random_sorted(200, 7, seed=1)
    low = 0.12
    got = strongest_count(c, low, s)
    for i in range(c.shape[0]):
        count, left = 0.0, 1.0
        for j in range(int(s.n[i])):
            need = low * float(c[i, j])
            if need <= left:
                count, left = count + 1.0, left - need
            else:
                count += left / need
                break
        assert float(got[i]) == pytest.approx(count, abs=1e-9), i
    assert 0 < int((got % 1 > 0).sum()) < 200  # both whole and fractional counts occur


def _least_violating_by_definition(b: list, p: list, k: int, low: float, cap: float) -> list:
    """One row, plain Python: the largest m with the m strongest at ``low`` inside both
    budgets and the fronthaul; then the common rate of the rest by bisection."""
    n = len(b)

    def fits(m: int) -> bool:
        return low * sum(b[:m]) <= 1 and low * sum(p[:m]) <= 1 and m * low <= cap * (1 + 1e-12)

    m = max(j for j in range(n + 1) if fits(j))

    def ok(r: float) -> bool:
        used_b = low * sum(b[:m]) + r * sum(b[m:])
        used_p = low * sum(p[:m]) + r * sum(p[m:])
        return used_b <= 1 + 1e-12 and used_p <= 1 + 1e-12 and m * low + r * (n - m) <= cap

    lo_r, hi_r = (low, low) if ok(low) else (0.0, low)
    for _ in range(100):
        mid = 0.5 * (lo_r + hi_r)
        lo_r, hi_r = (mid, hi_r) if ok(mid) else (lo_r, mid)
    return [low] * m + [lo_r] * (n - m) + [0.0] * (k - n)


@pytest.mark.parametrize("cap", [100.0, 0.35], ids=["loose_fronthaul", "tight_fronthaul"])
def test_least_violating_targets_by_their_definition(cap: float) -> None:
    """The largest m strongest users at ``low`` that fit both budgets and the fronthaul, then one
    common rate for the other reachable users, the largest the leftovers allow (found here by
    bisection, not by the closed form), never above ``low``."""
    from aeronet.allocation.dual_ascent_steps import least_violating

    s, bw, pw = _random_sorted(200, 7, seed=2)
    low = 0.1
    got = least_violating(bw, pw, low, cap, s)
    for i in range(bw.shape[0]):
        n = int(s.n[i])
        want = _least_violating_by_definition(
            bw[i, :n].tolist(), pw[i, :n].tolist(), bw.shape[1], low, cap
        )
        torch.testing.assert_close(
            got[i], torch.tensor(want, dtype=torch.float64), atol=1e-9, rtol=0
        )


def test_no_users_or_no_cells_give_empty_feasible_allocations_and_zero_prices() -> None:
    for n, k in ((3, 0), (0, 4)):
        gain = torch.zeros(n, k, dtype=torch.float64)
        out, info = DualAscent().solve(
            gain, torch.zeros(n, k, dtype=torch.bool), Budget(B_HZ, P_W, RMIN, 5e8)
        )
        for f in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps"):
            assert getattr(out, f).shape == (n, k), f
        assert out.feasible.tolist() == [True] * n
        assert info.converged.tolist() == [True] * n and info.converged.dtype == torch.bool
        for f in ("iterations", "gap", "lam_b", "lam_p", "eta"):
            assert getattr(info, f).tolist() == [0.0] * n, f
        assert info.nu.shape == (n, k)


@pytest.mark.parametrize("cf", [500e6, 0.95e6], ids=["loose", "fronthaul_slack"])
def test_a_single_user_gets_the_whole_cell(cf: float) -> None:
    """K = 1: all of B and P_max, the Shannon rate capped by C_f; below R_min the gap is slack
    (0.05 R_min here, inside R_min / 10), as exact says."""
    a = torch.tensor([[3e7]], dtype=torch.float64)
    act = torch.ones_like(a, dtype=torch.bool)
    bud = Budget(B_HZ, P_W, RMIN, cf)
    out, info = DualAscent().solve(a, act, bud)
    ref = ExactAllocator().allocate(a, act, bud)
    shannon = B_HZ * math.log2(1 + float(a) * P_W / B_HZ)
    assert float(out.rate_bps) == pytest.approx(min(shannon, cf), rel=1e-6)
    assert float(out.bandwidth_hz) == pytest.approx(B_HZ, rel=1e-9)
    assert float(out.slack_bps) == pytest.approx(float(ref.slack_bps), abs=1.0)
    assert bool(out.feasible[0]) and bool(ref.feasible[0])
    assert float(info.iterations[0]) >= 0


def test_infeasible_slots_get_exacts_least_violating_rates() -> None:
    """Where no allocation serves everyone (SPEC 4: the strongest at 0.9 R_min, max-min over
    the rest), dual_ascent serves exactly as many users as exact, and its common level for the
    others is exact's to 5 % (it is set at dual_ascent's own per-bit prices: measured up to
    4.3 % apart on these slots)."""
    gain = paper_slots("instantaneous", envs=64, steps=4, seed=11) * 0.02  # a weak cell
    act = torch.ones_like(gain, dtype=torch.bool)
    bud = Budget(B_HZ, P_W, RMIN, 500e6)
    ref = ExactAllocator().allocate(gain, act, bud)
    out, info = DualAscent().solve(gain, act, bud)
    bad = ~ref.feasible
    assert int(bad.sum()) >= 8
    assert not bool(out.feasible[bad].any())
    low = 0.9 * RMIN * (1 - 1e-6)
    served, served_ref = (out.rate_bps[bad] >= low).sum(1), (ref.rate_bps[bad] >= low).sum(1)
    assert served.tolist() == served_ref.tolist()
    torch.testing.assert_close(
        out.rate_bps[bad].min(1).values, ref.rate_bps[bad].min(1).values, rtol=0.05, atol=100.0
    )
    assert bool((info.iterations >= 0).all())


def test_inactive_users_inside_a_row_change_nothing_for_the_others() -> None:
    """A row whose inactive users sit between active ones (other cells' users): they get
    nothing, and the active users get what exact gives them (the same optimum)."""
    gain = paper_slots("mean", envs=8, steps=2)
    act = torch.rand(gain.shape, generator=torch.Generator().manual_seed(4)) < 0.7
    bud = Budget(B_HZ, P_W, RMIN, 200e6)
    out = DualAscent().allocate(gain, act, bud)
    ref = ExactAllocator().allocate(gain, act, bud)
    for f in ("bandwidth_hz", "power_w", "rate_bps"):
        assert bool((getattr(out, f)[~act] == 0).all()), f
    assert torch.equal(out.feasible, ref.feasible) and bool(ref.feasible.any())
    ok = ref.feasible
    torch.testing.assert_close(
        out.rate_bps.sum(1)[ok], ref.rate_bps.sum(1)[ok], rtol=1e-4, atol=0.0
    )
