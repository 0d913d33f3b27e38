"""Every allocator on odd and random inputs: the P2 constraints always hold, outputs are finite.

Hypothesis runs derandomised (the same examples every run). Inputs mix zero, tiny (1e-3) and
huge (1e15) gains with the usual 1e5-1e12 Hz/W, inactive users, K from 1 to 200, fronthaul
capacities below ``K R_min`` and float32 inputs.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from aeronet.allocation.common import check_allocation
from aeronet.allocation.dual_ascent import DualAscent
from aeronet.allocation.equal import EqualAllocator
from aeronet.allocation.exact import ExactAllocator
from aeronet.allocation.proportional_fair import ProportionalFair
from aeronet.allocation.qos_heuristic import QoSHeuristic
from aeronet.interfaces import Allocation, Budget

ALLOCATORS = {
    "qos_heuristic": QoSHeuristic(),
    "dual_ascent": DualAscent(DualAscent.Params(iterations=60)),
    "exact": ExactAllocator(),
    "equal": EqualAllocator(),
    "proportional_fair": ProportionalFair(),
}
B_HZ, P_W, RMIN = 20e6, 2.0, 1e6


def make_gains(seed: int, n: int, k: int, zeros: float, extreme: float, inactive: float):
    """Random ``(gain, active)``: log-uniform 1e5-1e12 Hz/W, some 0, 1e-3 or 1e15, some inactive."""
    rng = np.random.default_rng(seed)
    a = 10.0 ** rng.uniform(5.0, 12.0, (n, k))
    odd = rng.random((n, k))
    a = np.where(odd < extreme, rng.choice([1e-3, 1e15], (n, k)), a)
    a = np.where(rng.random((n, k)) < zeros, 0.0, a)
    active = rng.random((n, k)) >= inactive
    return torch.from_numpy(a), torch.from_numpy(active)


def assert_valid(out: Allocation, gain: torch.Tensor, active: torch.Tensor, budget: Budget) -> None:
    assert out.bandwidth_hz.dtype == gain.dtype and out.rate_bps.device == gain.device
    assert out.feasible.dtype == torch.bool
    tol = 1e-9 if gain.dtype == torch.float64 else 2e-5
    assert check_allocation(out, gain, active, budget, tol=tol) == {}
    # Rows without an active user are feasible with all zeros.
    empty = ~active.any(1)
    assert bool(out.feasible[empty].all())
    assert float(out.bandwidth_hz[empty].abs().sum()) == 0.0


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
@settings(max_examples=60, derandomize=True, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 5),
    k=st.integers(1, 9),
    zeros=st.sampled_from([0.0, 0.2]),
    extreme=st.sampled_from([0.0, 0.2]),
    inactive=st.sampled_from([0.0, 0.3, 1.0]),
    cf=st.sampled_from([500e6, 200e6, 5e6, 0.5e6]),
    float32=st.booleans(),
)
def test_constraints_hold(name, seed, n, k, zeros, extreme, inactive, cf, float32) -> None:
    gain, active = make_gains(seed, n, k, zeros, extreme, inactive)
    if float32:
        gain = gain.float()
    budget = Budget(B_HZ, P_W, RMIN, cf)
    assert_valid(ALLOCATORS[name].allocate(gain, active, budget), gain, active, budget)


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
@pytest.mark.parametrize(
    "case", ["zero_gains", "one_user", "many_users", "tiny_fronthaul", "huge", "tiny"]
)
def test_edge_cases(name: str, case: str) -> None:
    k, cf = {"one_user": 1, "many_users": 200}.get(case, 6), 500e6
    gain = 10.0 ** torch.linspace(6.0, 11.0, k, dtype=torch.float64).repeat(3, 1)
    if case == "zero_gains":
        gain[0] = 0.0
        gain[1, ::2] = 0.0
    elif case == "huge":
        gain = gain * 1e5  # up to 1e16 Hz/W
    elif case == "tiny":
        gain = gain * 1e-9  # down to 1e-3 Hz/W
    elif case == "tiny_fronthaul":
        cf = 0.5 * k * RMIN
    active = torch.ones_like(gain, dtype=torch.bool)
    active[2, 0] = False
    budget = Budget(B_HZ, P_W, RMIN, cf)
    out = ALLOCATORS[name].allocate(gain, active, budget)
    assert_valid(out, gain, active, budget)
    if case in ("zero_gains", "tiny", "tiny_fronthaul"):
        assert not bool(out.feasible[0])


def test_exact_is_an_upper_bound() -> None:
    """Where an allocator meets every QoS without slack, its sum rate is at most the optimum."""
    gain, active = make_gains(5, 64, 12, 0.0, 0.0, 0.1)
    budget = Budget(B_HZ, P_W, RMIN, 200e6)
    best = ALLOCATORS["exact"].allocate(gain, active, budget).rate_bps.sum(1)
    for name, alloc in ALLOCATORS.items():
        out = alloc.allocate(gain, active, budget)
        met = ((out.rate_bps >= RMIN * (1 - 1e-12)) | ~active).all(1)
        assert bool((out.rate_bps.sum(1)[met] <= best[met] * (1 + 1e-9)).all()), name


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
def test_empty_and_qos_free_inputs(name: str) -> None:
    alloc = ALLOCATORS[name]
    for n, k in ((0, 22), (3, 0), (0, 0)):
        gain = torch.full((n, k), 1e9, dtype=torch.float64)
        out = alloc.allocate(
            gain, torch.ones(n, k, dtype=torch.bool), Budget(B_HZ, P_W, RMIN, 500e6)
        )
        assert tuple(out.rate_bps.shape) == (n, k) and bool(out.feasible.all())
    gain, active = make_gains(9, 4, 6, 0.2, 0.0, 0.2)
    budget = Budget(B_HZ, P_W, 0.0, 200e6)  # no QoS at all: every row is feasible
    out = alloc.allocate(gain, active, budget)
    assert_valid(out, gain, active, budget)
    assert bool(out.feasible.all())
