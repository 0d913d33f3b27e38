"""The ``exact`` allocator's C solve (:mod:`aeronet.native.exact`): torch's solve, bit for bit,
on every stage and on odd inputs; refused where its replayed kernels are not torch's."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from aeronet.allocation import common
from aeronet.allocation import exact as ex
from aeronet.allocation.exact import ExactAllocator
from aeronet.interfaces import Budget
from aeronet.native import build
from aeronet.native import exact as native_exact
from tests.test_allocation_tail import fresh_native, problems, require_native

FIELDS = ("bandwidth_hz", "power_w", "slack_bps", "rate_bps", "feasible")


def require_c_solve() -> None:
    require_native(ex.native_kernel() is not None, ex.native_status(), "the C exact solve")


def reference(prob: common.Problem, newton: int = 8, search: int = 10) -> list[torch.Tensor]:
    sol = ex.solve(prob, newton, search)
    u = sol.s.unsort
    return [u(sol.b), u(sol.p), u(sol.slack), u(sol.rate), u(sol.targets), sol.level]


def same_bits(got: list[torch.Tensor], want: list[torch.Tensor]) -> None:
    for name, g, w in zip(("b", "p", "slack", "rate", "targets", "level"), got, want):
        assert g.dtype == w.dtype and g.shape == w.shape, name
        if g.is_floating_point():  # the bits themselves (a -0.0 for a 0.0 would show here)
            assert torch.equal(g.view(torch.int64), w.view(torch.int64)), name
        else:
            assert torch.equal(g, w), name


def same_with_and_without_c(allocate, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    """``allocate()`` gives the same allocation with the C solve and with torch's."""
    got = allocate()
    monkeypatch.setattr(native_exact, "ENABLED", False)
    want = allocate()
    monkeypatch.setattr(native_exact, "ENABLED", True)
    for field in FIELDS:
        assert torch.equal(getattr(got, field), getattr(want, field)), field


#: Budget of the stage-2 edge cell (fronthaul loose).
EDGE_BUDGET = Budget(20e6, 2.0, 1e6, 500e6)
#: A fronthaul cap 1e-10 short of ten users at 0.9 R_min: tau = C_f / (0.9 R_min) is then
#: 9.999999999, below the 1e-12 rounding allowance of the max-min count (which keeps 9 users).
CAP_SHORT_OF_TEN_BPS = 9e6 * (1 - 1e-10)


def user0_margin(a: torch.Tensor, act: torch.Tensor, budget: Budget) -> torch.Tensor:
    """``(N,)`` stage 2's relative margin of the strongest user: its rate from the remainder
    over its target, minus 1 (torch's solve accepts stage 2 where it is >= -1e-12)."""
    prob = common.normalize(a, act, budget)
    s = ex.sort_problem(prob)
    sigma_f = (s.n * prob.rate_min - prob.cap).clamp_min(0.0)
    slack = ex.chain_slack(sigma_f, prob.slack_max, s.n, s.pos, s.actf)
    targets = (prob.rate_min - slack) * s.actf
    b, p, _, _ = ex.max_rate_stage(s, targets, 8)
    return ex.rate(b[:, 0], p[:, 0], s.a[:, 0].clamp_min(ex.TINY)) / targets[:, 0] - 1.0


@functools.cache
def stage2_edge() -> tuple[torch.Tensor, torch.Tensor]:
    """A cell scaled (bisection on its gains) to where the remainder just meets the strongest
    user's target, then 1e-13 relative below and above it: the margins are ~-5e-12 (refused
    by the 1e-12 allowance, accepted by a looser one) and ~+5e-12."""
    a, act = problems(4, 22, 21)
    a, act = a[:1], act[:1]
    lo, hi = math.log(0.01), math.log(0.1)  # margin < 0 at lo, > 0 at hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if float(user0_margin(a * math.exp(mid), act, EDGE_BUDGET)) < 0:
            lo = mid
        else:
            hi = mid
    scale = torch.tensor([[1 - 1e-13], [1 + 1e-13]], dtype=a.dtype) * math.exp(hi)
    return a * scale, act.expand(2, -1).contiguous()


def cases() -> list[tuple[str, torch.Tensor, torch.Tensor, Budget]]:
    """Cells that reach every stage: QoS met, least slack, infeasible (max-min), fronthaul
    trims, hopeless users, ties, empty cells, one user, user counts that are not multiples
    of the kernels' 4 lanes, and a row count whose arrays end in a partial vector block."""
    out = []
    for k, seed in ((22, 1), (1, 2), (2, 3), (5, 4), (23, 5), (50, 6), (64, 7), (67, 8)):
        a, act = problems(160, max(k, 2), seed)
        a, act = a[:, :k].contiguous(), act[:, :k].contiguous()
        for cap_bps in (500e6, k * 1.05e6, k * 0.7e6):  # loose, near K R_min, below it
            out.append((f"k{k}-cap{cap_bps:.3g}", a, act, Budget(20e6, 2.0, 1e6, cap_bps)))
    a, act = problems(37, 22, 15)  # 814 entries: torch's arrays end in a partial vector block
    out.append(("rows37", a, act, Budget(20e6, 2.0, 1e6, 23e6)))
    a, act = problems(64, 22, 9)
    a[0] = 0.0  # no gain at all
    a[1, :] = a[1, :1]  # all tied
    a[2, 3] = float("inf")  # sanitised to the largest gain
    a[3, 4] = float("nan")  # sanitised to 0
    a[4, :] = 1e-30  # hopeless users
    out.append(("odd-values", a, act, Budget(20e6, 2.0, 1e6, 40e6)))
    # The two rounding allowances, each with a cell just inside and just outside it.
    a, act = stage2_edge()
    out.append(("stage2-edge", a, act, EDGE_BUDGET))
    a, act = problems(16, 22, 21)
    out.append(
        ("maxmin-count-edge", a, act.fill_(True), Budget(20e6, 2.0, 1e6, CAP_SHORT_OF_TEN_BPS))
    )
    return out


def test_the_edge_cells_sit_at_the_rounding_allowances() -> None:
    """The edge cells above are where the C solve's two 1e-12 allowances decide: stage 2 is
    refused 5e-12 short of the strongest user's target and accepted 5e-12 over it, and the
    max-min count keeps 9 users where tau is 1e-10 short of 10."""
    a, act = stage2_edge()
    margin = user0_margin(a, act, EDGE_BUDGET)
    assert -1e-11 < float(margin[0]) < -1e-12 and 1e-12 < float(margin[1]) < 1e-11, margin
    assert ex.solve(common.normalize(a, act, EDGE_BUDGET)).level.tolist() == [1, 0]
    a, act = problems(16, 22, 21)
    prob = common.normalize(a, act.fill_(True), Budget(20e6, 2.0, 1e6, CAP_SHORT_OF_TEN_BPS))
    sol = ex.solve(prob)
    low = prob.rate_min - prob.slack_max
    assert (sol.level == 2).all() and ((sol.targets == low).sum(1) == 9).all()


@pytest.mark.parametrize("name,a,act,budget", cases(), ids=[c[0] for c in cases()])
def test_c_solve_is_torchs_solve(name: str, a, act, budget: Budget) -> None:
    require_c_solve()
    prob = common.normalize(a, act, budget)
    want = reference(prob)
    same_bits(list(native_exact.solve(prob, 8, 10, ex._LN_H3)), want)


def test_every_stage_is_compared() -> None:
    """The cases above reach all three levels, with and without the fronthaul trim (so the
    comparison is not of QoS-met cells alone)."""
    levels = torch.zeros(3, dtype=torch.int64)
    trimmed = 0
    for _, a, act, budget in cases():
        prob = common.normalize(a, act, budget)
        sol = ex.solve(prob)
        levels += torch.bincount(sol.level, minlength=3)
        trimmed += int((sol.rate.sum(1) >= prob.cap * (1 - 1e-9)).sum())
    assert (levels > 50).all(), levels
    assert trimmed > 50


@pytest.mark.parametrize("newton,search", [(1, 4), (3, 7), (20, 40)])
def test_c_solve_follows_the_iteration_counts(newton: int, search: int) -> None:
    require_c_solve()
    a, act = problems(200, 22, 11)
    prob = common.normalize(a, act, Budget(20e6, 2.0, 1e6, 30e6))
    same_bits(
        list(native_exact.solve(prob, newton, search, ex._LN_H3)), reference(prob, newton, search)
    )


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_allocator_gives_the_same_allocation_with_and_without_c(
    dtype: torch.dtype, monkeypatch: pytest.MonkeyPatch
) -> None:
    require_c_solve()
    a, act = problems(300, 22, 12)
    budget = Budget(20e6, 2.0, 1e6, 30e6)
    params = ExactAllocator.Params(newton_iters=6, search_iters=12)
    calls = {"n": 0}
    real = native_exact.solve

    def spy(*args, **kw):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        return real(*args, **kw)

    monkeypatch.setattr(native_exact, "solve", spy)
    got = ExactAllocator(params).allocate(a.to(dtype), act, budget)
    assert calls["n"] == 1
    monkeypatch.setattr(native_exact, "ENABLED", False)
    want = ExactAllocator(params).allocate(a.to(dtype), act, budget)
    assert calls["n"] == 1  # torch's solve this time
    for field in FIELDS:
        assert torch.equal(getattr(got, field), getattr(want, field)), field


def test_the_simulator_runs_the_same_with_the_c_solve(monkeypatch: pytest.MonkeyPatch) -> None:
    """Whole slots with ``exact``, at instantaneous CSI (many infeasible cells) and with the
    look-ahead observation: the same observations and rewards either way."""
    require_c_solve()
    from aeronet.config import load_scenario
    from aeronet.core.simulator import Simulator
    from tests.conftest import ROOT

    def run(on: bool, overrides: list[str]) -> list[torch.Tensor]:
        monkeypatch.setattr(native_exact, "ENABLED", on)
        cfg = load_scenario(ROOT / "scenarios" / "paper.yaml", overrides)
        sim = Simulator(cfg, 6, seed=3)
        gen = torch.Generator().manual_seed(0)
        out = []
        for _ in range(4):
            d = (torch.rand(6, sim.num_uavs, 2, generator=gen) * 2 - 1) * sim.step_max_m
            r = sim.step(d)
            rec = sim.record
            out += [r.reward.clone(), sim.observations().clone(), rec.feasible.clone()]
            out += [getattr(rec, f).clone() for f in ("bandwidth_hz", "power_w", "rate_bps")]
        return out

    for csi in ("instantaneous", "mean"):
        ov = ["allocation.allocator.name=exact", f"channel.csi={csi}"]
        got, want = run(True, ov), run(False, ov)
        assert len(got) == len(want) > 8
        assert all(torch.equal(x, y) for x, y in zip(got, want))


def test_the_check_refuses_other_kernels(monkeypatch: pytest.MonkeyPatch) -> None:
    """The first-use checks compare the kernel's transcendentals with torch's (MKL's log10 for
    its log2, Sleef's expm1 for its log1p: refused, and named), then whole solves (a reference
    one ulp off in one entry: refused); with torch's own kernels both pass."""
    require_c_solve()
    lib = native_exact.kernel()
    syms = native_exact._SYMBOLS
    try:
        for i, other, name in ((2, "VDLOG10_", "log2"), (3, "Sleef_expm1d4_u10avx2", "log1p")):
            monkeypatch.setattr(native_exact, "_SYMBOLS", (*syms[:i], other, *syms[i + 1 :]))
            assert (native_exact._probe_mismatch(lib) or "").startswith(f"{name} differs")
        monkeypatch.setattr(native_exact, "_SYMBOLS", syms)
        assert native_exact._probe_mismatch(lib) is None  # (it hands torch's kernels back)
        real = ex.solve

        def off_by_an_ulp(prob, *args):  # type: ignore[no-untyped-def]
            sol = real(prob, *args)
            sol.rate[0, 0] = torch.nextafter(sol.rate[0, 0], torch.tensor(1.0, dtype=torch.float64))
            return sol

        monkeypatch.setattr(ex, "solve", off_by_an_ulp)
        assert ex._solve_mismatch(lib) == "the C solve's rate differs from torch's on 1 entries"
        monkeypatch.setattr(ex, "solve", real)
    finally:
        lib.aeronet_exact_set(*(build.torch_symbol(s) for s in syms))
    assert native_exact._probe_mismatch(lib) is None and ex._solve_mismatch(lib) is None


@pytest.fixture
def fresh(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    return fresh_native(monkeypatch, tmp_path, native_exact)


def test_fallbacks_keep_torchs_solve(fresh: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Turned off, on AVX-512 torch (8-lane sums and kernels), without the symbols or a
    compiler: torch's solve runs, the status says why, the allocation is the same."""
    a, act = problems(120, 22, 13)
    budget = Budget(20e6, 2.0, 1e6, 30e6)
    monkeypatch.setattr(native_exact, "ENABLED", False)
    want = ExactAllocator().allocate(a, act, budget)
    monkeypatch.setattr(native_exact, "ENABLED", True)

    def check(reason: str) -> None:
        assert ex.native_kernel() is None
        assert reason in ex.native_status()
        got = ExactAllocator().allocate(a, act, budget)
        for field in FIELDS:
            assert torch.equal(getattr(got, field), getattr(want, field)), field
        build._LOADED.clear()
        native_exact._STATE.clear()

    monkeypatch.setenv("AERONET_NATIVE", "0")
    check("AERONET_NATIVE=0")
    monkeypatch.delenv("AERONET_NATIVE")
    monkeypatch.setenv("CC", "/nonexistent/cc")
    if build.has_avx2():
        check("no C compiler")
    monkeypatch.delenv("CC")
    if torch.backends.cpu.get_cpu_capability() == "AVX2" and build._compiler() is not None:
        symbols, compare = native_exact._SYMBOLS, ex._solve_mismatch
        monkeypatch.setattr(native_exact, "_SYMBOLS", ("VDEXP_", "NO_SUCH_KERNEL_", "VDLOG2_"))
        check("exports no NO_SUCH_KERNEL_")
        monkeypatch.setattr(native_exact, "_SYMBOLS", symbols)
        monkeypatch.setattr(ex, "_solve_mismatch", lambda lib: "the C solve's rate differs")
        check("the C solve's rate differs")
        monkeypatch.setattr(ex, "_solve_mismatch", compare)
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX512")
    check("AVX512")


def test_the_tables_are_aligned_records() -> None:
    """One record per table entry, 64-byte aligned: the C lookups read one cache line."""
    g, _, c, _ = native_exact._tables()
    assert g.shape[1] == 2 and c.shape[1] == 4
    assert g.ctypes.data % 64 == 0 and c.ctypes.data % 64 == 0
    *cols, _ = common._tables("costs", torch.device("cpu"))
    assert np.array_equal(c[:, 2], cols[2].numpy())


def test_strided_and_empty_inputs_solve_as_torch(monkeypatch: pytest.MonkeyPatch) -> None:
    """A transposed (non-contiguous) gain, a broadcast activity mask and a call with no
    cells give torch's answers."""
    require_c_solve()
    a, act = problems(90, 22, 14)
    budget = Budget(20e6, 2.0, 1e6, 30e6)
    cases = [(a.t().contiguous().t(), act[:1].expand(90, 22)), (a[:0], act[:0])]
    for gain, active in cases:
        same_with_and_without_c(
            lambda g=gain, x=active: ExactAllocator().allocate(g, x, budget), monkeypatch
        )


def test_solve_fast_is_solve_and_serves_proportional_fair(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``solve_fast`` (the C solve, in sorted coordinates) is ``solve``, every field; and
    ``proportional_fair``, which starts from it, allocates the same with and without C."""
    require_c_solve()
    from aeronet.allocation.proportional_fair import ProportionalFair

    a, act = problems(150, 22, 16)
    for cap_bps in (500e6, 23e6):
        budget = Budget(20e6, 2.0, 1e6, cap_bps)
        prob = common.normalize(a, act, budget)
        fast, ref = ex.solve_fast(prob, 8, 10), ex.solve(prob, 8, 10)
        assert torch.equal(fast.s.order, ref.s.order)
        for field in ("b", "p", "slack", "rate", "targets", "level"):
            assert torch.equal(getattr(fast, field), getattr(ref, field)), field
        same_with_and_without_c(
            lambda b=budget: ProportionalFair().allocate(a, act, b), monkeypatch
        )
