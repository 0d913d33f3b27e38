"""Joint rollouts and joint cells: several planners in one simulator give each the numbers it
gives alone, bit for bit, and score one look-ahead map per slot for all of them.

The ``ppo`` policy is a random MLP the shape of the trained ones (``test_batch_invariance``)
flown in the scenario's residual mode, whose base is the observation's look-ahead decision:
a wrong column of a shared map changes its moves, and ``greedy`` reads a subset of the same
map in another order.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from aeronet.config import PluginSpec, load_scenario
from aeronet.core import lookahead as la
from aeronet.experiments.evaluate import rollout, rollout_joint
from aeronet.experiments.executor import (
    Cell,
    Executor,
    LocalExecutor,
    joint_groups,
)
from tests.test_batch_invariance import _obs_dim, _policy

SHORT = ["world.horizon_slots=5"]
SEEDS = [41, 42, 43]


@pytest.fixture
def scenario(paper_yaml):
    return load_scenario(paper_yaml, SHORT)


@pytest.fixture
def ppo_params(scenario, tmp_path):
    return {"policy_path": str(_policy(tmp_path, _obs_dim(scenario)))}


def _planners(ppo_params):
    return [
        (PluginSpec(name="ppo"), ppo_params),
        (PluginSpec(name="greedy"), None),
        (PluginSpec(name="greedy_far"), None),
        (PluginSpec(name="random"), None),
        (PluginSpec(name="kmeans_hover"), None),
        (PluginSpec(name="centroid"), None),
    ]


def test_every_planner_of_a_joint_rollout_flies_as_alone(scenario, ppo_params):
    planners = _planners(ppo_params)
    joint = rollout_joint(scenario, planners, SEEDS)
    assert [ro.planner for ro in joint] == [spec.name for spec, _ in planners]
    for (spec, params), ro in zip(planners, joint, strict=True):
        alone = rollout(scenario, spec, SEEDS, planner_params=params)
        assert ro.seeds == alone.seeds and ro.scalars.keys() == alone.scalars.keys()
        for k, v in alone.arrays.items():
            assert np.array_equal(ro.arrays[k], v), f"{spec.name}: {k} differs from alone"


@pytest.fixture
def scored(monkeypatch) -> list[int]:
    """The candidate count of every map scored (not read from a memo) while the test runs."""
    counts: list[int] = []
    original = la.Lookahead._score

    def counting(self):
        counts.append(self.num_candidates)
        return original(self)

    monkeypatch.setattr(la.Lookahead, "_score", counting)
    return counts


def test_a_joint_rollout_scores_one_map_per_slot(scenario, ppo_params, scored):
    planners = _planners(ppo_params)[:3]  # ppo's observation (33), greedy (17), greedy_far (33)
    rollout_joint(scenario, planners, SEEDS)
    assert scored == [33] * scenario.world.horizon_slots
    scored.clear()
    rollout_joint(scenario, planners[1:2] + planners[:1], SEEDS)  # greedy first: no superset
    assert scored == [17, 33] * scenario.world.horizon_slots


def test_a_statistical_los_shares_only_identical_maps(paper_yaml, ppo_params, scored):
    """A statistical LoS draw depends on the candidate's place in its map: greedy's subset
    is scored on its own there, and the joint rollout still gives the rows of alone."""
    scenario = load_scenario(paper_yaml, [*SHORT, "channel.los.name=itu_p1410"])
    planners = _planners(ppo_params)[:3]
    joint = rollout_joint(scenario, planners, SEEDS)
    assert scored == [33, 17] * scenario.world.horizon_slots  # greedy_far reads ppo's map
    for (spec, params), ro in zip(planners, joint, strict=True):
        alone = rollout(scenario, spec, SEEDS, planner_params=params)
        for k, v in alone.arrays.items():
            assert np.array_equal(ro.arrays[k], v), f"{spec.name}: {k} differs from alone"


def test_the_memo_reads_a_subset_in_its_own_order():
    import torch

    memo = la.LookaheadMemo(subsets=True)
    offsets = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [2.0, 0.0]])
    score = torch.arange(8.0).reshape(2, 1, 4)
    blocked = torch.tensor([True, False, False, True]).expand(2, 1, 4)
    alloc = object()
    memo.put(offsets, alloc, score, blocked)
    got = memo.get(torch.tensor([[2.0, 0.0], [0.0, 0.0]]), alloc)
    assert got is not None
    assert torch.equal(got[0], score[..., [3, 0]]) and torch.equal(got[1], blocked[..., [3, 0]])
    assert memo.get(torch.tensor([[0.5, 0.0]]), alloc) is None  # not a stored candidate
    assert memo.get(offsets, None) is None  # another allocator's map
    memo.clear()
    assert memo.get(offsets, alloc) is None
    exact = la.LookaheadMemo()  # subsets off: only the same candidates in the same order
    exact.put(offsets, alloc, score, blocked)
    assert exact.get(torch.tensor([[2.0, 0.0], [0.0, 0.0]]), alloc) is None
    assert exact.get(offsets.clone(), alloc)[0] is score


def _cells(scenario, ppo_params, seeds=(41, 42), per_seed=False):
    planners = [("ppo", ppo_params), ("greedy", {}), ("centroid", {})]
    return [
        Cell(
            study="joint",
            key={"planner": name},
            scenario=scenario.to_dict(),
            planner={"name": name, "params": {}},
            seeds=tuple(seeds),
            planner_params=params,
            per_seed=per_seed,
        )
        for name, params in planners
    ]


class _OwnRun(Cell):
    """A cell subclass with its own ``run`` (as a test's killer cell): never joined."""


def test_cells_join_by_study_scenario_seeds_and_size(scenario, ppo_params):
    cells = _cells(scenario, ppo_params)
    other_seeds = _cells(scenario, ppo_params, seeds=(7, 8))
    assert joint_groups(cells + other_seeds) == [cells, other_seeds]
    assert joint_groups(cells, max_envs=4) == [cells[:2], cells[2:]]  # 2 seeds each
    assert joint_groups(cells, max_envs=0) == [[c] for c in cells]
    fields = {f: getattr(cells[0], f) for f in ("study", "scenario", "planner", "seeds")}
    own = _OwnRun(**fields, key={"own": True})
    assert joint_groups([cells[0], own, cells[1]]) == [[cells[0], cells[1]], [own]]


@pytest.mark.parametrize("per_seed", [False, True])
def test_joint_cells_give_the_rows_of_cells_alone(scenario, ppo_params, per_seed):
    cells = _cells(scenario, ppo_params, per_seed=per_seed)
    alone = Executor()
    alone.joint_envs = 0
    assert Executor().map(cells) == alone.map(cells)


def test_joint_cells_on_the_pool_give_the_serial_rows(scenario, ppo_params):
    cells = _cells(scenario, ppo_params) + _cells(scenario, ppo_params, seeds=(7,))
    serial = Executor()
    serial.joint_envs = 0
    assert LocalExecutor(workers=2).map(cells) == serial.map(cells)


def test_a_failing_cell_of_a_group_is_named_alone(scenario, ppo_params, tmp_path):
    from aeronet.experiments.executor import CellError, ResultStore

    cells = _cells(scenario, ppo_params)
    bad = Cell(**{**cells[1].__dict__, "key": {"bad": True}, "planner": {"name": "nope"}})
    store = ResultStore(tmp_path / "s.jsonl")
    with pytest.raises(CellError, match=re.escape("1 of 4 cells failed; first: key {'bad': True}")):
        Executor().map([*cells[:1], bad, *cells[1:]], store=store)
    assert sorted(store.load()) == sorted(c.cell_id for c in cells)
