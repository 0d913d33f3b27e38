"""The example plugin's own tests: the AeroNet contract, then what makes it max-min fair."""

from __future__ import annotations

import pytest
import torch
from aeronet_maxmin_allocator.allocator import MaxMinAllocator

from aeronet.interfaces import Budget
from aeronet.testing import check_allocator

BUDGET = Budget(bandwidth_hz=20e6, power_w=2.0, rate_min_bps=1e6, fronthaul_bps=500e6)


def test_contract():
    check_allocator(MaxMinAllocator)  # the checks every AeroNet allocator must pass


def test_equal_rates_and_full_power():
    gain = torch.tensor([[1e9, 1e10, 1e11, 1e12]], dtype=torch.float64)
    active = torch.ones_like(gain, dtype=torch.bool)
    out = MaxMinAllocator(MaxMinAllocator.Params()).allocate(gain, active, BUDGET)
    assert torch.allclose(out.rate_bps, out.rate_bps[:, :1].expand(-1, 4), rtol=1e-9)
    assert float(out.power_w.sum()) == pytest.approx(2.0)
    assert bool(out.feasible.all())


def test_fronthaul_caps_the_common_rate():
    gain = torch.full((1, 8), 1e16, dtype=torch.float64)  # uncapped: 8 x 75 Mbit/s > 500
    out = MaxMinAllocator(MaxMinAllocator.Params()).allocate(gain, gain > 0, BUDGET)
    assert float(out.rate_bps.sum()) == pytest.approx(500e6, rel=1e-9)
    assert float(out.power_w.sum()) < 2.0  # only the power the capped rate needs


def test_registered_by_entry_point():
    from aeronet.registry import registry

    if "max_min" not in registry("allocator"):
        pytest.skip("not installed: pip install -e examples/custom_allocator_plugin")
    assert registry("allocator").get("max_min") is MaxMinAllocator
