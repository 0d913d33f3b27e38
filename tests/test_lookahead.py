"""The one-step look-ahead map, the observation built on it, the team rewards and ppo_eq13."""

from __future__ import annotations

import math

import pytest
import torch

from aeronet.config import load_scenario
from aeronet.core.lookahead import Lookahead, candidate_offsets
from aeronet.core.simulator import Simulator
from aeronet.envs.reward import PaperReward
from aeronet.interfaces import Budget, SlotOutcome
from aeronet.planners.base import make_planner
from aeronet.planners.ppo import EQ13_OVERRIDES
from tests.conftest import fly

SHORT = ["world.horizon_slots=6"]


def test_candidate_offsets_hover_first_then_rings():
    off = candidate_offsets(4, (1.0, 0.5), 16.0, torch.float64, torch.device("cpu"))
    assert off.shape == (9, 2)
    assert off[0].tolist() == [0.0, 0.0]
    torch.testing.assert_close(off[1:5].norm(dim=-1), torch.full((4,), 16.0, dtype=torch.float64))
    torch.testing.assert_close(off[5:].norm(dim=-1), torch.full((4,), 8.0, dtype=torch.float64))
    torch.testing.assert_close(off[2], torch.tensor([0.0, 16.0], dtype=torch.float64))


def test_scores_are_the_reward_of_the_moved_world(paper_yaml):
    """Score c equals the reward the simulator computes for the UAV placed at candidate c."""
    sc = load_scenario(paper_yaml, [*SHORT, "channel.csi=mean"])
    sim = Simulator(sc, num_envs=2)
    sim.step(torch.zeros(2, 1, 2))
    offsets = candidate_offsets(8, (1.0,), sim.step_max_m, sim.dtype, sim.device)
    score, blocked = Lookahead(sim, offsets).scores()
    assert score.shape == blocked.shape == (2, 1, 9)
    for c in (0, 3, 7):
        uav = (sim.uav_xy_m + offsets[c]).clamp(min=0.0, max=300.0)
        radio = sim.radio(uav, sim.mob.user_xy_m, sim.rng, csi="mean")
        want = sim.reward_model(sim.outcome(radio, uav - sim.uav_xy_m))[:, 0]
        torch.testing.assert_close(score[:, 0, c], want)


@pytest.mark.parametrize("count", [2, 3], ids=["two_uavs", "three_uavs"])
@pytest.mark.parametrize("stand_in", [None, "equal"], ids=["own_allocator", "equal_stand_in"])
def test_multi_uav_scores_are_the_team_reward_of_each_moved_world(stand_in, count):
    """Three UAVs, two environments: score[e, u, c] is the sum over all UAVs of the reward the
    simulator computes (``sim.radio`` on the whole world, its own path) when UAV u alone moves
    by candidate c, scored with the look-ahead's allocator (the scenario's or a stand-in)."""
    from aeronet.registry import get_plugin

    sim = Simulator.from_scenario(
        "scenarios/multi_uav.yaml",
        2,
        ["world.horizon_slots=6", "channel.csi=mean", f"uav.count={count}"],
    )
    sim.step(torch.zeros(2, count, 2))
    alloc = None if stand_in is None else get_plugin("allocator", stand_in)()
    offsets = candidate_offsets(8, (0.5, 1.0), sim.step_max_m, sim.dtype, sim.device)
    score, blocked = Lookahead(sim, offsets, allocator=alloc).scores()
    assert score.shape == (2, count, 17)
    start = sim.uav_xy_m[:, :, None].expand(2, count, 17, 2)
    chord = sim.city.segment_blocked(  # each UAV's own chord, at the flight altitude
        start.reshape(2, -1, 2), (start + offsets).reshape(2, -1, 2), sim.world.altitude_m
    )
    assert torch.equal(blocked, chord.reshape(2, count, 17))
    area = torch.tensor(sim.area_m, dtype=sim.dtype)
    for u in range(count):
        for c in (0, 4, 11, 16):
            uav = sim.uav_xy_m.clone()
            uav[:, u] = torch.minimum((uav[:, u] + offsets[c]).clamp(min=0.0), area)
            radio = sim.radio(uav, sim.mob.user_xy_m, sim.rng, csi="mean", allocator=alloc)
            want = sim.reward_model(sim.outcome(radio, uav - sim.uav_xy_m, uav)).sum(-1)
            torch.testing.assert_close(score[:, u, c], want, msg=f"uav {u} candidate {c}")
    if stand_in is not None:  # the stand-in really is used: the own allocator scores differ
        own, _ = Lookahead(sim, offsets).scores()
        assert not torch.allclose(own, score)


def test_greedy_flies_the_best_unblocked_candidate(paper_yaml):
    sim = Simulator(load_scenario(paper_yaml, SHORT), num_envs=3)
    sim.step(torch.zeros(3, 1, 2))
    greedy = make_planner("greedy", sim)
    score, blocked = greedy.lookahead.scores()
    act = greedy.act()
    for e in range(3):
        ok = ~blocked[e, 0]
        best = score[e, 0][ok].max()
        chosen = (greedy.offsets - act[e, 0]).norm(dim=-1).argmin()
        assert bool(ok[chosen]) and torch.isclose(score[e, 0, chosen], best)


def test_lookahead_observation_is_scores_relative_to_hover(paper_yaml):
    sc = load_scenario(
        paper_yaml,
        [
            *SHORT,
            "observation.lookahead.enabled=true",
            "observation.lookahead.step_fractions=[1.0,0.5]",
            "observation.lookahead.best_move=false",
        ],
    )
    sim = Simulator(sc, num_envs=2)
    base = 2 + 2 * sim.num_users
    assert sim.obs_dim == base + 16
    obs = sim.observations()
    assert obs.shape == (2, 1, base + 16) and bool(torch.isfinite(obs).all())
    score, blocked = sim.observer.lookahead.scores()
    rel = score[..., 1:] - score[..., :1]
    feat = obs[..., base:]
    torch.testing.assert_close(feat[~blocked[..., 1:]], rel[~blocked[..., 1:]])
    # A blocked move never looks better than the worst open one.
    for e in range(2):
        bad = blocked[e, 0, 1:]
        if bool(bad.any()) and bool((~bad).any()):
            assert float(feat[e, 0][bad].max()) <= float(rel[e, 0][~bad].min()) + 1e-6


def _outcome(rate_mbps, served, move_m=(0.0, 0.0)):
    rate = torch.tensor([rate_mbps], dtype=torch.float64) * 1e6  # (1,U,K)
    served_t = torch.tensor([served])
    return SlotOutcome(
        rate_bps=rate * served_t,
        slack_bps=torch.zeros_like(rate),
        served=served_t,
        feasible=torch.ones(1, rate.shape[1], dtype=torch.bool),
        displacement_m=torch.tensor([[move_m] * rate.shape[1]], dtype=torch.float64),
        budget=Budget(20e6, 2.0, 1e6, 500e6),
    )


def test_cooperation_modes_by_hand():
    # Two UAVs, three users: UAV 0 serves users 0 and 1, UAV 1 serves user 2.
    rates = [[0.5, 3.0, 0.0], [0.0, 0.0, 2.0]]
    served = [[True, True, False], [False, False, True]]
    o = _outcome(rates, served)
    eps = 0.01
    own0 = math.log(eps + 0.5) + math.log(eps + 3.0) - 0.5
    own1 = math.log(eps + 2.0)
    p = PaperReward.Params(action_weight=0.0)
    own = PaperReward(p.model_copy(update={"cooperation": "own"}))(o)[0].tolist()
    team = PaperReward(p)(o)[0].tolist()  # the default
    diff = PaperReward(p.model_copy(update={"cooperation": "difference"}))(o)[0].tolist()
    assert abs(own[0] - own0) < 1e-9 and abs(own[1] - own1) < 1e-9
    assert abs(team[0] - (own0 + own1)) < 1e-9 and abs(team[1] - (own0 + own1)) < 1e-9
    null_user = math.log(eps) - 1.0  # an unserved user: log(eps) and a 1 Mbps shortfall
    assert abs(diff[0] - (own0 - 2 * null_user)) < 1e-9
    assert abs(diff[1] - (own1 - 1 * null_user)) < 1e-9


def test_difference_reward_never_pays_for_shedding_a_user():
    """Under `own` a UAV gains by dropping a weak user; under `difference` and `team` not."""
    keep = _outcome([[0.2, 3.0]], [[True, True]])
    shed = _outcome([[0.0, 3.0]], [[False, True]])
    p = PaperReward.Params(action_weight=0.0)
    for mode, pays in (("own", True), ("difference", False)):
        r = PaperReward(p.model_copy(update={"cooperation": mode}))
        assert (float(r(shed)[0, 0]) > float(r(keep)[0, 0])) is pays, mode


def test_ppo_eq13_observes_positions_only(tmp_path, paper_yaml):
    from aeronet.train import train_policy

    sc = load_scenario(
        paper_yaml,
        [
            *SHORT,
            *EQ13_OVERRIDES,  # eq. (13): what ppo_eq13 observes, as the main job trains it
            "train.num_envs=2",
            "train.num_steps_per_env=4",
            "train.save_interval=1",
        ],
    )
    res = train_policy(sc, tmp_path / "p", iterations=1)
    la = load_scenario(paper_yaml, [*SHORT, "observation.lookahead.enabled=true"])
    sim = Simulator(la, num_envs=2)
    planner = make_planner("ppo_eq13", sim, policy_path=str(res.policy))
    assert planner.observer.dim == 2 + 2 * sim.num_users < sim.obs_dim
    act = planner.act()
    assert act.shape == (2, 1, 2) and bool(torch.isfinite(act).all())


def test_same_seed_same_policy_bit_for_bit(tmp_path, paper_yaml):
    """One scenario and training seed give the same weights and the same policy.pt bytes."""
    from aeronet.train import train_policy

    sc = load_scenario(
        paper_yaml,
        [
            *SHORT,
            "train.num_envs=4",
            "train.num_steps_per_env=6",
            "observation.lookahead.enabled=true",
        ],
    )
    a = train_policy(sc, tmp_path / "a", iterations=2)
    b = train_policy(sc, tmp_path / "b", iterations=2)
    wa = torch.load(a.checkpoint, weights_only=False)["actor_state_dict"]
    wb = torch.load(b.checkpoint, weights_only=False)["actor_state_dict"]
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k
    assert a.policy.read_bytes() == b.policy.read_bytes()
    # A different training seed gives different weights (the check above can fail).
    c = train_policy(load_scenario(sc.to_dict(), ["train.seed=1"]), tmp_path / "c", iterations=2)
    wc = torch.load(c.checkpoint, weights_only=False)["actor_state_dict"]
    assert any(not torch.equal(wa[k], wc[k]) for k in wa)
    # rsl-rl's own writer left TensorBoard event files beside the policy.
    assert list((tmp_path / "a").glob("events.out.tfevents.*"))


def test_best_move_feature_is_greedys_move(paper_yaml):
    """With the scenario's own allocator and greedy's candidates, the best_move feature is
    exactly greedy's decision (in units of v_max * dt)."""
    sc = load_scenario(
        paper_yaml,
        [
            *SHORT,
            "observation.lookahead.enabled=true",
            "observation.lookahead.best_move=true",
            "observation.lookahead.allocator=null",
            "observation.lookahead.step_fractions=[0.5,1.0]",
            "observation.lookahead.pursue_far=false",
        ],
    )
    sim = Simulator(sc, num_envs=4)
    greedy = make_planner("greedy", sim)
    for _ in range(3):
        best = sim.observations()[..., -2:]
        act = greedy.act()
        torch.testing.assert_close(best * sim.step_max_m, act)
        sim.step(act)


def test_action_deadzone_hovers_inside_and_is_continuous():
    from aeronet.envs.actions import action_to_displacement

    a = torch.tensor([[0.1, 0.0], [0.2, 0.0], [0.6, 0.0], [1.0, 0.0], [3.0, 4.0]])
    d = action_to_displacement(a, 16.0, deadzone=0.2)
    torch.testing.assert_close(d[:4, 1], torch.zeros(4))
    torch.testing.assert_close(d[:, 0][:4], torch.tensor([0.0, 0.0, 8.0, 16.0]))
    torch.testing.assert_close(d[4], torch.tensor([0.6, 0.8]) * 16.0)
    # No deadzone: the identity inside the unit disc.
    torch.testing.assert_close(action_to_displacement(a[:3], 16.0), a[:3] * 16.0)


def test_residual_action_adds_the_base_move_and_stays_on_the_disc():
    from aeronet.envs.actions import action_to_displacement

    base = torch.tensor([[0.5, 0.0], [1.0, 0.0], [0.0, 0.0]])
    a = torch.tensor([[0.0, 0.0], [0.0, 1.0], [0.3, -0.4]])
    d = action_to_displacement(a, 16.0, base_unit=base)
    torch.testing.assert_close(d[0], torch.tensor([8.0, 0.0]))  # zero action = the base move
    s = 16.0 / math.sqrt(2.0)
    torch.testing.assert_close(d[1], torch.tensor([s, s]))  # (1, 1) clipped to the disc
    torch.testing.assert_close(d[2], torch.tensor([0.3, -0.4]) * 16.0)


def test_residual_mode_needs_the_lookahead(paper_yaml):
    import pytest

    from aeronet.errors import ConfigError

    with pytest.raises(ConfigError, match=r"observation\.lookahead\.enabled"):
        load_scenario(paper_yaml, ["action.mode=residual", "observation.lookahead.enabled=false"])


def test_zero_residual_policy_flies_exactly_like_greedy(paper_yaml, zero_policy):
    """With the scenario's own allocator in the look-ahead and greedy's reachable candidates,
    a residual policy that outputs zero is the greedy planner, slot for slot; a policy that
    outputs zero in displacement mode hovers. Either mapping is the one every view uses."""
    over = [
        *SHORT,
        "observation.lookahead.enabled=true",
        "observation.lookahead.allocator=null",
        "observation.lookahead.step_fractions=[0.5,1.0,2.0]",
        "observation.lookahead.pursue_far=false",
    ]
    trace = {}
    for mode, planner in (("residual", "ppo"), ("residual", "greedy"), ("displacement", "ppo")):
        sc = load_scenario(paper_yaml, [*over, f"action.mode={mode}"])
        kw = {"policy_path": str(zero_policy)} if planner == "ppo" else {}
        trace[mode, planner] = fly(sc, planner, 3, 5, **kw)
    torch.testing.assert_close(trace["residual", "ppo"], trace["residual", "greedy"])
    moved = (trace["residual", "greedy"][-1] - trace["residual", "greedy"][0]).norm(dim=-1)
    assert bool((moved > 1.0).any())  # greedy really flies on these seeds
    still = trace["displacement", "ppo"] - trace["displacement", "ppo"][0]
    assert float(still.abs().max()) == 0.0


def test_residual_vec_env_and_parallel_env_use_the_observed_best_move(paper_yaml):
    """A zero action in the rsl-rl view and the PettingZoo view flies the best move of the
    observation the agent was given (the last two entries of that observation)."""
    from aeronet.envs.parallel import AeroNetParallelEnv
    from aeronet.envs.vec import AeroNetVecEnv

    sc = load_scenario(
        paper_yaml,
        [
            *SHORT,
            "action.mode=residual",
            "observation.lookahead.enabled=true",
            "observation.lookahead.best_move=true",
        ],
    )
    vec = AeroNetVecEnv(Simulator(sc, num_envs=2))
    obs = vec.get_observations()["policy"]
    before = vec.sim.uav_xy_m.clone()
    vec.step(torch.zeros(2, 2))
    want = (before + obs[:, None, -2:].to(before.dtype) * vec.sim.step_max_m).clamp(0.0, 300.0)
    torch.testing.assert_close(vec.sim.uav_xy_m, want)

    env = AeroNetParallelEnv(sc)
    o, _ = env.reset(seed=3)
    agent = env.possible_agents[0]
    before = env.sim.uav_xy_m.clone()
    env.step({agent: [0.0, 0.0]})
    best = torch.as_tensor(o[agent][-2:], dtype=before.dtype)
    torch.testing.assert_close(env.sim.uav_xy_m[0, 0], (before[0, 0] + best * 16.0).clamp(0, 300))


def test_time_feature_is_the_elapsed_fraction_and_resets(paper_yaml):
    """``observation.time`` appends slot / horizon after the positions (still in the bounded
    prefix), and a reset environment starts again from 0."""
    base = Simulator(load_scenario(paper_yaml, ["world.horizon_slots=4"]), num_envs=2)
    sim = Simulator(
        load_scenario(paper_yaml, ["world.horizon_slots=4", "observation.time=true"]), num_envs=2
    )
    assert sim.obs_dim == base.obs_dim + 1
    assert sim.observer.bounded_dim == base.observer.bounded_dim + 1
    col = base.observer.bounded_dim  # the time sits right after the bounded entries
    seen = [sim.observations()[:, 0, col].tolist()]
    for _ in range(3):
        sim.step(torch.zeros(2, 1, 2))
        seen.append(sim.observations()[:, 0, col].tolist())
    assert seen == [[0.0, 0.0], [0.25, 0.25], [0.5, 0.5], [0.75, 0.75]]
    sim.reset(torch.tensor([True, False]))
    assert sim.observations()[:, 0, col].tolist() == [0.0, 0.75]


def test_zero_residual_policy_is_greedy_far_with_three_uavs(zero_policy):
    """multi_uav.yaml as shipped: each UAV's zero correction is the look-ahead's move for that
    UAV (``greedy_far``: the shipped map pursues its best candidate), and not greedy's."""
    from pathlib import Path

    multi = Path(__file__).resolve().parents[1] / "scenarios" / "multi_uav.yaml"
    sc = load_scenario(multi, ["world.horizon_slots=4"])
    assert sc.action.mode == "residual"
    trace = {p: fly(sc, p, 2, 3) for p in ("greedy_far", "greedy")}
    trace["ppo"] = fly(sc, "ppo", 2, 3, policy_path=str(zero_policy))
    torch.testing.assert_close(trace["ppo"], trace["greedy_far"])
    assert float((trace["greedy_far"][-1] - trace["greedy_far"][0]).norm(dim=-1).max()) > 1.0
    assert float((trace["greedy_far"] - trace["greedy"]).abs().max()) > 1.0


def test_correction_weight_charges_the_squared_correction_in_training_only(paper_yaml):
    """``train.correction_weight`` subtracts w * ||a||^2 (a clipped to the unit disc) from the
    rsl-rl view's rewards in residual mode, leaves the world (and so evaluation) untouched, and
    does nothing in displacement mode."""
    from aeronet.envs.vec import AeroNetVecEnv

    resid = [*SHORT, "action.mode=residual", "observation.lookahead.enabled=true"]
    act = torch.tensor([[0.3, -0.4], [3.0, 4.0]])  # norms 0.5 and 5 (clipped to 1)
    out = {}
    for name, extra in (
        ("plain", resid),
        ("charged", [*resid, "train.correction_weight=0.1"]),
        ("displacement", [*SHORT, "action.mode=displacement", "train.correction_weight=0.1"]),
        ("displacement_plain", [*SHORT, "action.mode=displacement"]),
    ):
        sc = load_scenario(paper_yaml, extra)
        vec = AeroNetVecEnv(Simulator(sc, num_envs=2), correction_weight=sc.train.correction_weight)
        vec.sim.reset(seeds=torch.tensor([5, 6]))
        vec._refresh()
        _, rew, _, _ = vec.step(act.clone())
        out[name] = (rew, vec.sim.uav_xy_m.clone())
    torch.testing.assert_close(out["charged"][1], out["plain"][1])  # same flight
    torch.testing.assert_close(out["plain"][0] - out["charged"][0], torch.tensor([0.025, 0.1]))
    torch.testing.assert_close(out["displacement"][0], out["displacement_plain"][0])


def test_blocked_is_each_candidates_own_chord_through_a_tall_building(paper_yaml):
    """``blocked[e, u, c]``: the chord from UAV u's position (off the diagonal, so x and y
    cannot be mixed up) to its candidate c crosses a building at least as tall as H (shapely)."""
    import shapely
    from shapely.geometry import LineString, box

    tower = (128.0, 160.0, 140.0, 185.0)
    sim = Simulator.from_scenario(
        paper_yaml,
        2,
        [
            *SHORT,
            f"city={{name: explicit, params: {{buildings: [{{rect: {list(tower)}, height_m: 150}}]}}}}",
        ],
    )
    start = torch.tensor([[[120.0, 170.0]], [[60.0, 240.0]]])
    sim.uav_xy_m.copy_(start)
    offsets = candidate_offsets(8, (0.5, 1.0), sim.step_max_m, sim.dtype, sim.device)
    _, blocked = Lookahead(sim, offsets).scores()
    for e in range(2):
        for c in range(offsets.shape[0]):
            a = start[e, 0].double().numpy()
            chord = LineString([a, a + offsets[c].double().numpy()]) if c else shapely.Point(a)
            assert bool(blocked[e, 0, c]) == shapely.intersects(chord, box(*tower)), (e, c)
    assert bool(blocked[0].any()) and not bool(blocked[1].any())


def test_map_features_give_blocked_candidates_the_worst_open_value():
    """Hand-built scores: each moving candidate's score minus hovering's; a blocked one takes
    the worst unblocked value of its row (never above 0), a row with every move blocked is 0."""
    look = Lookahead.__new__(Lookahead)  # map_features reads only its arguments
    score = torch.tensor([[[1.0, 1.5, 0.2, 3.0, 0.9]], [[1.0, 0.4, 2.0, 0.7, 3.0]], [[1.0] * 5]])
    blocked = torch.tensor(
        [[[False, False, True, False, True]], [[False, False, True, False, False]], [[True] * 5]]
    )
    got = look.map_features(score, blocked)
    want = torch.tensor([[[0.5, 0.0, 2.0, 0.0]], [[-0.6, -0.6, -0.3, 2.0]], [[0.0] * 4]])
    torch.testing.assert_close(got, want)
