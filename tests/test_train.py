"""PPO through rsl-rl: a tiny run, checkpoints, resume, export, and learning that helps."""

from __future__ import annotations

import pytest
import torch

from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator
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
    out = policy(torch.zeros(3, Simulator(s).obs_dim))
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
def test_short_training_beats_hover_by_half_the_greedy_gap(paper_yaml, tmp_path):
    """The learned planner learns: on a short paper-world episode at mean CSI, a small PPO
    budget flies at least half of the way from the hover baseline to greedy (paired seeds).

    Beating the untrained policy is not enough: a near-random policy moves too, and hover is
    the baseline that eq. (13)-only PPO could not leave (docs/learning.md)."""
    s = load_scenario(
        paper_yaml,
        [
            "world.horizon_slots=30",
            "channel.csi=mean",
            "train.num_envs=128",
            "train.num_steps_per_env=24",
            "train.save_interval=100",
            # PPO must find the moves itself: paper.yaml's residual action starts the policy
            # at the look-ahead's decision (greedy), which would make this test no test.
            "action.mode=displacement",
            "action.deadzone=0.0",
            "train.zero_init_actions=false",
            "train.init_noise_std=0.6",
            "observation.lookahead.allocator=equal",
        ],
    )
    assert s.observation.lookahead.enabled  # the look-ahead map as observation
    # Measured: share 0.94 after 40 iterations (0.64 with 60 x 64 envs), about 35 s here.
    trained = train_policy(s, tmp_path / "trained", iterations=40, tensorboard=False)
    seeds = list(range(500, 524))

    def reward(planner, **params):
        return summarize(rollout(s, planner, seeds, planner_params=params or None))["mean_reward"]

    ppo = reward("ppo", policy_path=str(trained.policy))
    hover, greedy = reward("kmeans_hover"), reward("greedy")
    assert greedy > hover  # the task has headroom at all
    share = (ppo - hover) / (greedy - hover)
    assert share >= 0.5, (ppo, hover, greedy, share)


def test_select_keeps_the_best_candidate_on_the_validation_episodes(paper_yaml, tmp_path):
    """``train.select``: snapshots every 2 iterations plus the final one fly the validation
    episodes; policy.pt is the byte copy of the best one, which its own rollout confirms."""
    import json

    from aeronet.experiments.paired import per_seed_reward

    sel = ["train.select.every=2", "train.select.num_seeds=3", "train.select.seed_start=777"]
    s = load_scenario(paper_yaml, [*TINY, *sel])
    res = train_policy(s, tmp_path, iterations=6, tensorboard=False)
    report = json.loads((tmp_path / "selection.json").read_text())
    table = {row["iteration"]: row["validation_reward"] for row in report["candidates"]}
    assert sorted(table) == [2, 4, 6] and report["validation_seeds"] == [777, 779]
    best = report["selected"]
    assert table[best] == max(table.values()) and res.selected_iteration == best
    cand = tmp_path / "candidates" / f"policy_{best}.pt"
    assert res.policy.read_bytes() == cand.read_bytes()
    # An independent check of the recorded figure: fly the kept policy on the same episodes.
    ro = rollout(s, "ppo", seeds=[777, 778, 779], planner_params={"policy_path": str(res.policy)})
    assert float(per_seed_reward(ro).mean()) == pytest.approx(table[best], rel=1e-9)
    ckpt = torch.load(res.checkpoint, weights_only=False)
    assert ckpt["infos"]["iteration"] == 6  # done: a resume does not train again
    assert ckpt["infos"].get("selected_from", 6) == best
    # Without selection no candidates are written.
    res0 = train_policy(load_scenario(paper_yaml, TINY), tmp_path / "plain", iterations=2)
    assert res0.selected_iteration == 2 and not (tmp_path / "plain" / "candidates").exists()


def test_validation_seeds_must_not_be_the_evaluation_seeds(paper_yaml):
    from aeronet.errors import ConfigError

    s = load_scenario(paper_yaml)
    clash = f"train.select.seed_start={s.evaluation.seed_start + 5}"
    with pytest.raises(ConfigError, match="overlap the evaluation seeds"):
        load_scenario(paper_yaml, ["train.select.every=25", clash])
    load_scenario(paper_yaml, [clash])  # selection off: no clash
