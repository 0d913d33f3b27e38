"""Join/leave rules (``membership`` plugins) on synthetic inputs, and their configuration."""

from __future__ import annotations

import math

import pytest
import torch
import yaml
from pydantic import ValidationError

from aeronet.core.rng import BatchedRNG
from aeronet.mobility.hybrid import HybridRpgm
from aeronet.mobility.membership import (
    DistanceProbabilistic,
    FixedMembership,
    MembershipRule,
    MembershipSpec,
)
from aeronet.registry import registry


def _rng(num_envs: int, seed: int = 0) -> BatchedRNG:
    rng = BatchedRNG(num_envs)
    rng.reseed(torch.arange(num_envs, dtype=torch.int64) + 1000 * seed)
    return rng


def _binomial_ok(hits: int, trials: int, p: float, sigmas: float = 4.5) -> bool:
    return abs(hits - p * trials) <= sigmas * math.sqrt(trials * p * (1 - p)) + 1


def test_registry_names() -> None:
    assert registry("membership").get("distance_probabilistic") is DistanceProbabilistic
    assert registry("membership").get("fixed") is FixedMembership
    assert registry("mobility").get("hybrid_rpgm") is HybridRpgm
    rule = DistanceProbabilistic(DistanceProbabilistic.Params())
    assert isinstance(rule, MembershipRule)


def test_detach_leaves_only_beyond_radius_with_p_leave() -> None:
    e, k, radius, p_leave = 400, 30, 20.0, 0.3
    rule = DistanceProbabilistic(DistanceProbabilistic.Params(radius_m=radius, p_leave=p_leave))
    gen = torch.Generator().manual_seed(0)
    group = torch.randint(-1, 3, (e, k), generator=gen)
    offset = (torch.rand((e, k, 2), generator=gen) - 0.5) * 60
    dist = offset.norm(dim=-1)
    new_group, new_offset, left = rule.detach(group, offset, _rng(e))
    member, beyond = group >= 0, (group >= 0) & (dist > radius)
    assert not bool((left & ~beyond).any())
    assert torch.equal(new_group[left], torch.full_like(new_group[left], -1))
    assert torch.equal(new_group[~left], group[~left])
    assert _binomial_ok(int(left.sum()), int(beyond.sum()), p_leave)
    pulled = beyond & ~left
    torch.testing.assert_close(
        new_offset[pulled].norm(dim=-1), torch.full_like(dist[pulled], radius)
    )
    cos = (new_offset[pulled] * offset[pulled]).sum(-1) / (dist[pulled] * radius)
    torch.testing.assert_close(cos, torch.ones_like(cos))  # pulled straight back
    kept = member & ~beyond
    assert torch.equal(new_offset[kept], offset[kept])


def test_attach_joins_eligible_individuals_to_nearest_group_with_p_join() -> None:
    e, k, g, radius, p_join = 500, 20, 3, 20.0, 0.7
    rule = DistanceProbabilistic(DistanceProbabilistic.Params(radius_m=radius, p_join=p_join))
    gen = torch.Generator().manual_seed(1)
    rp = torch.rand((e, g, 2), generator=gen) * 100
    xy = torch.rand((e, k, 2), generator=gen) * 100
    group = torch.randint(-1, g, (e, k), generator=gen)
    eligible = torch.rand((e, k), generator=gen) < 0.8
    new_group, joined = rule.attach(xy, group, rp, eligible, _rng(e))
    dist = (xy[:, :, None, :] - rp[:, None, :, :]).norm(dim=-1)
    near = dist.min(-1).values <= radius
    candidates = eligible & (group < 0) & near
    assert not bool((joined & ~candidates).any())
    assert torch.equal(new_group[joined], dist.argmin(-1)[joined])
    assert torch.equal(new_group[~joined], group[~joined])
    assert _binomial_ok(int(joined.sum()), int(candidates.sum()), p_join)


def test_probability_edges() -> None:
    e, k = 8, 10
    offset = torch.full((e, k, 2), 30.0)
    group = torch.zeros((e, k), dtype=torch.int64)
    never = DistanceProbabilistic(DistanceProbabilistic.Params(p_leave=0.0))
    always = DistanceProbabilistic(DistanceProbabilistic.Params(p_leave=1.0))
    assert not never.detach(group, offset, _rng(e))[2].any()
    assert always.detach(group, offset, _rng(e))[2].all()


def test_fixed_membership() -> None:
    e, k = 4, 6
    group = torch.tensor([[0, 0, 1, 1, -1, -1]]).expand(e, k)
    offset = torch.full((e, k, 2), 30.0)
    rule = FixedMembership(FixedMembership.Params(radius_m=10.0))
    g2, off2, left = rule.detach(group, offset, _rng(e))
    assert torch.equal(g2, group) and not left.any()
    torch.testing.assert_close(off2[:, :4].norm(dim=-1), torch.full((e, 4), 10.0))
    assert torch.equal(off2[:, 4:], offset[:, 4:])
    free = FixedMembership(FixedMembership.Params(radius_m=None))
    assert torch.equal(free.detach(group, offset, _rng(e))[1], offset)
    g3, joined = rule.attach(offset, group, torch.zeros((e, 2, 2)), torch.ones_like(left), _rng(e))
    assert torch.equal(g3, group) and not joined.any()


def test_params_bounds() -> None:
    with pytest.raises(ValidationError):
        DistanceProbabilistic.Params(p_join=1.5)
    with pytest.raises(ValidationError):
        DistanceProbabilistic.Params(radius_m=-1)
    with pytest.raises(ValidationError):
        DistanceProbabilistic.Params(p_joins=0.5)


def test_membership_spec_validation() -> None:
    assert isinstance(MembershipSpec().validated(), DistanceProbabilistic.Params)
    with pytest.raises(ValidationError, match="known: distance_probabilistic, fixed"):
        MembershipSpec(name="nope")
    with pytest.raises(ValidationError, match=r"p_joins.*known keys: p_join, p_leave, radius_m"):
        MembershipSpec(params={"p_joins": 0.5})
    with pytest.raises(ValidationError, match="p_leave"):
        HybridRpgm.Params.model_validate({"membership": {"params": {"p_leave": 2}}})
    p = HybridRpgm.Params.model_validate({"membership": {"name": "fixed", "params": {}}})
    assert isinstance(p.membership.validated(), FixedMembership.Params)


def test_paper_yaml_mobility_params_validate(paper_yaml) -> None:
    spec = yaml.safe_load(paper_yaml.read_text())["users"]["mobility"]
    assert spec["name"] == "hybrid_rpgm"
    p = HybridRpgm.Params.model_validate(spec["params"])
    assert p.speed_max_mps == 2.0 and p.deviation == "random_walk"
    m = p.membership.validated()
    assert (m.radius_m, m.p_join, m.p_leave) == (20.0, 0.5, 0.5)
    with pytest.raises(ValidationError, match="deviation"):
        HybridRpgm.Params.model_validate({**spec["params"], "deviation": "brownian"})
    with pytest.raises(ValidationError):
        HybridRpgm.Params.model_validate({**spec["params"], "speed_max": 2.0})


def test_exactly_at_d_g_is_inside() -> None:
    """``d_g`` is inclusive: a member exactly at ``d_g`` from its RP does not "exceed" it (no
    leave, no pull, even with p_leave = 1), an individual exactly at ``d_g`` is "within" it
    (joins with p_join = 1). 20^2 = 400 is exact in float32."""
    rule = DistanceProbabilistic(
        DistanceProbabilistic.Params(radius_m=20.0, p_leave=1.0, p_join=1.0)
    )
    group = torch.tensor([[0, 0, 1]])
    offset = torch.tensor([[[20.0, 0.0], [0.0, -20.0], [12.0, 16.01]]])
    g2, off2, left = rule.detach(group, offset, _rng(1))
    assert left.tolist() == [[False, False, True]]
    assert g2.tolist() == [[0, 0, -1]]
    assert torch.equal(off2[0, :2], offset[0, :2])
    rp = torch.tensor([[[0.0, 0.0], [100.0, 100.0]]])
    xy = torch.tensor([[[20.0, 0.0], [100.0, 120.0], [0.0, 20.01]]])
    ind = torch.full((1, 3), -1)
    g3, joined = rule.attach(xy, ind, rp, torch.ones((1, 3), dtype=torch.bool), _rng(1))
    assert joined.tolist() == [[True, True, False]] and g3.tolist() == [[0, 1, -1]]


def test_pull_back_onto_a_circle_smaller_than_a_metre() -> None:
    """The projection onto the ``d_g`` circle is exact for any radius (here 0.5 m)."""
    rule = FixedMembership(FixedMembership.Params(radius_m=0.5))
    group = torch.zeros((1, 3), dtype=torch.int64)
    offset = torch.tensor([[[0.6, 0.0], [0.0, -0.8], [0.3, 0.4]]], dtype=torch.float64)
    _, off2, _ = rule.detach(group, offset, _rng(1))
    want = torch.tensor([[[0.5, 0.0], [0.0, -0.5], [0.3, 0.4]]], dtype=torch.float64)
    torch.testing.assert_close(off2, want, rtol=0, atol=1e-12)


def test_flags_are_bool_and_plugins_get_their_context() -> None:
    """The rules' ``left`` / ``joined`` are bool (E, K) (the protocol), and the registry builds
    each rule with the context it is given."""
    from aeronet.interfaces import BuildContext, UserLayout, WorldSpec

    world = WorldSpec((100.0, 100.0), 1.0, 10, 100.0, 1, UserLayout(1, 2, 1))
    ctx = BuildContext(world=world)
    group = torch.tensor([[0, 0, -1]])
    offset = torch.full((1, 3, 2), 30.0)
    rp = torch.zeros((1, 1, 2))
    for name in ("distance_probabilistic", "fixed"):
        rule = MembershipSpec(name=name, params={}).build(ctx)
        assert rule.ctx is ctx
        _, _, left = rule.detach(group, offset, _rng(1))
        _, joined = rule.attach(offset, group, rp, torch.ones((1, 3), dtype=torch.bool), _rng(1))
        assert left.dtype == joined.dtype == torch.bool
        assert left.shape == joined.shape == (1, 3)
