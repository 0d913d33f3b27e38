"""Algorithm 1's bandwidth and slack loops hand their long tails to numpy (CPU): bit for bit
the same as the torch loops."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import pytest
import torch

import aeronet.allocation.qos_heuristic as qh
from aeronet.allocation.qos_heuristic import QoSHeuristic
from aeronet.interfaces import Budget
from aeronet.native import alg1 as native_alg1
from aeronet.native import build

#: Reasons a C kernel is off that are failures where a compiler and AVX2 are there.
BROKEN = ("build failed", "could not load", "differs", "not one fused")


def require_native(available: bool, status: str, what: str) -> None:
    """Skip where a C kernel cannot run here (no compiler, torch's CPU kernels not AVX2,
    turned off); *fail* where it should and does not (its build or its bit check failed)."""
    if available:
        return
    if any(word in status for word in BROKEN):
        pytest.fail(f"{what} should run here and does not: {status}")
    pytest.skip(f"{what} is {status}")


def fresh_native(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, *kernels: ModuleType) -> Path:
    """No C kernel loaded, nor any of ``kernels``' (their ``_STATE``) checked, in this process,
    and an empty native cache (returned): the next use builds, loads and checks afresh."""
    monkeypatch.setattr(build, "_LOADED", {})
    monkeypatch.setattr(build, "REASONS", {})
    for kernel in kernels:
        monkeypatch.setattr(kernel, "_STATE", {})
    monkeypatch.setenv("AERONET_NATIVE_DIR", str(tmp_path / "native"))
    return tmp_path / "native"


def require_native_tail() -> None:
    """:func:`require_native` for Algorithm 1's C loops (the tail's checks included)."""
    require_native(native_alg1.tail_kernel() is not None, native_alg1.status(), "the C loops")


def problems(n: int, k: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` cells of ``k`` users [Hz/W]: 100-400 m links scaled over four decades (from cells
    that fit at once to cells that never fit), random activity, some with one or two users."""
    g = torch.Generator().manual_seed(seed)
    d = 100.0 + 300.0 * torch.rand(n, k, generator=g, dtype=torch.float64)
    scale = 10.0 ** (4.0 * torch.rand(n, 1, generator=g, dtype=torch.float64) - 3.0)
    a = 1e-5 * d**-2.2 / 1e-20 * scale
    act = torch.rand(n, k, generator=g) < 0.8
    act[: n // 8] = False
    act[: n // 16, 0] = True  # one active user
    act[n // 16 : n // 8, :2] = True  # two
    # Two users, one just short of R_min even with the whole band (3.12e5 - 3.53e5 Hz/W at
    # B = 20 MHz, P = 2 W) and one 1e6 times stronger: it gives up bandwidth until the
    # 1e-12 floor binds, and the transfer renormalises.
    hard = slice(n // 8, n // 8 + n // 16)
    a[hard, 0] = 3.15e5 + 0.35e5 * torch.rand(n // 16, generator=g, dtype=torch.float64)
    a[hard, 1] = 1e6 * a[hard, 0]
    act[hard] = False
    act[hard, :2] = True
    return a, act


@pytest.mark.parametrize("k", [22, 5])
@pytest.mark.parametrize("tight", [False, True])  # the fronthaul: loose, or 0.6 K R_min
# An odd I_max leaves an odd count of transfers when a cycle is found (on an even iteration):
# such rows make one more transfer and are frozen then.
@pytest.mark.parametrize("max_iters", [200, 199])
@pytest.mark.parametrize("native", [False, True])  # the numpy tail, or the C one
def test_numpy_tail_is_the_torch_loop_bit_for_bit(
    k: int, tight: bool, max_iters: int, native: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if native:
        require_native_tail()
    monkeypatch.setattr(qh, "_NATIVE", native)
    a, act = problems(600, k, seed=k)
    fronthaul_bps = 0.6 * k * 1e6 if tight else 500e6
    budget = Budget(20e6, 2.0, 1e6, fronthaul_bps)
    calls: list[int] = []
    stats: list[dict[str, int]] = []
    owner, name = (native_alg1, "transfer_tail") if native else (qh, "_transfer_tail")
    tail = getattr(owner, name)

    def spy(br: torch.Tensor, *rest: object) -> torch.Tensor:
        calls.append(int(rest[-1]))  # the iterations left to it
        stats.append({})
        return tail(br, *rest, stats=stats[-1])

    monkeypatch.setattr(owner, name, spy)
    kinds: list[str] = []
    owner, name = (native_alg1, "slack_passes") if native else (qh, "_slack_passes_numpy")
    passes = getattr(owner, name)

    def slack_spy(*args: object) -> tuple:
        kinds.append(str(args[-2]))
        return passes(*args)

    monkeypatch.setattr(owner, name, slack_spy)
    outs = []
    # torch only; the tail from 64 rows; the tail at once; the tail after 4 iterations
    for rows, after in ((0, 10**9), (64, 10**9), (10**9, 10**9), (0, 4)):
        monkeypatch.setattr(qh, "_NUMPY_TAIL_ROWS", rows)
        monkeypatch.setattr(qh, "_NUMPY_SLACK_ROWS", rows)  # the slack passes likewise
        monkeypatch.setattr(qh, "_NUMPY_TAIL_AFTER", after)
        calls.clear()
        stats.clear()
        outs.append(QoSHeuristic(QoSHeuristic.Params(max_iters=max_iters)).allocate(a, act, budget))
        if rows == 0 and after > max_iters:
            assert not calls
        elif rows == 0:
            assert calls == [max_iters - 4]  # handed over at iteration 4
        elif rows == 10**9:
            assert max(calls) >= 150  # the tail takes over (nearly) all of I_max ...
            # ... and the rows that never fit leave it in a 2-cycle, long before I_max: the
            # jump to the end is exercised here, and must give the torch loop's bits.
            assert sum(st["frozen"] for st in stats) >= 30
            assert max(st["iterations"] for st in stats) < 100
    # the slack loops ran in numpy on busy rows: the power loop, and the fronthaul loop when
    # the cap is below K R_min
    assert ("fronthaul" in kinds) == tight
    assert "power" in kinds
    assert float(outs[0].slack_bps.max()) > 0
    if k == 22:  # both kinds of rows are there
        assert not bool(outs[0].feasible.all()) and bool(outs[0].feasible.any())
    for out in outs[1:]:
        for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps", "feasible"):
            assert torch.equal(getattr(out, field), getattr(outs[0], field)), field


@pytest.mark.parametrize("odd", [False, True])  # I_max - 4 transfers to come, or one fewer
def test_rows_handed_over_alone_are_the_vector_tail(
    lookahead_tails: list[tuple], odd: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The transfer tail hands its last open rows to ``_one_row_tail`` one by one: the same
    bits as the vector passes, for rows handed over at every iteration, so in every state a
    row can be in there (before the first cycle test and after it, with a cycle freeze
    pending, about to fit or to freeze), and the stats agree."""
    seen = {"calls": 0, "wait": 0, "prev2": 0, "frozen": 0, "fit": 0}
    one_row = qh._one_row_tail

    def spy(row, cst, prev2, wait, *rest):  # type: ignore[no-untyped-def]
        seen["calls"] += 1
        seen["wait"] += int(wait)
        seen["prev2"] += int(prev2 is not None)
        out = one_row(row, cst, prev2, wait, *rest)
        seen["frozen" if out[2] else "fit"] += 1
        return out

    monkeypatch.setattr(qh, "_one_row_tail", spy)
    for args in lookahead_tails:
        args = (*args[:-1], args[-1] - int(odd))
        monkeypatch.setattr(qh, "_ONE_ROW", 0)
        want_stats: dict[str, int] = {}
        want = qh._transfer_tail(*args, stats=want_stats)
        assert want_stats["frozen"] > 0 or want_stats["iterations"] < 20
        monkeypatch.setattr(qh, "_ONE_ROW", 10**9)
        for start in range(0, want_stats["iterations"] + 2):
            monkeypatch.setattr(qh, "_ONE_ROW_FROM", start)
            stats: dict[str, int] = {}
            got = qh._transfer_tail(*args, stats=stats)
            assert torch.equal(got, want), start
            assert stats == want_stats, start
        for rows in (1, 3):  # the default rule: the last open rows only
            monkeypatch.setattr(qh, "_ONE_ROW", rows)
            monkeypatch.setattr(qh, "_ONE_ROW_FROM", 0)
            assert torch.equal(qh._transfer_tail(*args), want)
    assert seen["calls"] > 100 and seen["frozen"] > 10 and seen["fit"] > 10
    assert 0 < seen["prev2"] < seen["calls"]
    if odd:  # an odd count to come when a cycle is found: its freeze waits one transfer
        assert seen["wait"] > 0


@pytest.mark.parametrize("less", [0, 1, 7, 150])  # I_max - 4 transfers to come, or fewer
@pytest.mark.parametrize("split", [False, True])  # one call, or 3 chunks side by side
def test_c_tail_is_the_numpy_tail(
    lookahead_tails: list[tuple], less: int, split: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The C transfer tail (:mod:`aeronet.native.alg1`) gives the numpy tail's bandwidths and
    stats bit for bit, on the look-ahead's own tails (rows that fit, rows frozen in a cycle,
    with an even or odd count of transfers to come, and rows cut short by ``I_max``), also
    cut into chunks (:mod:`aeronet.native.parallel`: the stats are then the chunks' most
    iterations and their frozen rows summed)."""
    require_native_tail()
    from aeronet.native import parallel

    monkeypatch.setattr(native_alg1, "TAIL_ROWS_PER_CHUNK", 1)
    monkeypatch.setattr(parallel, "THREADS", 3 if split else 1)
    frozen = 0
    for args in lookahead_tails:
        args = (*args[:-1], args[-1] - less)
        want_stats: dict[str, int] = {}
        got_stats: dict[str, int] = {}
        want = qh._transfer_tail(*args, stats=want_stats)
        got = native_alg1.transfer_tail(*args, stats=got_stats)
        assert got.dtype == want.dtype and torch.equal(got, want)
        assert got_stats == want_stats
        frozen += want_stats["frozen"]
    assert frozen > 0 or less == 150  # rows cut short by I_max may never freeze


def test_tail_weights_do_not_depend_on_where_an_entry_sits() -> None:
    """The tail's ``w`` is a function of its inputs alone: the same entry gives the same bits
    in arrays of any length and at any offset (torch's scalar remainder loop of ``exp2`` would
    differ by an ulp here and there; the cycle jump needs ``w`` to be a function of ``b``)."""
    import numpy as np

    rng = np.random.default_rng(0)
    n = 4099
    b = rng.uniform(1e-3, 0.2, n)
    rl = rng.uniform(0.0, 0.5, n)
    inact = np.zeros(n)
    inv_a = rng.uniform(0.5, 2.0, n)
    whole = qh._weights(b, rl, inact, inv_a)
    for length in range(1, 70):
        for start in (0, 1, 5, 1000):
            sl = slice(start, start + length)
            part = qh._weights(b[sl].copy(), rl[sl].copy(), inact[sl].copy(), inv_a[sl].copy())
            assert np.array_equal(part, whole[sl]), (start, length)
    two_d = qh._weights(*(x[:4092].reshape(-1, 22) for x in (b, rl, inact, inv_a)))
    assert np.array_equal(two_d.reshape(-1), whole[:4092])


@pytest.mark.parametrize("tight", [False, True])
def test_reused_p_min_and_rates_are_the_recomputed_ones(
    tight: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``allocate`` keeps the power loop's ``p_min`` for the rows it left alone and the
    water-filling's rates for the rows whose power stayed: the same bits as computing both
    again on every row (here the rows of every kind are there: skipped, busy in the power
    loop, over the fronthaul cap in the water-filling)."""
    from aeronet.allocation.common import rate

    a, act = problems(600, 22, seed=7)
    budget = Budget(20e6, 2.0, 1e6, 0.6 * 22 * 1e6 if tight else 500e6)
    seen: dict[str, int] = {}
    final_p_min, waterfill = qh._final_p_min, qh.waterfill_paper

    def spy_p_min(prob, b, s, need):  # type: ignore[no-untyped-def]
        # the rows that skip the loops: no split serves their power floor (as allocate says)
        floor = (prob.rate_min - prob.slack_max) * qh.LN2 * prob.actf / prob.a.clamp_min(qh.TINY)
        seen["skipped"] = int((floor.sum(1) > 1.0).sum())
        seen["busy"] = int(need["busy"].numel())
        return final_p_min(prob, b, s, need)

    def spy_waterfill(*args, **kw):  # type: ignore[no-untyped-def]
        dp, r0, over = waterfill(*args, **kw)
        seen["over"] = 0 if over is None else int(over.numel())
        return dp, r0, over

    monkeypatch.setattr(qh, "_final_p_min", spy_p_min)
    monkeypatch.setattr(qh, "waterfill_paper", spy_waterfill)
    reused = QoSHeuristic().allocate(a, act, budget)
    assert seen["skipped"] > 0 and seen["busy"] > 0
    assert (seen["over"] > 0) == tight

    def full_p_min(prob, b, s, need):  # type: ignore[no-untyped-def]
        return qh._need(b, (prob.rate_min - s) * prob.actf, prob.a)[0]

    def every_row(*args, **kw):  # type: ignore[no-untyped-def]
        dp, _, _ = waterfill(*args, **kw)
        b, a_, p0 = args[0], args[1], args[2]
        return dp, rate(b, p0 + dp, a_) * float("nan"), torch.arange(b.shape[0])

    monkeypatch.setattr(qh, "_final_p_min", full_p_min)
    monkeypatch.setattr(qh, "waterfill_paper", every_row)  # every row's rate computed again
    again = QoSHeuristic().allocate(a, act, budget)
    for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps", "feasible"):
        assert torch.equal(getattr(reused, field), getattr(again, field)), field


@pytest.mark.parametrize("tight", [False, True])
def test_slack_passes_jump_over_a_users_run(tight: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """A slack pass is one change of ``argmin chi``, not one ``delta_s``: it jumps to where the
    chosen user's ``chi`` passes the second smallest (or the need is met). Counted on the
    numpy passes: their rows' passes, summed, are well below the increments they add (one
    increment a pass, still Algorithm 1's result, would need one pass per increment)."""
    a, act = problems(600, 22, seed=22)
    budget = Budget(20e6, 2.0, 1e6, 0.6 * 22 * 1e6 if tight else 500e6)
    ds = 1e4 / 20e6  # delta_s in normalised units
    seen: list[tuple[str, int, float]] = []  # kind, row-passes, increments
    monkeypatch.setattr(qh, "_NATIVE", False)  # numpy's passes, counted
    passes = qh._slack_passes_numpy

    def spy(*args: object) -> tuple:
        stats: dict[str, int] = {}
        out = passes(*args, stats=stats)
        increments = ((out[0] - args[0]) / ds).round().sum()  # type: ignore[operator]
        seen.append((str(args[-2]), stats["row_passes"], float(increments)))
        return out

    monkeypatch.setattr(qh, "_slack_passes_numpy", spy)
    QoSHeuristic().allocate(a, act, budget)
    kinds = {kind for kind, _, _ in seen}
    assert "power" in kinds and ("fronthaul" in kinds) == tight
    for kind, n_passes, increments in seen:  # measured: 0.54 (power), 0.79 (fronthaul)
        assert 0 < n_passes < (0.65 if kind == "power" else 0.9) * increments, seen
