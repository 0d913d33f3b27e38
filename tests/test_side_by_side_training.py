"""Policies trained side by side (``PolicyCache.train_side_by_side``) are the serial ones:
the same weights bit for bit, the same actions."""

from __future__ import annotations

import torch

from aeronet.config import load_scenario
from aeronet.experiments.policy_cache import PolicyCache

TINY = [
    "world.horizon_slots=6",
    "train.num_envs=4",
    "train.num_steps_per_env=6",
    "train.hidden_dims=[16, 16]",
]


def test_side_by_side_policies_are_the_serial_ones_bit_for_bit(paper_yaml, tmp_path):
    base = load_scenario(paper_yaml, TINY)
    requests = [(load_scenario(base.to_dict(), [f"train.seed={s}"]), 2, None) for s in (3, 4)]
    parallel, serial = PolicyCache(tmp_path / "p"), PolicyCache(tmp_path / "s")
    assert parallel.train_side_by_side(requests, workers=2) == 2
    assert parallel.train_side_by_side(requests, workers=2) == 0  # all cached now
    for sc, it, _ in requests:
        want = serial.policy_for(sc, it)
        got = parallel.folder(sc, it) / "policy.pt"
        assert (got.parent / "complete.json").is_file()
        # The weights, bit for bit (the TorchScript archive's bytes also carry the process's
        # name-mangling counter and serialisation id, so they are not compared).
        a = torch.load(got.parent / "checkpoint.pt", weights_only=False)
        b = torch.load(want.parent / "checkpoint.pt", weights_only=False)
        for net in ("actor_state_dict", "critic_state_dict"):
            assert a[net].keys() == b[net].keys()
            assert all(torch.equal(a[net][k], b[net][k]) for k in a[net]), net
        x = torch.rand(5, _obs_dim(sc), generator=torch.Generator().manual_seed(0))
        assert torch.equal(torch.jit.load(str(got))(x), torch.jit.load(str(want))(x))
    # The two training seeds really differ (the comparison above can fail).
    w0, w1 = (
        torch.load(serial.folder(sc, it) / "checkpoint.pt", weights_only=False)["actor_state_dict"]
        for sc, it, _ in requests
    )
    assert any(not torch.equal(w0[k], w1[k]) for k in w0)


def _obs_dim(sc) -> int:
    from aeronet.core.simulator import Simulator

    return Simulator(sc, num_envs=1).obs_dim


def test_one_request_or_one_worker_is_left_to_the_serial_path(paper_yaml, tmp_path):
    sc = load_scenario(paper_yaml, TINY)
    cache = PolicyCache(tmp_path)
    assert cache.train_side_by_side([(sc, 1, None)], workers=2) == 0
    assert cache.train_side_by_side([(sc, 1, None), (sc, 2, None)], workers=1) == 0
    assert not (tmp_path / "policies").exists()


def test_the_longest_training_is_scheduled_first(paper_yaml):
    from aeronet.experiments.policy_cache import _training_cost

    small = load_scenario(paper_yaml, ["users.num_users=20"])
    big = load_scenario(paper_yaml, ["users.num_users=50"])
    assert _training_cost((big, 60, None)) > _training_cost((small, 60, None))
    assert _training_cost((small, 60, None)) > _training_cost((small, 8, None))
    assert _training_cost((small, None, None)) == _training_cost((small, 150, None))


def test_stage_one_trains_ppo_and_ppo_eq13_side_by_side(paper_yaml, tmp_path, monkeypatch):
    """A full (not --quick) run on a process-pool executor trains its two learned rows'
    policies side by side; each row then finds its own policy in the cache, the one a serial
    run trains."""
    from aeronet.config import PluginSpec
    from aeronet.experiments import pipeline
    from aeronet.experiments.pipeline import RunOptions, open_run

    sc = load_scenario(paper_yaml, [*TINY, "train.iterations=2"])
    opts = RunOptions(out_dir=tmp_path / "run", executor="local", echo=False,
                      cache_dir=tmp_path / "cache")  # fmt: skip
    run = open_run(sc, opts)
    learned = [PluginSpec(name="ppo"), PluginSpec(name="ppo_eq13")]  # paper.yaml's two rows
    trained: list[int] = []
    real = run.cache.train_side_by_side
    monkeypatch.setattr(
        run.cache,
        "train_side_by_side",
        lambda reqs, w: trained.append(real(reqs, w)) or trained[-1],
    )
    pipeline.train_policy(run)
    assert trained == [2] and "train_side_by_side" in run.summary.timings_s
    serial = PolicyCache(tmp_path / "serial")
    for spec in learned:
        got = run.learned_policy(spec)
        want = serial.policy_for(run.learned_scenario(spec))
        a = torch.load(got.parent / "checkpoint.pt", weights_only=False)["actor_state_dict"]
        b = torch.load(want.parent / "checkpoint.pt", weights_only=False)["actor_state_dict"]
        assert all(torch.equal(a[k], b[k]) for k in a), spec.name
    assert (run.out / "policy" / "policy.pt").is_file()
    assert (run.out / "policy_eq13" / "policy.pt").is_file()
