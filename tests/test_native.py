"""The optional C kernels (:mod:`aeronet.native`): built on first use, checked against torch's
bits before use, and out of the way where they cannot run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import aeronet.allocation.qos_heuristic as qh
from aeronet.allocation.qos_heuristic import QoSHeuristic
from aeronet.interfaces import Budget
from aeronet.native import alg1, build
from tests.test_allocation_tail import problems, require_native_tail


@pytest.fixture
def fresh(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No kernel loaded or checked yet in this process, and an empty native cache."""
    monkeypatch.setattr(build, "_LOADED", {})
    monkeypatch.setattr(build, "REASONS", {})
    monkeypatch.setattr(alg1, "_STATE", {})
    monkeypatch.setenv("AERONET_NATIVE_DIR", str(tmp_path / "native"))
    return tmp_path / "native"


def allocate(native: bool, monkeypatch: pytest.MonkeyPatch) -> object:
    monkeypatch.setattr(qh, "_NATIVE_TAIL", native)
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
