"""The two plugin packages under plugins/: discovered by entry point, used by name in a scenario.

They must be pip-installed for entry points to exist (``.ci/run`` installs both with
``pip install -e``); a test skips, saying so, only when its distribution is not installed.
Stepping the simulator additionally needs the scenario's built-in plugins; while one of them is
not written yet the test skips with the loader's message.
"""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

import pytest
import torch

from aeronet.config import load_scenario
from aeronet.core.simulator import Simulator
from aeronet.errors import ConfigError
from aeronet.registry import registry
from tests.conftest import require_plugin_package

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.yaml"

MOBILITY = "aeronet-mobility-extra"
PROPAGATION = "aeronet-propagation-3gpp"
ENTRY_POINTS = [
    (
        MOBILITY,
        "mobility",
        "random_waypoint",
        "aeronet_mobility_extra.random_waypoint:RandomWaypoint",
    ),
    (MOBILITY, "mobility", "gauss_markov", "aeronet_mobility_extra.gauss_markov:GaussMarkov"),
    (PROPAGATION, "los", "tr36777_uma", "aeronet_propagation_3gpp.los:Tr36777UmaLoS"),
    (PROPAGATION, "los", "tr36777_umi", "aeronet_propagation_3gpp.los:Tr36777UmiLoS"),
    (PROPAGATION, "channel", "tr36777_uma", "aeronet_propagation_3gpp.channel:Tr36777UmaChannel"),
    (PROPAGATION, "channel", "tr36777_umi", "aeronet_propagation_3gpp.channel:Tr36777UmiChannel"),
]


def require(dist: str) -> None:
    require_plugin_package(dist)


@pytest.mark.parametrize(
    ("dist", "kind", "name", "target"),
    ENTRY_POINTS,
    ids=[f"{k}:{n}" for _, k, n, _ in ENTRY_POINTS],
)
def test_discovered_by_entry_point(dist: str, kind: str, name: str, target: str) -> None:
    require(dist)
    eps = [ep for ep in metadata.entry_points(group=f"aeronet.{kind}") if ep.name == name]
    assert [ep.value for ep in eps] == [target], f"entry point aeronet.{kind}:{name} of {dist}"
    reg = registry(kind)
    assert name in reg.names()
    assert reg.origin(name) == f"entry point aeronet.{kind} ({dist})"
    assert reg.target(name) == target
    cls = reg.get(name)
    assert f"{cls.__module__}:{cls.__qualname__}" == target
    cls.Params()  # the defaults validate


def test_random_waypoint_by_name_in_a_scenario() -> None:
    require(MOBILITY)
    scn = load_scenario(PAPER, ["users.mobility.name=random_waypoint", "users.mobility.params={}"])
    assert scn.users.mobility.name == "random_waypoint"
    sim = Simulator(scn, num_envs=2)
    from aeronet_mobility_extra.random_waypoint import RandomWaypoint

    assert isinstance(sim.mobility, RandomWaypoint)
    start = sim.mob.user_xy_m.clone()
    for _ in range(4):
        result = sim.step(torch.zeros((2, sim.num_uavs, 2)))
        assert torch.isfinite(result.reward).all()
    assert bool((sim.mob.user_group == -1).all())  # groups are ignored by this model
    assert not torch.equal(sim.mob.user_xy_m, start)  # users walked


def test_gauss_markov_and_tr36777_by_name_in_a_scenario() -> None:
    require(MOBILITY)
    require(PROPAGATION)
    scn = load_scenario(
        PAPER,
        [
            "users.mobility.name=gauss_markov",
            "users.mobility.params={alpha: 0.9}",
            "channel.los.name=tr36777_uma",
            "channel.model.name=tr36777_uma",
            "channel.model.params={fc_ghz: 2.0}",
            # The robustness study varies rician_rayleigh's alpha_nlos: not this channel's key.
            "studies={}",
        ],
    )
    sim = Simulator(scn, num_envs=2)
    for _ in range(3):
        result = sim.step(torch.zeros((2, sim.num_uavs, 2)))
        assert torch.isfinite(result.reward).all()
    gain = sim.record.pathloss_gain
    assert bool(((gain > 0) & (gain < 1e-6)).all())  # ~80-110 dB at 100 m altitude
    # UMa-AV at h = 100 m: LoS certain within d1 = 220 m and P_LoS > 0.9 to the far corner
    assert sim.record.los.dtype == torch.bool
    assert float(sim.record.los.float().mean()) > 0.7


def test_plugin_params_are_validated_in_the_scenario() -> None:
    require(MOBILITY)
    with pytest.raises(ConfigError) as info:
        load_scenario(
            PAPER, ["users.mobility.name=random_waypoint", "users.mobility.params={bogus: 1}"]
        )
    msg = str(info.value)
    assert "users.mobility.params.bogus: unknown key 'bogus'; known keys:" in msg
    assert "speed_max_mps" in msg
    with pytest.raises(ConfigError, match=r"speed_min_mps = 3\.0 exceeds speed_max_mps"):
        load_scenario(
            PAPER,
            [
                "users.mobility.name=random_waypoint",
                "users.mobility.params={speed_min_mps: 3, speed_max_mps: 1}",
            ],
        )


@pytest.mark.parametrize(
    ("override", "location", "kind"),
    [
        ("users.mobility.name=no_such_mobility", "users.mobility.name", "mobility"),
        ("channel.los.name=no_such_los", "channel.los.name", "los"),
        ("channel.model.name=no_such_channel", "channel.model.name", "channel"),
    ],
)
def test_unregistered_plugin_is_a_clear_error(override: str, location: str, kind: str) -> None:
    bad = override.split("=")[1]
    with pytest.raises(ConfigError) as info:
        load_scenario(PAPER, [override])
    msg = str(info.value)
    assert f"{location}: unknown {kind} plugin {bad!r}; known: " in msg
    known = msg.split(f"unknown {kind} plugin {bad!r}; known: ")[1].splitlines()[0]
    for name in registry(kind).names():
        assert name in known  # built-ins and installed entry points are all listed


# ----------------------------------------------------------------------------------------
# python -m aeronet.plugins
# ----------------------------------------------------------------------------------------
def test_listing_shows_origin_target_and_params(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from aeronet.plugins import main

    require(MOBILITY)
    assert main(["list", "--kind", "mobility", "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)["mobility"]
    rwp = next(p for p in listing if p["name"] == "random_waypoint")
    assert rwp["origin"] == f"entry point aeronet.mobility ({MOBILITY})"
    assert rwp["target"] == "aeronet_mobility_extra.random_waypoint:RandomWaypoint"
    speed = next(r for r in rwp["params"] if r["name"] == "speed_min_mps")
    assert (
        speed["type"] == "float" and speed["default"] == 0.5 and speed["constraints"] == {"gt": 0.0}
    )
    assert "[m/s]" in speed["description"]
    assert main(["--kind", "mobility"]) == 0  # `list` is the default command
    text = capsys.readouterr().out
    assert "random_waypoint  [entry point aeronet.mobility (aeronet-mobility-extra)]" in text


def test_listing_survives_a_plugin_that_does_not_import(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from aeronet.plugins import main

    reg = registry("los")
    reg.register("broken_for_listing", "aeronet_no_such_module:Nothing")
    try:
        assert main(["list", "--kind", "los", "--json"]) == 0
        listing = json.loads(capsys.readouterr().out)["los"]
        broken = next(p for p in listing if p["name"] == "broken_for_listing")
        assert "No module named 'aeronet_no_such_module'" in broken["error"]
        assert any("params" in p for p in listing if p["name"] != "broken_for_listing")
        assert main(["list", "--no-params"]) == 0  # imports nothing
        assert "broken_for_listing  [runtime]" in capsys.readouterr().out
    finally:
        reg.unregister("broken_for_listing")


def test_check_command(capsys: pytest.CaptureFixture[str]) -> None:
    from aeronet.plugins import main

    require(PROPAGATION)
    require(MOBILITY)
    assert main(["check", "los", "tr36777_uma"]) == 0
    assert "OK: los plugin 'tr36777_uma'" in capsys.readouterr().out
    assert main(["check", "los", "no_such_los"]) == 2
    assert "unknown los plugin 'no_such_los'" in capsys.readouterr().err
    assert main(["check", "mobility", "random_waypoint", "--params", '{"speed_min_mps": -1}']) == 1
    assert "failed [params-defaults]" in capsys.readouterr().err
