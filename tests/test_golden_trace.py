"""Behaviour is preserved: short seeded runs match traces recorded before a refactor.

The recordings live in ``tests/golden/*.npz`` (made by ``tests/golden/record.py``). A change
that is meant to change the numbers re-records them in the same commit and says why; any other
change must leave them equal (exactly for positions, memberships and flags; within float
tolerance for gains, allocations and rewards, where the order of float operations may change).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent / "golden"
_spec = importlib.util.spec_from_file_location("golden_record", HERE / "record.py")
assert _spec is not None and _spec.loader is not None
record = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(record)

# Fields compared exactly (discrete, or positions that only add/compare floats).
EXACT = {"los", "serving_uav", "user_group", "terminated", "truncated", "feasible", "outage"}


@pytest.mark.parametrize("name", sorted(record.CASES))
def test_trace_matches_recording(name: str) -> None:
    scenario, overrides, num_envs, slots = record.CASES[name]
    want = np.load(HERE / f"{name}.npz")
    got = record.run_case(scenario, overrides, num_envs, slots, record.CASE_FIELDS.get(name, ()))
    assert sorted(got) == sorted(want.files)
    for field in want.files:
        a, b = got[field], want[field]
        assert a.shape == b.shape, field
        if field in EXACT:
            np.testing.assert_array_equal(a, b, err_msg=field)
        else:
            scale = float(np.abs(b).max()) if b.size else 1.0
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6 * scale, err_msg=field)
