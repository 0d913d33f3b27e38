"""The policy cache key: a stale policy is never reused, an identical problem always is.

The key must ignore what does not change the learned policy (name, description, evaluation,
studies, the checkpoint cadence) and change with everything that does: the world, the city,
the users, the UAV, the channel, the allocation, the reward, the observation, the training
hyper-parameters and budget, and the policy a fine-tune starts from.
"""

from __future__ import annotations

import pytest

from aeronet.config import load_scenario, with_overrides
from aeronet.experiments.policy_cache import PolicyCache, training_key
from tests.conftest import ROOT


@pytest.fixture(scope="module")
def paper():
    return load_scenario(ROOT / "scenarios" / "paper.yaml")


IGNORED = [
    "name=another",
    "description=a different text",
    "evaluation.num_seeds=7",
    "evaluation.seed_start=555",
    "evaluation.num_envs=3",
    "studies={}",
    "studies.fig7.params.num_seeds=2",
    "train.save_interval=3",
]

CHANGES = [
    "world.area_m=[400.0, 400.0]",
    "world.horizon_slots=60",
    "world.dt_s=0.5",
    "city.params.seed=8",
    "city={name: explicit}",
    "users.num_users=30",
    "users.mobility.params.speed_max_mps=3.0",
    "uav.altitude_m=150.0",
    "uav.speed_max_mps=10.0",
    "channel.los={name: al_hourani}",
    "channel.csi=instantaneous",
    "allocation.rate_min_bps=2.0e6",
    "allocation.fronthaul_bps=200.0e6",
    "allocation.allocator={name: exact}",
    "reward.params.qos_weight=2.0",
    "reward.params.scale=1.0",
    "observation.frame=relative",
    "train.learning_rate=3.0e-4",
    "train.hidden_dims=[64, 64]",
    "train.num_envs=64",
    "train.seed=1",
    "train.iterations=10",
    "seed=3",
]


@pytest.mark.parametrize("override", IGNORED)
def test_key_ignores_evaluation_study_and_naming_settings(paper, override) -> None:
    assert training_key(with_overrides(paper, [override])) == training_key(paper)


@pytest.mark.parametrize("override", CHANGES)
def test_key_changes_with_world_channel_and_training_settings(paper, override) -> None:
    assert training_key(with_overrides(paper, [override])) != training_key(paper)


def test_key_changes_with_the_budget_and_the_parent_policy(paper, tmp_path) -> None:
    base = training_key(paper)
    assert training_key(paper, iterations=paper.train.iterations) == base
    assert training_key(paper, iterations=8) != base
    assert training_key(paper, iterations=8) != training_key(paper, iterations=9)
    a = training_key(paper, 8, tmp_path / "parentA" / "checkpoint.pt")
    b = training_key(paper, 8, tmp_path / "parentB" / "checkpoint.pt")
    assert len({a, b, training_key(paper, 8)}) == 3


def test_all_distinct_problems_get_distinct_folders(paper, tmp_path) -> None:
    cache = PolicyCache(tmp_path)
    folders = {cache.folder(with_overrides(paper, [o])) for o in CHANGES}
    assert len(folders) == len(CHANGES)
    assert cache.folder(paper) not in folders
    every_ignored = [o for o in IGNORED if o != "studies={}"]  # (it would drop fig7)
    assert cache.folder(with_overrides(paper, every_ignored)) == cache.folder(paper)
    assert cache.folder(paper).parent == tmp_path / "policies"
