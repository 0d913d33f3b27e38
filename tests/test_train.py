"""PPO through rsl-rl: a tiny run, checkpoints, resume, export, and learning that helps."""

from __future__ import annotations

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
