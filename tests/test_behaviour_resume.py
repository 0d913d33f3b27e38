"""Resume restores the checkpoint's weights (not only its counters and log).

A two-iteration run writes ``checkpoint.pt``; the test then makes the checkpoint's actor
unmistakable (every weight and bias shifted by its own constant, the observation normaliser
changed) and resumes with the same budget, so no PPO update runs: the exported policy must
carry exactly the checkpoint's tensors. A resume that re-initialised (or kept the freshly built
runner's) weights would export different numbers.
"""

from __future__ import annotations

import torch

from aeronet.config import load_scenario
from aeronet.train import load_policy, train_policy

TINY = [
    "world.horizon_slots=8",
    "train.num_envs=4",
    "train.num_steps_per_env=4",
    "train.save_interval=1",
    "train.hidden_dims=[16, 16]",
]


def test_resume_restores_the_checkpoint_weights(paper_yaml, tmp_path) -> None:
    s = load_scenario(paper_yaml, TINY)
    res = train_policy(s, tmp_path, iterations=2)
    ckpt = torch.load(res.checkpoint, weights_only=False)
    actor = ckpt["actor_state_dict"]
    for i, name in enumerate(sorted(k for k in actor if k.startswith("mlp."))):
        actor[name] = actor[name] + 0.25 * (i + 1)
    actor["obs_normalizer._mean"] = actor["obs_normalizer._mean"] + 0.5
    actor["obs_normalizer._std"] = actor["obs_normalizer._std"] * 2.0
    torch.save(ckpt, res.checkpoint)
    res.policy.unlink()

    again = train_policy(s, tmp_path, iterations=2)  # resumes at iteration 2 of 2: no update
    assert [row["iteration"] for row in again.curve] == [1, 2]
    policy = load_policy(again.policy)
    restored = {**dict(policy.named_parameters()), **dict(policy.named_buffers())}
    compared = 0
    for name, want in actor.items():
        if name in restored:
            torch.testing.assert_close(restored[name].cpu(), want.cpu(), rtol=0, atol=0, msg=name)
            compared += 1
    assert compared >= 8  # the MLP (3 layers x weight, bias) and the normaliser
    # And the exported policy computes with them: a hand-made forward pass agrees.
    obs = torch.rand(5, actor["mlp.0.weight"].shape[1], generator=torch.Generator().manual_seed(0))
    x = (obs - actor["obs_normalizer._mean"]) / (actor["obs_normalizer._std"] + 1e-2)
    h = torch.nn.functional.elu(x @ actor["mlp.0.weight"].T + actor["mlp.0.bias"])
    h = torch.nn.functional.elu(h @ actor["mlp.2.weight"].T + actor["mlp.2.bias"])
    want = h @ actor["mlp.4.weight"].T + actor["mlp.4.bias"]
    torch.testing.assert_close(policy(obs), want, rtol=1e-4, atol=1e-4)
