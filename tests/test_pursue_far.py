"""The look-ahead beyond one slot: ``observation.lookahead.pursue_far`` and ``greedy_far``."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from aeronet.config import load_scenario
from aeronet.core.kinematics import clip_to_disc
from aeronet.core.lookahead import Lookahead, candidate_offsets
from aeronet.core.simulator import Simulator
from aeronet.planners.base import make_planner
from tests.conftest import fly

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
FAR = [
    "observation.lookahead.enabled=true",
    "observation.lookahead.allocator=null",
    "observation.lookahead.best_move=true",
    "observation.lookahead.step_fractions=[0.5,1.0,2.0,4.0]",
    "observation.lookahead.pursue_far=true",
    "action.mode=residual",
]


class _FakeSim:
    step_max_m = 16.0


def _lookahead(fractions: tuple[float, ...]) -> Lookahead:
    offsets = candidate_offsets(4, fractions, 16.0, torch.float64, torch.device("cpu"))
    return Lookahead(_FakeSim(), offsets)


def test_a_far_best_is_pursued_at_full_speed_and_a_blocked_one_is_not():
    """Candidates: hover, 4 headings at 16 m, 4 at 64 m. The best score is the 64 m candidate
    at +y: pursued, the move is one full step toward it. Blocked, the best open candidate wins
    (here the 16 m one at -x). Without ``pursue_far`` only the 16 m ring counts."""
    la = _lookahead((1.0, 4.0))
    score = torch.zeros(1, 1, 9, dtype=torch.float64)
    score[0, 0, 6] = 5.0  # 64 m at +y (index 1 + 4 + 1)
    score[0, 0, 3] = 2.0  # 16 m at -x
    score[0, 0, 1] = 1.0  # 16 m at +x
    open_ = torch.zeros(1, 1, 9, dtype=torch.bool)
    far = la.best_move(score, open_, pursue_far=True)
    torch.testing.assert_close(far, torch.tensor([[[0.0, 1.0]]], dtype=torch.float64))
    near = la.best_move(score, open_, pursue_far=False)
    torch.testing.assert_close(near, torch.tensor([[[-1.0, 0.0]]], dtype=torch.float64))
    blocked = open_.clone()
    blocked[0, 0, 6] = True
    torch.testing.assert_close(la.best_move(score, blocked, pursue_far=True), near)
    every = torch.ones_like(open_)
    hover = la.best_move(score, every, pursue_far=True)
    assert hover.abs().max().item() == 0.0


def test_pursue_far_changes_nothing_for_a_map_within_one_step():
    la = _lookahead((0.5, 1.0))
    gen = torch.Generator().manual_seed(3)
    score = torch.randn(5, 2, 9, generator=gen, dtype=torch.float64)
    blocked = torch.rand(5, 2, 9, generator=gen) < 0.3
    torch.testing.assert_close(
        la.best_move(score, blocked, pursue_far=True), la.best_move(score, blocked)
    )


def test_best_move_feature_is_greedy_fars_clipped_move(paper_yaml):
    sim = Simulator(load_scenario(paper_yaml, ["world.horizon_slots=6", *FAR]), num_envs=4)
    planner = make_planner("greedy_far", sim)
    far_chosen = 0
    for _ in range(4):
        best = sim.observations()[..., -2:]
        act = planner.act()
        far_chosen += int((act.norm(dim=-1) > sim.step_max_m * 1.01).sum())
        torch.testing.assert_close(best * sim.step_max_m, clip_to_disc(act, sim.step_max_m))
        sim.step(act)
    assert far_chosen > 0  # the far rings really decide on these seeds


def test_zero_residual_on_the_far_map_flies_greedy_far(paper_yaml, zero_policy):
    """One UAV: a residual policy that outputs zero is ``greedy_far`` slot for slot, and it
    is not ``greedy`` (three UAVs: ``test_lookahead.py``, on multi_uav.yaml as shipped)."""
    sc = load_scenario(paper_yaml, ["world.horizon_slots=6", *FAR])
    trace = {p: fly(sc, p, 3, 5) for p in ("greedy_far", "greedy")}
    trace["ppo"] = fly(sc, "ppo", 3, 5, policy_path=str(zero_policy))
    torch.testing.assert_close(trace["ppo"], trace["greedy_far"])
    assert float((trace["greedy_far"] - trace["greedy"]).abs().max()) > 1.0


@pytest.mark.parametrize("allocator", [None, "equal", "dual_ascent"])
def test_multi_uav_scores_reuse_the_still_cells_exactly(allocator, monkeypatch):
    """The look-ahead allocates only the cells whose links or users change in a candidate
    world; the scores are bit for bit those of allocating every cell of every world."""
    from aeronet.core import simulator as simulator_module
    from aeronet.registry import get_plugin

    sim = Simulator.from_scenario(
        SCENARIOS / "multi_uav.yaml", 3, ["world.horizon_slots=6", "channel.csi=mean"]
    )
    gen = torch.Generator().manual_seed(5)
    for _ in range(3):  # spread the UAVs so that candidate moves hand users over
        sim.step((torch.rand(3, 3, 2, generator=gen) - 0.5) * 2 * sim.step_max_m)
    alloc = None if allocator is None else get_plugin("allocator", allocator)()
    offsets = candidate_offsets(8, (0.5, 1.0, 4.0), sim.step_max_m, sim.dtype, sim.device)
    la = Lookahead(sim, offsets, allocator=alloc)
    calls = []
    real = simulator_module._allocate_changed_cells

    def spy(allocate, gain, served, budget, previous, changed, repeats):
        fresh = changed | (served != previous.served.repeat_interleave(repeats, 0)).any(-1)
        calls.append((int(fresh.sum()), int(changed.sum()), fresh.numel()))
        return real(allocate, gain, served, budget, previous, changed, repeats)

    monkeypatch.setattr(simulator_module, "_allocate_changed_cells", spy)
    fast = la.scores()
    ((fresh, moving, cells),) = calls
    assert moving < fresh < cells  # some hand-overs, and most cells reused
    serve = simulator_module.Simulator.serve
    monkeypatch.setattr(
        simulator_module.Simulator,
        "serve",
        lambda self, *a, reuse=None, **k: serve(self, *a, **k),
    )
    full = la.scores()
    torch.testing.assert_close(fast[0], full[0], rtol=0, atol=0)
    assert bool((fast[1] == full[1]).all())
