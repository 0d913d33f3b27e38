"""One seed flies the same episode alone or in a batch, bit for bit, for every planner kind.

The simulator's draws are counter-based, so a world does not depend on its neighbours; what
could is a planner's arithmetic. A float32 matmul of 1-3 rows takes another BLAS kernel than
one of 4 or more on this CPU (it rounds differently, ~1e-7), so ``ppo`` runs its policy on
fixed-size blocks (``block_rows``). The policies here are random MLPs the shape of the
trained ones, flown in ``displacement`` mode without a dead zone, so an ulp in an action moves
the UAV by an ulp and the comparison sees it.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from aeronet.config import load_scenario
from aeronet.experiments.evaluate import rollout
from aeronet.planners.ppo import PPOPlanner

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["world.horizon_slots=6"]
DISPLACEMENT = {"mode": "displacement", "deadzone": 0.0}
SEEDS = [31, 32, 33, 34, 35]


class _Mlp(torch.nn.Module):
    """A stand-in for rsl-rl's exported MLPModel: normaliser, 3 layers of ELU, mean action."""

    def __init__(self, obs_dim: int) -> None:
        super().__init__()
        self.mean = torch.nn.Parameter(torch.rand(obs_dim) * 0.5, requires_grad=False)
        self.std = torch.nn.Parameter(torch.rand(obs_dim) + 0.5, requires_grad=False)
        self.mlp = torch.nn.Sequential(
            torch.nn.Linear(obs_dim, 256),
            torch.nn.ELU(),
            torch.nn.Linear(256, 256),
            torch.nn.ELU(),
            torch.nn.Linear(256, 2),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp((x - self.mean) / (self.std + 1e-2))


def _policy(tmp_path: Path, obs_dim: int) -> Path:
    torch.manual_seed(3)
    path = tmp_path / "mlp.pt"
    with warnings.catch_warnings():  # TorchScript is deprecated, but it is what ppo loads
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(_Mlp(obs_dim)).save(str(path))
    return path


def _obs_dim(scenario) -> int:
    from aeronet.core.simulator import Simulator

    return Simulator(scenario, num_envs=1).obs_dim


def _alone_and_batched(scenario, planner: str, **params) -> tuple[dict, dict]:
    batched = rollout(scenario, planner, SEEDS, planner_params=params).arrays
    alone = [rollout(scenario, planner, [s], planner_params=params).arrays for s in SEEDS]
    return batched, {k: np.concatenate([a[k] for a in alone]) for k in batched}


def _assert_same(batched: dict, alone: dict) -> None:
    for k in batched:
        assert np.array_equal(batched[k], alone[k]), f"{k} differs between batch and alone"


@pytest.mark.parametrize("planner", ["greedy", "centroid", "random", "kmeans_hover"])
def test_a_seed_flies_the_same_alone_and_in_a_batch(paper_yaml, planner):
    _assert_same(*_alone_and_batched(load_scenario(paper_yaml, SHORT), planner))


@pytest.mark.parametrize("extra", [[], ["channel.csi=instantaneous"]])
def test_ppo_flies_the_same_alone_and_in_a_batch(paper_yaml, tmp_path, extra):
    s = load_scenario(paper_yaml, SHORT + extra)
    path = str(_policy(tmp_path, _obs_dim(s)))
    _assert_same(*_alone_and_batched(s, "ppo", policy_path=path, action=DISPLACEMENT))


def test_ppo_blocks_pad_without_changing_a_row(paper_yaml, tmp_path):
    """The blocked forward gives each row the action it gets in any other number of rows (1
    row, a part block, whole blocks, several), for any block size: every call has the block's
    shape, and the padding only fills the last block."""
    s = load_scenario(paper_yaml, SHORT)
    d = _obs_dim(s)
    policy = torch.jit.load(str(_policy(tmp_path, d)))
    x = torch.rand(150, d, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        for block in (1, 8, 64):
            planner = PPOPlanner.__new__(PPOPlanner)
            planner.policy, planner.block_rows = policy, block
            ref = planner._forward(x)
            assert ref.shape == (150, 2)
            for rows in (1, 2, 3, 5, 64, 65, 149):
                assert torch.equal(planner._forward(x[:rows]), ref[:rows]), (rows, block)


def test_unblocked_ppo_would_depend_on_the_batch_here(paper_yaml, tmp_path):
    """Why the blocks exist: with ``block_rows: null`` one call takes the whole batch, and a
    seed alone is then flown by the 1-row kernel. Skipped where the BLAS rounds both alike."""
    s = load_scenario(paper_yaml, SHORT)
    path = _policy(tmp_path, _obs_dim(s))
    policy = torch.jit.load(str(path))
    x = torch.rand(5, _obs_dim(s), generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        if torch.equal(policy(x[:1]), policy(x)[:1]):
            pytest.skip("this BLAS rounds a 1-row matmul like a batched one")
    batched, alone = _alone_and_batched(
        s, "ppo", policy_path=str(path), action=DISPLACEMENT, block_rows=None
    )
    assert not np.array_equal(batched["uav_xy"], alone["uav_xy"])
