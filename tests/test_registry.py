"""Plugin registries: lazy entry-point discovery, clear errors for unknown and duplicate names."""

from __future__ import annotations

import sys
import textwrap

import pytest

from aeronet.config import load_scenario
from aeronet.errors import RegistryError
from aeronet.registry import KINDS, Registry, registry


@pytest.fixture
def fake_distribution(tmp_path, monkeypatch):
    """A test distribution on sys.path declaring a reward plugin by entry point."""
    pkg = tmp_path / "aeronet_fake_plugin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        textwrap.dedent(
            """
            import torch
            from aeronet.interfaces import PluginParams

            LOADED = True

            class ConstantReward:
                class Params(PluginParams):
                    value: float = 1.0

                def __init__(self, params=None, ctx=None):
                    self.params = params or self.Params()

                def __call__(self, outcome):
                    return torch.full(outcome.feasible.shape, self.params.value)

                def terminates(self, outcome):
                    return torch.zeros(outcome.feasible.shape[0], dtype=torch.bool)
            """
        )
    )
    dist = tmp_path / "aeronet_fake_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: aeronet-fake-plugin\nVersion: 0.1\n"
    )
    (dist / "entry_points.txt").write_text(
        "[aeronet.reward]\nconstant = aeronet_fake_plugin:ConstantReward\n"
        "[aeronet.agent]\nnothing = aeronet_fake_plugin:DoesNotExist\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("aeronet_fake_plugin", None)
    registry("reward").rescan()
    registry("planner").rescan()
    yield
    sys.modules.pop("aeronet_fake_plugin", None)
    monkeypatch.undo()
    registry("reward").rescan()
    registry("planner").rescan()


def test_every_kind_has_a_registry():
    for kind in KINDS:
        assert registry(kind).kind == kind
    assert registry("agent") is registry("planner")
    with pytest.raises(RegistryError, match="unknown plugin kind"):
        registry("weather")


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(RegistryError) as info:
        registry("allocator").get("nope")
    assert "nope" in str(info.value) and "qos_heuristic" in str(info.value)


def test_duplicate_names_fail():
    r = Registry("reward")
    r.register("mine", object)
    with pytest.raises(RegistryError, match="duplicate"):
        r.register("mine", object)
    with pytest.raises(RegistryError, match="duplicate"):
        registry("reward").register("paper", object)  # clashes with the built-in


def test_entry_point_plugin_is_found_lazily_and_used_from_yaml(fake_distribution, paper_yaml):
    assert "constant" in registry("reward").names()
    assert "entry point" in registry("reward").origin("constant")
    assert "aeronet_fake_plugin" not in sys.modules  # listed, not imported
    s = load_scenario(paper_yaml, ["reward.name=constant", "reward.params={value: 2.5}"])
    assert s.reward.name == "constant"
    cls = registry("reward").get("constant")
    assert "aeronet_fake_plugin" in sys.modules
    assert cls.Params.model_validate(s.reward.params).value == 2.5


def test_agent_alias_group_and_broken_entry_point(fake_distribution):
    assert "nothing" in registry("planner").names()
    with pytest.raises(RegistryError, match="could not be loaded"):
        registry("planner").get("nothing")


def test_runtime_registration_and_unregister():
    r = registry("reward")

    @r.register("tmp_reward_for_test")
    class Tmp:
        pass

    try:
        assert r.get("tmp_reward_for_test") is Tmp
        assert r.origin("tmp_reward_for_test") == "runtime"
    finally:
        r.unregister("tmp_reward_for_test")
    assert "tmp_reward_for_test" not in r.names()


def test_build_resolves_validates_constructs_and_keeps_typed_params():
    from aeronet.config import PluginSpec
    from aeronet.errors import PluginParamsError
    from aeronet.testing.fixtures import standard_context

    ctx = standard_context()
    rule = registry("membership").build(PluginSpec(name="fixed", params={"radius_m": 5.0}), ctx)
    assert type(rule).__name__ == "FixedMembership"
    assert isinstance(rule.params, rule.Params) and rule.params.radius_m == 5.0
    # a bare name builds with the defaults; keyword overrides replace the spec's params
    assert registry("allocator").build("equal", ctx).params == registry("allocator").params("equal")
    rule = registry("membership").build("fixed", ctx, radius_m=None)
    assert rule.params.radius_m is None
    with pytest.raises(PluginParamsError, match=r"params.radius: unknown key 'radius'"):
        registry("membership").build(PluginSpec(name="fixed", params={"radius": 1.0}), ctx)
    with pytest.raises(RegistryError, match="unknown study type 'nope'"):
        registry("study").build("nope")


def test_studies_are_a_plugin_kind():
    from aeronet.config import StudySpec

    study = registry("study").build(StudySpec(type="trajectories", params={"num_seeds": 3}))
    assert study.params.num_seeds == 3
