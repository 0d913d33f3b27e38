"""Policies trained side by side (``PolicyCache.train_side_by_side``) are the serial ones:
the same weights bit for bit, the same actions."""

from __future__ import annotations

from pathlib import Path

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
                      cache_dir=tmp_path / "cache", studies=[])  # fmt: skip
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
    assert trained == [2] and "train_side_by_side" in run.summary.timings_s  # no studies here
    serial = PolicyCache(tmp_path / "serial")
    for spec in learned:
        got = run.learned_policy(spec)
        want = serial.policy_for(run.learned_scenario(spec))
        a = torch.load(got.parent / "checkpoint.pt", weights_only=False)["actor_state_dict"]
        b = torch.load(want.parent / "checkpoint.pt", weights_only=False)["actor_state_dict"]
        assert all(torch.equal(a[k], b[k]) for k in a), spec.name
    assert (run.out / "policy" / "policy.pt").is_file()
    assert (run.out / "policy_eq13" / "policy.pt").is_file()


def _actor(folder):
    return torch.load(folder / "checkpoint.pt", weights_only=False)["actor_state_dict"]


def test_a_fine_tune_waits_for_its_parent_in_the_same_schedule(paper_yaml, tmp_path):
    """Parent and fine-tune in one call: the parent is trained first, and the fine-tune is the
    one trained from the serial parent, bit for bit."""
    base = load_scenario(paper_yaml, TINY)
    child_sc = load_scenario(base.to_dict(), ["uav.altitude_m=150"])
    parallel, serial = PolicyCache(tmp_path / "p"), PolicyCache(tmp_path / "s")
    parent = parallel.folder(base, 2) / "policy.pt"  # where it will be
    other = (load_scenario(base.to_dict(), ["train.seed=9"]), 1, None)
    assert parallel.train_side_by_side([(child_sc, 1, parent), (base, 2, None), other], 2) == 3
    want_parent = serial.policy_for(base, 2)
    want = serial.policy_for(child_sc, 1, init_from=want_parent)
    got = parallel.folder(child_sc, 1, parent)
    assert (got / "complete.json").is_file()
    a, b = _actor(got), _actor(want.parent)
    assert all(torch.equal(a[k], b[k]) for k in a)
    p0 = _actor(parent.parent)
    assert any(not torch.equal(a[k], p0[k]) for k in a)  # the fine-tune did train


def test_a_fine_tune_of_a_policy_nobody_trains_is_an_error(paper_yaml, tmp_path):
    import pytest

    base = load_scenario(paper_yaml, TINY)
    cache = PolicyCache(tmp_path)
    ghost = tmp_path / "policies" / "nobody" / "policy.pt"
    with pytest.raises(ValueError, match="neither trained nor among the requests"):
        cache.train_side_by_side([(base, 1, ghost), (base, 2, None)], workers=2)


def test_the_plan_lists_every_policy_the_studies_ask_for(paper_yaml, tmp_path, monkeypatch):
    """Stage 1 trains the learned rows' policies and every study's (scratch, fine-tunes of
    the main policy and of a study's own base): afterwards the studies' sweeps find each one in
    the cache and train nothing."""
    from aeronet.experiments import pipeline, policy_cache
    from aeronet.experiments.pipeline import RunOptions, open_run
    from aeronet.experiments.studies import StudyContext
    from aeronet.experiments.training_plan import study_requests
    from aeronet.registry import registry

    sc = load_scenario(
        paper_yaml,
        [
            *TINY,
            "train.iterations=1",
            "studies.fig4.params.altitudes_m=[50.0, 100.0]",
            "studies.fig4.params.speeds_mps=[10.0]",
            "studies.fig4.params.train_iterations=1",
            "studies.fig4.params.train_num_envs=4",
            "studies.fig6.params.altitudes_m=[60.0, 100.0]",
            "studies.fig6.params.train_iterations=1",
            "studies.fig6.params.finetune_iterations=1",
            "studies.fig6.params.train_num_envs=4",
            "studies.fig7.params.num_users=[20, 24]",
            "studies.fig7.params.train_iterations=1",
            "studies.fig7.params.train_num_envs=4",
        ],
    )
    names = ["fig4", "fig6", "fig7"]
    opts = RunOptions(out_dir=tmp_path / "run", executor="local", echo=False,
                      cache_dir=tmp_path / "cache", studies=names)  # fmt: skip
    run = open_run(sc, opts)
    requests = study_requests(sc, names, run.cache, run.out, quick=False)
    folders = {run.cache.folder(s, it, i) for s, it, i in requests}
    # fig4: 2 fine-tunes of the main policy (the main one too); fig6: a base and 2 fine-tunes
    # of it; fig7: K = 20 (fig6's base, asked for twice) and K = 24.
    main = run.cache.folder(sc)
    assert main in folders and len(folders) == 1 + 2 + 3 + 1
    pipeline.train_policy(run)
    assert all((f / "complete.json").is_file() for f in folders)

    def no_training(*_a, **_k):
        raise AssertionError("a study trained a policy after stage 1")

    monkeypatch.setattr(policy_cache, "train_policy", no_training)
    for name in names:
        study = registry("study").build(sc.studies[name], scenario=sc)
        ctx = StudyContext(scenario=sc, out_dir=run.out, policy_for=run.policy_for,
                           log=lambda _m: None, prefetch=lambda r: run.prefetch(r, 2))  # fmt: skip
        plan = study.sweep(ctx, study.params, name)
        paths = {p.planner_params["policy_path"] for p in plan.points if p.planner == "ppo"}
        assert paths and all(Path(p).parent in folders for p in paths), name
