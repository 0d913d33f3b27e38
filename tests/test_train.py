"""PPO through rsl-rl: a tiny run, checkpoints, resume, export, and learning that helps."""

from __future__ import annotations

import pytest
import torch

from aeronet.config import load_scenario
from aeronet.experiments.evaluate import rollout, summarize
from aeronet.train import load_policy, rsl_rl_config, train_policy

TINY = [
    "world.horizon_slots=10",
    "train.num_envs=8",
    "train.num_steps_per_env=8",
    "train.save_interval=1",
    "train.hidden_dims=[32, 32]",
]


def test_rsl_rl_config_is_fresh_each_time(paper_yaml):
    s = load_scenario(paper_yaml)
    a, b = rsl_rl_config(s.train), rsl_rl_config(s.train)
    assert a == b and a is not b and a["actor"] is not b["actor"]
    assert a["actor"]["class_name"] == "MLPModel" and a["algorithm"]["class_name"] == "PPO"


def test_two_iterations_checkpoint_export_and_resume(paper_yaml, tmp_path):
    s = load_scenario(paper_yaml, TINY)
    res = train_policy(s, tmp_path, iterations=2)
    assert res.checkpoint.is_file() and res.policy.is_file()
    assert (tmp_path / "training_curve.csv").is_file() and len(res.curve) == 2
    policy = load_policy(res.policy)
    out = policy(torch.zeros(3, 2 + 2 * 22))
    assert out.shape == (3, 2) and torch.isfinite(out).all()
    # Resume: a longer budget continues from iteration 2, it does not start again.
    res2 = train_policy(s, tmp_path, iterations=3)
    assert [row["iteration"] for row in res2.curve] == [1, 2, 3]
    ckpt = torch.load(res2.checkpoint, weights_only=False)
    assert ckpt["infos"]["iteration"] == 3


def test_trained_policy_flies_as_a_planner(paper_yaml, tmp_path):
    s = load_scenario(paper_yaml, TINY)
    res = train_policy(s, tmp_path, iterations=1)
    ro = rollout(s, "ppo", seeds=[5, 6], planner_params={"policy_path": str(res.policy)})
    assert ro.arrays["uav_xy"].shape == (2, 10, 1, 2)
    assert summarize(ro)["episodes"] == 2


@pytest.mark.slow
def test_short_training_beats_the_untrained_policy(paper_yaml, tmp_path):
    # A small world where position matters a lot: the UAV starts at a random spot, so a policy
    # that learned to fly toward the users gains; the untrained one hovers where it starts.
    s = load_scenario(
        paper_yaml,
        [
            "world.horizon_slots=20",
            "users.num_users=6",
            "users.num_groups=1",
            "users.group_size=3",
            "uav.init=random",
            "uav.altitude_m=60",
            "allocation.allocator.name=equal",
            "train.num_envs=64",
            "train.num_steps_per_env=20",
            "train.hidden_dims=[64, 64]",
            "train.save_interval=100",
        ],
    )
    untrained = train_policy(s, tmp_path / "untrained", iterations=0)
    trained = train_policy(s, tmp_path / "trained", iterations=25)
    seeds = range(500, 532)

    def reward(policy):
        ro = rollout(s, "ppo", seeds, planner_params={"policy_path": str(policy)})
        return summarize(ro)["mean_reward"]

    before, after = reward(untrained.policy), reward(trained.policy)
    assert after > before + 0.05 * abs(before), (before, after)
