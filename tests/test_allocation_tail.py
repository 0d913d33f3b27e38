"""Algorithm 1's bandwidth loop hands its long tail to numpy (CPU): bit for bit the same."""

from __future__ import annotations

import pytest
import torch

import aeronet.allocation.qos_heuristic as qh
from aeronet.allocation.qos_heuristic import QoSHeuristic
from aeronet.interfaces import Budget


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
    return a, act


@pytest.mark.parametrize("k", [22, 5])
@pytest.mark.parametrize("fronthaul_bps", [500e6, 12e6])
def test_numpy_tail_is_the_torch_loop_bit_for_bit(
    k: int, fronthaul_bps: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    a, act = problems(600, k, seed=k)
    budget = Budget(20e6, 2.0, 1e6, fronthaul_bps)
    calls: list[int] = []
    tail = qh._transfer_tail

    def spy(br: torch.Tensor, *rest: object) -> torch.Tensor:
        calls.append(int(rest[-1]))  # the iterations left to it
        return tail(br, *rest)

    monkeypatch.setattr(qh, "_transfer_tail", spy)
    outs = []
    for rows in (0, 64, 10**9):  # torch only; the tail from 64 rows; the tail at once
        monkeypatch.setattr(qh, "_NUMPY_TAIL_ROWS", rows)
        calls.clear()
        outs.append(QoSHeuristic().allocate(a, act, budget))
        if rows == 0:
            assert not calls
        elif rows == 10**9 and k == 22:  # 22 users: some rows run long (k = 5: all fit soon)
            assert max(calls) >= 150  # the tail runs (nearly) all of I_max, it skips nothing
    if k == 22:  # both kinds of rows are there
        assert not bool(outs[0].feasible.all()) and bool(outs[0].feasible.any())
    for out in outs[1:]:
        for field in ("bandwidth_hz", "power_w", "slack_bps", "rate_bps", "feasible"):
            assert torch.equal(getattr(out, field), getattr(outs[0], field)), field
