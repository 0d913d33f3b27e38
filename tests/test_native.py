"""The optional C kernels (:mod:`aeronet.native`): built on first use, checked against torch's
bits before use, and out of the way where they cannot run."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

import aeronet.allocation.qos_heuristic as qh
from aeronet.allocation.qos_heuristic import QoSHeuristic
from aeronet.interfaces import Budget
from aeronet.native import alg1, build
from tests.test_allocation_tail import (
    fresh_native,
    problems,
    require_native,
    require_native_tail,
)


@pytest.fixture
def fresh(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No kernel loaded or checked yet in this process, and an empty native cache."""
    return fresh_native(monkeypatch, tmp_path, alg1)


def allocate(native: bool, monkeypatch: pytest.MonkeyPatch) -> object:
    monkeypatch.setattr(qh, "_NATIVE", native)
    a, act = problems(400, 22, seed=5)
    return QoSHeuristic().allocate(a, act, Budget(20e6, 2.0, 1e6, 500e6))


def test_a_fresh_build_is_checked_and_cached(fresh: Path) -> None:
    require_native_tail()  # (on the process's own kernel: skips where none can run)
    build._LOADED.clear()
    alg1._STATE.clear()
    assert alg1.status() == "on"
    built = list(fresh.glob("alg1_tail-*.so"))
    assert len(built) == 1  # compiled into the cache, no temporary left behind
    build._LOADED.clear()
    alg1._STATE.clear()
    assert alg1.kernel() is not None and list(fresh.glob("*.so")) == built  # reused


def test_the_check_refuses_another_exp2() -> None:
    """The first-use check compares the kernel's exp2 with torch's: Sleef's AVX (no FMA) build
    of the same function rounds otherwise here and there (95 of the 12,304 probes, measured)
    and must be refused; with torch's own it passes."""
    require_native_tail()
    lib = alg1.kernel()
    other = build.torch_symbol("Sleef_exp2d4_u10avx")
    assert other is not None
    try:
        lib.aeronet_set_exp2(other)
        assert "exp2 differs" in (alg1._probe_mismatch(lib) or "")
    finally:
        lib.aeronet_set_exp2(build.torch_symbol("Sleef_exp2d4_u10"))
    assert alg1._probe_mismatch(lib) is None


@pytest.mark.parametrize("n", [1, 3, 4, 5, 15, 16, 17, 22, 50, 63, 64, 65, 200, 256, 1031, 9000])
def test_the_row_sum_is_torchs(n: int) -> None:
    """The kernel's row sum replays torch's CPU sum kernel addition for addition (scalar rows
    below 4 entries, 4-lane partials, the cascade levels past 64 vectors)."""
    require_native_tail()
    lib = alg1.kernel()
    g = np.random.default_rng(n)
    rows = g.uniform(0.0, 1.0, (64, n)) * 10.0 ** g.uniform(-8, 8, (64, n))
    got = np.empty(64)
    lib.aeronet_row_sums(64, n, alg1._ptr(rows), alg1._ptr(got))
    assert np.array_equal(got, torch.sum(torch.from_numpy(rows), 1).numpy())


def test_turned_off_and_failed_builds_fall_back_to_numpy(
    fresh: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``AERONET_NATIVE=0``, a missing compiler and a failing one each leave the numpy tail
    running, with the reason in ``status()`` and the same allocation."""
    want = allocate(False, monkeypatch)
    monkeypatch.setenv("AERONET_NATIVE", "0")
    assert alg1.status() == "off: turned off (AERONET_NATIVE=0)"
    monkeypatch.delenv("AERONET_NATIVE")
    for cc, reason in (("/nonexistent/cc", "no C compiler"), ("false", "the build failed")):
        build._LOADED.clear()
        alg1._STATE.clear()
        monkeypatch.setenv("CC", cc)
        if torch.backends.cpu.get_cpu_capability() == "AVX2":
            assert reason in alg1.status()
        assert alg1.kernel() is None
        got = allocate(True, monkeypatch)  # asks for the C tail, runs numpy's
        for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps", "feasible"):
            assert torch.equal(getattr(got, field), getattr(want, field)), field
    assert not list(fresh.glob("*.so*")) if fresh.exists() else True


def test_allocations_are_the_same_with_and_without_the_c_tail(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    require_native_tail()
    a = allocate(True, monkeypatch)
    b = allocate(False, monkeypatch)
    for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps", "feasible"):
        assert torch.equal(getattr(a, field), getattr(b, field)), field


@pytest.mark.parametrize("tight", [False, True])  # power passes only, or fronthaul ones too
def test_c_slack_passes_are_the_numpy_passes(tight: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The C slack passes give the numpy passes' slack, stuck rows and stats bit for bit, on
    the busy rows ``allocate`` hands over (whole runs, and runs cut short after 1 and 3
    passes), and leave their inputs alone."""
    require_native_tail()
    monkeypatch.setattr(qh, "_NATIVE", False)
    captured: list[tuple] = []
    passes = qh._slack_passes_numpy

    def spy(*args: object) -> tuple:
        captured.append(tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args))
        return passes(*args)

    monkeypatch.setattr(qh, "_slack_passes_numpy", spy)
    a, act = problems(600, 22, seed=11)
    QoSHeuristic().allocate(a, act, Budget(20e6, 2.0, 1e6, 0.6 * 22 * 1e6 if tight else 500e6))
    assert ({c[-2] for c in captured} == {"power", "fronthaul"}) == tight
    for args in captured:
        for max_passes in (args[-1], 3, 1):
            call = (*args[:-1], max_passes)
            want_stats: dict[str, int] = {}
            got_stats: dict[str, int] = {}
            want = passes(*(x.copy() if isinstance(x, np.ndarray) else x for x in call),
                          stats=want_stats)  # fmt: skip
            got = alg1.slack_passes(*call, stats=got_stats)
            assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
            assert got_stats == want_stats
            for before, after in zip(args, call):  # inputs untouched
                if isinstance(before, np.ndarray):
                    assert np.array_equal(before, after, equal_nan=True)


def test_an_error_in_torchs_kernels_is_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    """torch's log2 runs in a call back from C, where an exception cannot propagate: it is
    raised once the C loop returns, not swallowed."""
    require_native_tail()
    a, act = problems(64, 22, seed=3)

    def broken(*args: object, **kw: object) -> None:
        raise ValueError("log2 is broken")

    monkeypatch.setattr(torch, "log2", broken)
    with pytest.raises(RuntimeError, match="inside the C slack passes"):
        QoSHeuristic().allocate(a, act, Budget(20e6, 2.0, 1e6, 500e6))


def test_the_c_passes_run_inside_and_outside_inference_mode(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A rollout allocates under ``torch.inference_mode()`` and the next training step outside
    it, in one process: the C passes' call back into torch must work in both orders."""
    require_native_tail()
    want = allocate(False, monkeypatch)
    with torch.inference_mode():
        inside = allocate(True, monkeypatch)
    outside = allocate(True, monkeypatch)
    with torch.inference_mode():
        again = allocate(True, monkeypatch)
    for got in (inside, outside, again):
        for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps", "feasible"):
            assert torch.equal(getattr(got, field), getattr(want, field)), field


def test_the_lookahead_map_is_the_same_with_the_c_loops(monkeypatch: pytest.MonkeyPatch) -> None:
    """The look-ahead map of ``paper.yaml`` at K = 50 (Algorithm 1 in every candidate world,
    many of them short of power) with the C loops and with the numpy ones: the same scores,
    bit for bit, slot after slot."""
    require_native_tail()
    from aeronet.config import load_scenario
    from aeronet.core.simulator import Simulator
    from tests.conftest import ROOT

    calls = {"transfer_tail": 0, "slack_passes": 0}
    for name in calls:
        real = getattr(alg1, name)

        def spy(*args, _real=real, _name=name, **kw):  # type: ignore[no-untyped-def]
            calls[_name] += 1
            return _real(*args, **kw)

        monkeypatch.setattr(alg1, name, spy)
    scenario = load_scenario(ROOT / "scenarios" / "paper.yaml", ["users.num_users=50"])
    sim = Simulator(scenario, num_envs=12)
    sim.reset()
    gen = torch.Generator().manual_seed(9)
    for _ in range(4):
        sim.step(((torch.rand(12, 1, 2, generator=gen) * 2 - 1) * sim.step_max_m).to(sim.dtype))
        monkeypatch.setattr(qh, "_NATIVE", False)
        want = sim.observer.lookahead.scores()
        monkeypatch.setattr(qh, "_NATIVE", True)
        got = sim.observer.lookahead.scores()
        assert all(torch.equal(x, y) for x, y in zip(want, got))
    assert calls["transfer_tail"] > 0 and calls["slack_passes"] > 0  # the C loops ran


def test_avx512_keeps_the_numpy_tail_and_the_c_passes(
    fresh: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Where torch's CPU kernels are the AVX-512 ones (8-lane sums, ``exp2d8``), the tail's
    replayed primitives would not be torch's: the tail stays numpy's, the slack passes (IEEE
    doubles and torch's own calls) run in C, and the allocation is the same."""
    require_native_tail()
    want = allocate(False, monkeypatch)
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX512")
    build._LOADED.clear()
    alg1._STATE.clear()
    assert alg1.status().startswith("slack passes on, transfer tail off: torch's CPU kernels")
    assert alg1.kernel() is not None and alg1.tail_kernel() is None
    used = {"tail": 0, "passes": 0}
    real_tail, real_passes = qh._transfer_tail, alg1.slack_passes

    def tail(*args, **kw):  # type: ignore[no-untyped-def]
        used["tail"] += 1
        return real_tail(*args, **kw)

    def passes(*args, **kw):  # type: ignore[no-untyped-def]
        used["passes"] += 1
        return real_passes(*args, **kw)

    monkeypatch.setattr(qh, "_transfer_tail", tail)
    monkeypatch.setattr(alg1, "slack_passes", passes)
    got = allocate(True, monkeypatch)
    assert used["tail"] > 0 and used["passes"] > 0  # numpy's tail, C's passes
    for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps", "feasible"):
        assert torch.equal(getattr(got, field), getattr(want, field)), field
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "DEFAULT")
    build._LOADED.clear()
    alg1._STATE.clear()
    assert alg1.status() == "off: torch's CPU kernels are DEFAULT: no AVX2 here"


# ----------------------------------------------------------------------------------------
# The city's indexed slab query (aeronet.native.city)
# ----------------------------------------------------------------------------------------
def require_native_city() -> None:
    """:func:`require_native` for the city query."""
    from aeronet.native import city

    require_native(city.kernel() is not None, city.status(), "the C city query")


def paper_city() -> object:
    from aeronet.config import load_scenario
    from aeronet.core.simulator import Simulator
    from tests.conftest import ROOT

    return Simulator(load_scenario(ROOT / "scenarios" / "paper.yaml"), num_envs=2).city


def grazing_links(city: object, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(n, 3)`` users and UAVs: random, plus users on walls and corners of the buildings,
    links aimed at corners, UAVs straight above, UAVs low and high."""
    g = np.random.default_rng(seed)
    box = city.bbox_m.double().numpy()  # (P, 4) xmin, ymin, xmax, ymax
    lo, hi = box[:, :2].min(0) - 30, box[:, 2:].max(0) + 30
    w = np.concatenate([g.uniform(lo, hi, (n, 2)), g.choice([0.0, 1.5], (n, 1))], 1)
    q = np.concatenate([g.uniform(lo, hi, (n, 2)), g.choice([15.0, 40.0, 100.0, 150.0], (n, 1))], 1)
    p = g.integers(0, box.shape[0], n)
    corner = np.stack([box[p, 2 * g.integers(0, 2, n)], box[p, 1 + 2 * g.integers(0, 2, n)]], 1)
    q4 = n // 4
    w[:q4, :2] = corner[:q4]  # users on corners
    w[q4 : 2 * q4, 0] = box[p[q4 : 2 * q4], 0]  # users on a west wall
    q[2 * q4 : 3 * q4, :2] = (
        2 * corner[2 * q4 : 3 * q4] - w[2 * q4 : 3 * q4, :2]
    )  # through a corner
    q[3 * q4 : 3 * q4 + 64, :2] = w[3 * q4 : 3 * q4 + 64, :2]  # straight above
    return torch.as_tensor(w, dtype=torch.float32), torch.as_tensor(q, dtype=torch.float32)


def both(fn, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """``fn()`` with torch's query, then with the C loop."""
    from aeronet.native import city

    monkeypatch.setattr(city, "ENABLED", False)
    want = fn()
    monkeypatch.setattr(city, "ENABLED", True)
    return want, fn()


def answered_calls(monkeypatch: pytest.MonkeyPatch, module: object, name: str) -> list[bool]:
    """Wraps ``module.name`` (a C entry point): the list fills with, per call, whether the C
    loop answered (not None)."""
    calls: list[bool] = []
    real = getattr(module, name)

    def spy(*args):  # type: ignore[no-untyped-def]
        out = real(*args)
        calls.append(out is not None)
        return out

    monkeypatch.setattr(module, name, spy)
    return calls


def test_c_city_query_is_torchs_on_links(monkeypatch: pytest.MonkeyPatch) -> None:
    """LoS of links over the paper city, through the candidate index (in and outside its
    grid, low and high UAVs, users on walls and corners, links through corners, UAVs right
    above): the C loop's answers are torch's, each link."""
    require_native_city()
    from aeronet.native import city as native_city

    city = paper_city()
    w, q = grazing_links(city, 20000, seed=1)
    calls = answered_calls(monkeypatch, native_city, "blocked_indexed")
    want, got = both(lambda: city.link_blocked(w[None], q[None]), monkeypatch)
    assert calls == [False, True]  # torch's run asked too, and was refused (ENABLED False)
    assert bool(want.any()) and not bool(want.all())
    assert torch.equal(got, want)
    # the look-ahead's shape: every user to every candidate UAV
    users, uavs = w[:4400].reshape(200, 22, 3), q[:6600].reshape(200, 33, 3)
    want, got = both(lambda: city.links_blocked(users, uavs), monkeypatch)
    assert torch.equal(got, want)


def test_c_pairs_query_is_torchs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every user to every UAV (``links_blocked``, the world's and the look-ahead's shape),
    the links' rows made in C: torch's answers; with a UAV below a user (the general path
    swaps ends) or a non-finite coordinate the C loop refuses, and the answers stay torch's."""
    require_native_city()
    from aeronet.native import city as native_city

    city = paper_city()
    w, q = grazing_links(city, 20000, seed=6)
    users, uavs = w[:4400].reshape(200, 22, 3), q[:6600].reshape(200, 33, 3)
    calls = answered_calls(monkeypatch, native_city, "blocked_pairs")
    want, got = both(lambda: city.links_blocked(users, uavs), monkeypatch)
    assert calls == [False, True]
    assert bool(want.any()) and not bool(want.all())
    assert torch.equal(got, want)
    low = uavs.clone()
    low[7, 3, 2] = 0.5  # below the users at 1.5 m
    nan = users.clone()
    nan[9, 4, 0] = float("nan")
    for u_, q_ in ((users, low), (nan, uavs)):
        calls.clear()
        want, got = both(lambda u_=u_, q_=q_: city.links_blocked(u_, q_), monkeypatch)
        assert calls == [False, False]
        assert torch.equal(got, want)


@pytest.mark.parametrize("min_height_m", [-math.inf, 100.0])
def test_c_city_query_is_torchs_on_segments(
    min_height_m: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Movers' steps (every building blocks) and UAV chords (buildings at least 100 m tall):
    short and long segments from random points, from walls and corners, ending on walls."""
    require_native_city()
    city = paper_city()
    w, q = grazing_links(city, 12000, seed=2)
    a = w[:, :2].clone()
    g = torch.Generator().manual_seed(4)
    step = (torch.rand(a.shape, generator=g) * 2 - 1) * torch.tensor([[2.0], [30.0]]).repeat(
        6000, 1
    )
    b = a + step
    b[:500] = q[:500, :2]  # long ones
    walls = city.bbox_m[torch.arange(500) % city.bbox_m.shape[0], 0]
    b[500:1000, 0] = walls  # ending on a west wall
    want, got = both(lambda: city.segment_blocked(a[None], b[None], min_height_m), monkeypatch)
    assert bool(want.any()) or min_height_m > 0
    assert torch.equal(got, want)


def test_cities_with_other_pieces_keep_torchs_query() -> None:
    """A triangle is a convex piece that is not a rectangle: the C loop has no Cyrus-Beck
    stage, so such a city answers through torch's query (and says so by returning None)."""
    from shapely.geometry import Polygon, box

    from aeronet.city.geometry import CityGeometry
    from aeronet.interfaces import Building
    from aeronet.native import city as native_city

    geo = CityGeometry.from_buildings(
        [Building(box(0, 0, 10, 10), 20.0), Building(Polygon([(30, 0), (40, 0), (35, 9)]), 20.0)]
    )
    ps = geo._pieces(-math.inf)
    at = torch.zeros(3, 8)
    assert native_city.blocked_indexed(ps, geo._link_index(ps), at, at + 1, True) is None


def test_c_city_query_leaves_non_finite_links_to_torch(monkeypatch: pytest.MonkeyPatch) -> None:
    """Links with a NaN or infinite coordinate follow torch's NaN rules (and its index's
    answers for them), which the C loop's finite arithmetic does not: a query with one is
    answered by torch's query, whole."""
    require_native_city()
    city = paper_city()
    w, q = grazing_links(city, 6000, seed=3)
    w[:40, 0] = float("nan")
    w[40:80, 1] = float("inf")
    q[80:120, 2] = float("inf")
    q[120:160, 0] = -float("inf")
    want, got = both(lambda: city.link_blocked(w[None], q[None]), monkeypatch)
    assert torch.equal(got, want)
    a, b = w[:, :2].clone(), q[:, :2].clone()
    want, got = both(lambda: city.segment_blocked(a[None], b[None]), monkeypatch)
    assert torch.equal(got, want)


def test_no_c_city_query_without_avx2(monkeypatch: pytest.MonkeyPatch) -> None:
    """The kernels are built for AVX2: where torch's own kernels are not AVX2 or AVX-512 the
    CPU may lack it, and the city query stays torch's (a cached library is never called)."""
    from aeronet.native import city

    monkeypatch.delenv("AERONET_NATIVE", raising=False)  # (a run with them off asks this too)
    monkeypatch.setattr(city, "_STATE", {})
    monkeypatch.setattr(build, "_LOADED", {})
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "DEFAULT")
    assert city.kernel() is None
    assert city.status() == "off: torch's CPU kernels are DEFAULT: no AVX2 here"
    assert not build._LOADED  # not even loaded
