"""Collection workers (``aeronet.envs.sharded``): the environments of one training simulated in
several processes give the one-process numbers bit for bit, and a worker's failure is an
error that names it."""

from __future__ import annotations

import pytest
import torch

from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator
from aeronet.envs.sharded import ShardedVecEnv, shard_sizes
from aeronet.envs.vec import AeroNetVecEnv
from aeronet.errors import ConfigError
from aeronet.train import train_policy

TINY = [
    "world.horizon_slots=5",
    "train.num_envs=5",
    "train.num_steps_per_env=6",
    "train.hidden_dims=[16, 16]",
]


def test_shard_sizes_are_contiguous_and_balanced():
    assert shard_sizes(5, 2) == [3, 2]
    assert shard_sizes(6, 3) == [2, 2, 2]
    assert shard_sizes(7, 7) == [1] * 7
    assert sum(shard_sizes(128, 5)) == 128


def test_a_simulator_with_first_env_id_simulates_those_environments(paper_yaml):
    """Two simulators over ids 0-2 and 3-4 are the five-environment one, slot by slot,
    across an episode's end (training seeds are a hash of the environment id)."""
    sc = load_scenario(paper_yaml, TINY)
    whole = Simulator(sc, num_envs=5, seed=11)
    parts = [Simulator(sc, num_envs=3, seed=11), Simulator(sc, num_envs=2, seed=11, first_env_id=3)]
    gen = torch.Generator().manual_seed(0)
    for _ in range(8):
        obs = torch.cat([p.observations() for p in parts])
        assert torch.equal(whole.observations(), obs)
        disp = torch.randn(5, whole.num_uavs, 2, generator=gen) * 4.0
        res = whole.step(disp)
        got = [parts[0].step(disp[:3]), parts[1].step(disp[3:])]
        assert torch.equal(res.reward, torch.cat([r.reward for r in got]))
        done = res.terminated | res.truncated
        if bool(done.any()):
            whole.reset(done)
            parts[0].reset(done[:3])
            parts[1].reset(done[3:])
    # The ids matter: the second block without its offset is another set of worlds.
    other = Simulator(sc, num_envs=2, seed=11)
    assert not torch.equal(other.mob.user_xy_m, parts[1].mob.user_xy_m)
    with pytest.raises(ValueError, match="first_env_id"):
        Simulator(sc, num_envs=1, first_env_id=-1)


def test_sharded_env_gives_the_one_process_env_bit_for_bit(paper_yaml):
    """Observations, rewards, dones, time-outs, episode lengths and the episode log of three
    uneven workers over two episodes equal one process's."""
    sc = load_scenario(paper_yaml, [*TINY, "action.mode=displacement"])
    one = AeroNetVecEnv(Simulator(sc, num_envs=5, seed=2))
    gen = torch.Generator().manual_seed(1)
    with ShardedVecEnv(sc, 5, workers=3, seed=2) as many:
        assert many.sizes == [2, 2, 1]
        assert (many.num_envs, many.num_actions, many.max_episode_length) == (5, 2, 5)
        assert torch.equal(one.get_observations()["policy"], many.get_observations()["policy"])
        logs = 0
        with torch.inference_mode():  # as rsl-rl's rollout runs it
            for _ in range(11):
                actions = torch.randn(5, 2, generator=gen)
                obs_a, rew_a, done_a, ex_a = one.step(actions)
                obs_b, rew_b, done_b, ex_b = many.step(actions)
                assert torch.equal(obs_a["policy"], obs_b["policy"])
                assert torch.equal(obs_a["critic"], obs_b["critic"])
                assert torch.equal(rew_a, rew_b) and torch.equal(done_a, done_b)
                assert torch.equal(ex_a["time_outs"], ex_b["time_outs"])
                assert ex_a.get("log") == ex_b.get("log")
                logs += "log" in ex_b
                assert torch.equal(one.episode_length_buf, many.episode_length_buf)
        assert logs == 2  # two episode ends were compared
        assert one.tracker.pop_window() == many.tracker.pop_window()
        many.reset()
        one.reset()
        assert torch.equal(one.get_observations()["policy"], many.get_observations()["policy"])


def test_training_with_collection_workers_gives_the_same_policy(paper_yaml, tmp_path):
    sc = load_scenario(paper_yaml, TINY)
    a = train_policy(sc, tmp_path / "one", iterations=2, tensorboard=False)
    b = train_policy(sc, tmp_path / "two", iterations=2, tensorboard=False, collect_workers=2)
    ca = torch.load(a.checkpoint, weights_only=False)
    cb = torch.load(b.checkpoint, weights_only=False)
    for net in ("actor_state_dict", "critic_state_dict"):
        assert all(torch.equal(ca[net][k], cb[net][k]) for k in ca[net]), net
    timing = {"collect_s", "update_s", "env_steps_per_s", "iteration_s", "eta_s"}
    for ra, rb in zip(a.curve, b.curve, strict=True):
        assert {k: v for k, v in ra.items() if k not in timing} == pytest.approx(
            {k: v for k, v in rb.items() if k not in timing}, nan_ok=True, rel=0, abs=0
        )
    # The training really moved the weights (the comparison above can fail).
    init = train_policy(sc, tmp_path / "zero", iterations=1, tensorboard=False)
    c0 = torch.load(init.checkpoint, weights_only=False)["actor_state_dict"]
    assert any(not torch.equal(c0[k], ca["actor_state_dict"][k]) for k in c0)


def test_bad_worker_counts_and_combinations_are_config_errors(paper_yaml, tmp_path):
    sc = load_scenario(paper_yaml, TINY)
    with pytest.raises(ConfigError, match="at most one worker per environment"):
        ShardedVecEnv(sc, 2, workers=3)
    with pytest.raises(ConfigError, match=">= 1"):
        ShardedVecEnv(sc, 2, workers=0)
    with pytest.raises(ConfigError, match=">= 1"):
        train_policy(sc, tmp_path / "z", iterations=1, collect_workers=0)
    warm = load_scenario(paper_yaml, [*TINY, "train.warm_start.planner=greedy"])
    with pytest.raises(ConfigError, match="warm_start"):
        train_policy(warm, tmp_path / "w", iterations=1, collect_workers=2)
    with pytest.MonkeyPatch.context() as mp:  # a GPU scenario, on a machine without one
        mp.setattr("aeronet.envs.sharded.resolve_device", lambda _name: torch.device("cuda"))
        with pytest.raises(ConfigError, match="run on the CPU"):
            ShardedVecEnv(sc, 2, workers=2)


def test_a_failing_or_dead_worker_is_an_error_that_names_it(paper_yaml):
    sc = load_scenario(paper_yaml, TINY)
    env = ShardedVecEnv(sc, 4, workers=2)
    with pytest.raises(RuntimeError, match=r"collection worker 0 \(environments 0..1\) failed"):
        env._command("no such command")  # the worker raises; its traceback comes along
    assert not env._procs  # the others were stopped
    env = ShardedVecEnv(sc, 4, workers=2)
    env._procs[1].kill()
    env._procs[1].join()
    with pytest.raises(RuntimeError, match=r"collection worker 1 \(environments 2..3\) died"):
        env.step(torch.zeros(4, 2))
    with pytest.raises(RuntimeError, match="closed"):
        env.step(torch.zeros(4, 2))
