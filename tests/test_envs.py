"""The PettingZoo view, the rsl-rl adapter, the action mapping and the reward."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test, parallel_seed_test

import aeronet
from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator
from aeronet.envs.actions import action_to_displacement
from aeronet.envs.reward import PaperReward
from aeronet.envs.vec import AeroNetVecEnv
from aeronet.interfaces import Budget, SlotOutcome
from tests.conftest import SCENARIOS

SHORT = ["world.horizon_slots=6"]
#: Eq. (13) only: the observation layout these tests pin (the look-ahead map: test_lookahead).
EQ13 = [
    *SHORT,
    "observation.lookahead.enabled=false",
    "action.mode=displacement",
    "action.deadzone=0",
]


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_pettingzoo_api_and_seed_tests(path):
    parallel_api_test(aeronet.make_env(path, overrides=SHORT), num_cycles=10)
    parallel_seed_test(lambda: aeronet.make_env(path, overrides=SHORT))


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_spaces_contain_every_observation_of_full_episodes(path):
    env = aeronet.make_env(path, overrides=["world.horizon_slots=15"])
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        while env.agents:
            for agent, o in obs.items():
                assert env.observation_space(agent).contains(o), agent
            assert env.state_space.contains(env.state())
            acts = {a: env.action_space(a).sample() * 3 for a in env.agents}  # out of the box too
            obs, rew, _, _, _ = env.step(acts)
            assert all(math.isfinite(r) for r in rew.values())


def test_render_gives_an_rgb_array(paper_yaml):
    env = aeronet.make_env(paper_yaml, overrides=SHORT, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    st.floats(-1e6, 1e6, allow_nan=False), st.floats(-1e6, 1e6, allow_nan=False), st.floats(0.1, 50)
)
def test_action_mapping_never_exceeds_the_disc(x, y, step_max):
    d = action_to_displacement(torch.tensor([[x, y]], dtype=torch.float64), step_max)
    assert d.norm() <= step_max * (1 + 1e-12)
    if x * x + y * y <= 1:  # identity inside the unit disc
        assert torch.allclose(d, torch.tensor([[x, y]], dtype=torch.float64) * step_max)


def test_action_mapping_sanitises_non_finite_actions():
    d = action_to_displacement(torch.tensor([[float("nan"), float("inf")]]), 16.0)
    assert torch.equal(d, torch.zeros(1, 2))


def test_reward_reproduces_eq_14_by_hand():
    budget = Budget(bandwidth_hz=20e6, power_w=2.0, rate_min_bps=1e6, fronthaul_bps=5e6)
    rate = torch.tensor([[[0.5e6, 2e6, 4e6]]])  # Mbps: 0.5, 2, 4 -> sum 6.5 > C_f = 5
    slack = torch.tensor([[[0.1e6, 0.0, 0.0]]])
    outcome = SlotOutcome(
        rate_bps=rate,
        slack_bps=slack,
        served=torch.ones_like(rate, dtype=torch.bool),
        feasible=torch.tensor([[True]]),
        displacement_m=torch.tensor([[[3.0, 4.0]]]),
        budget=budget,
    )
    p = PaperReward.Params(
        epsilon_mbps=0.01, qos_weight=2.0, fronthaul_weight=0.5, action_weight=0.01
    )
    log_term = math.log(0.51) + math.log(2.01) + math.log(4.01)
    expected = log_term - 2.0 * 0.5 - 0.5 * 1.5 - 0.01 * 25.0
    got = PaperReward(p)(outcome)
    assert got.shape == (1, 1) and abs(got.item() - expected) < 1e-5
    literal = PaperReward(p.model_copy(update={"penalty_form": "literal"}))(outcome)
    assert abs(literal.item() - (expected - 2.0 * 0.1)) < 1e-5
    # Infeasible slots: finite penalty and termination only when asked for.
    bad = SlotOutcome(**{**outcome.__dict__, "feasible": torch.tensor([[False]])})
    term = PaperReward(p.model_copy(update={"terminate_on_infeasible": True}))
    assert term.terminates(bad).tolist() == [True]
    assert abs(term(bad).item() - (expected - 100.0)) < 1e-4
    assert PaperReward(p).terminates(bad).tolist() == [False]


def test_vecenv_contract(paper_yaml):
    sim = Simulator(load_scenario(paper_yaml, EQ13), num_envs=3)
    env = AeroNetVecEnv(sim)
    obs = env.get_observations()
    assert obs["policy"].shape == (3, 2 + 2 * 22) and obs["policy"].dtype == torch.float32
    assert env.num_envs == 3 and env.num_actions == 2 and env.max_episode_length == 6
    for n in range(6):
        obs, rew, done, extras = env.step(torch.randn(3, 2) * 5)  # unclipped actions
        assert rew.shape == (3,) and done.shape == (3,) and extras["time_outs"].shape == (3,)
        assert rew.dtype == torch.float32 and torch.isfinite(rew).all()
        if n < 5:
            assert not done.any()
    assert done.all() and extras["time_outs"].all()  # horizon reached: time-outs, reset inside
    assert (sim.slot == 0).all() and (env.episode_length_buf == 0).all()
    assert "/episode/mean_sum_rate_bps" in extras["log"]


def test_vecenv_under_inference_mode(paper_yaml):
    sim = Simulator(load_scenario(paper_yaml, SHORT), num_envs=2)
    env = AeroNetVecEnv(sim)
    with torch.inference_mode():
        for _ in range(7):
            env.step(torch.zeros(2, 2))
    env.reset()  # outside inference mode: state tensors must still be writable
    env.step(torch.zeros(2, 2))


def test_relative_observation_frame(paper_yaml):
    env = aeronet.make_env(paper_yaml, overrides=[*EQ13, "observation.frame=relative"])
    obs, _ = env.reset(seed=3)
    absolute = aeronet.make_env(paper_yaml, overrides=EQ13)
    obs_abs, _ = absolute.reset(seed=3)
    o, a = obs["uav_0"], obs_abs["uav_0"]
    assert env.observation_space("uav_0").low.min() == -1.0
    np.testing.assert_allclose(o[:2], a[:2])  # own position stays absolute
    np.testing.assert_allclose(o[2:], (a[2:].reshape(-1, 2) - a[:2]).ravel(), atol=1e-6)
    parallel_api_test(env, num_cycles=5)


def test_channel_observation_features(paper_yaml):
    sim = Simulator(load_scenario(paper_yaml, [*EQ13, "observation.channel=true"]), num_envs=2)
    assert sim.obs_dim == 2 + 4 * 22
    assert torch.equal(sim.observations()[..., 46:], torch.zeros(2, 1, 44))  # before slot 1
    sim.step(torch.zeros(2, 1, 2))
    feats = sim.observations()[..., 46:].reshape(2, 1, 22, 2)
    assert torch.equal(feats[..., 0], sim.record.los.to(feats.dtype))
    assert ((feats >= 0) & (feats <= 1)).all() and (feats[..., 1] > 0).all()
    env = aeronet.make_env(paper_yaml, overrides=[*EQ13, "observation.channel=true"])
    parallel_api_test(env, num_cycles=5)
