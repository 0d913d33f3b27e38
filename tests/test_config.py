"""Scenario validation: every bad input fails before anything runs, naming the key."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from aeronet.config import load_scenario, read_yaml
from aeronet.errors import ConfigError
from tests.conftest import require_plugin_package


def bad(paper_yaml, *overrides: str) -> str:
    with pytest.raises(ConfigError) as info:
        load_scenario(paper_yaml, list(overrides))
    return str(info.value)


def test_paper_scenario_holds_the_paper_constants(paper_yaml):
    s = load_scenario(paper_yaml)
    assert s.world.area_m == (300.0, 300.0)
    assert s.world.dt_s == 1.0 and s.world.horizon_slots == 120
    assert (s.users.num_users, s.users.num_groups, s.users.group_size) == (22, 3, 4)
    assert s.users.num_individuals == 10
    assert s.uav.altitude_m == 100.0 and s.uav.speed_max_mps == 16.0
    assert s.channel.noise_psd_dbm_per_hz == -170.0
    assert s.channel.model.params == {
        "beta0_db": -50.0,
        "alpha_los": 2.2,
        "alpha_nlos": 3.5,
        "kappa_db": 10.0,
    }
    a = s.allocation
    assert (a.rate_min_bps, a.power_max_w, a.bandwidth_max_hz, a.fronthaul_bps) == (
        1e6,
        2.0,
        20e6,
        500e6,
    )
    mob = s.users.mobility.params
    assert mob["speed_max_mps"] == 2.0
    assert mob["membership"]["params"] == {"radius_m": 20.0, "p_join": 0.5, "p_leave": 0.5}
    assert abs(s.channel.noise_psd_w_per_hz - 1e-20) < 1e-30


def test_config_is_frozen(paper_yaml):
    s = load_scenario(paper_yaml)
    with pytest.raises(ValidationError):
        s.uav.altitude_m = 5.0  # type: ignore[misc]


def test_unknown_key_names_it_and_the_known_ones(paper_yaml):
    msg = bad(paper_yaml, "channel.kapa_db=3")
    assert "channel.kapa_db" in msg and "unknown key" in msg
    assert "noise_psd_dbm_per_hz" in msg and "csi" in msg  # the known keys are listed
    msg = bad(paper_yaml, "channel.model.params.kapa_db=3")
    assert "channel.model.params.kapa_db: unknown key" in msg and "kappa_db" in msg


@pytest.mark.parametrize("key", ["beta0_db", "alpha_los", "alpha_nlos", "kappa_db"])
def test_moved_channel_key_says_where_it_went(paper_yaml, key):
    msg = bad(paper_yaml, f"channel.{key}=3")
    assert f"channel.{key} moved to channel.model.params.{key}" in msg
    assert len(msg.splitlines()) == 1


def test_rician_keys_are_rejected_by_another_channel_plugin(paper_yaml):
    require_plugin_package("aeronet-propagation-3gpp")
    msg = bad(paper_yaml, "channel.model.name=tr36777_uma")
    assert "channel.model.params.kappa_db: unknown key 'kappa_db'" in msg


def test_unknown_top_level_key(paper_yaml):
    msg = bad(paper_yaml, "wrld.dt_s=2")
    assert "wrld" in msg and "world" in msg


def test_wrong_type(paper_yaml):
    msg = bad(paper_yaml, "uav.altitude_m=high")
    assert "uav.altitude_m" in msg and "high" in msg


def test_negative_bandwidth(paper_yaml):
    msg = bad(paper_yaml, "allocation.bandwidth_max_hz=-1")
    assert "allocation.bandwidth_max_hz" in msg and "greater than 0" in msg


def test_groups_larger_than_the_user_count(paper_yaml):
    msg = bad(paper_yaml, "users.num_users=10", "users.group_size=5")
    assert "num_groups * group_size" in msg and "num_users = 10" in msg


def test_unknown_plugin_lists_known_names(paper_yaml):
    msg = bad(paper_yaml, "allocation.allocator.name=magic")
    assert "allocation.allocator.name" in msg and "magic" in msg
    assert "qos_heuristic" in msg and "exact" in msg


def test_bad_plugin_param_is_checked_against_the_plugin(paper_yaml):
    msg = bad(paper_yaml, "reward.params.qos_weight=-3")
    assert "reward.params.qos_weight" in msg


def test_unknown_plugin_param(paper_yaml):
    msg = bad(paper_yaml, "reward.params.lambda=3")
    assert "reward.params.lambda" in msg and "qos_weight" in msg


def test_bad_device_and_dtype(paper_yaml):
    assert "device" in bad(paper_yaml, "device=tpu")
    assert "dtype" in bad(paper_yaml, "dtype=float16")


def test_override_syntax_errors(paper_yaml):
    assert "KEY=VALUE" in bad(paper_yaml, "uav.altitude_m")
    assert "not a section" in bad(paper_yaml, "uav.altitude_m.x=1")


def test_override_goes_through_validation(paper_yaml):
    s = load_scenario(paper_yaml, ["channel.model.params.kappa_db=6", "uav.altitude_m=150"])
    assert s.channel.model.params["kappa_db"] == 6.0 and s.uav.altitude_m == 150.0
    assert load_scenario(paper_yaml).channel.model.params["kappa_db"] == 10.0  # file untouched


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_scenario(tmp_path / "nope.yaml")
    p = tmp_path / "broken.yaml"
    p.write_text("world: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(p)
    p.write_text("- a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_scenario(p)


def test_config_hash_is_stable_and_sensitive(paper_yaml):
    a, b = load_scenario(paper_yaml), load_scenario(paper_yaml)
    assert a.config_hash() == b.config_hash()
    c = load_scenario(paper_yaml, ["uav.altitude_m=120"])
    assert a.config_hash() != c.config_hash()


def test_raw_yaml_round_trip(paper_yaml):
    data = read_yaml(paper_yaml)
    s = load_scenario(data)
    assert load_scenario(s.to_dict()) == s


def test_scenario_splits_into_world_and_run(paper_yaml):
    from aeronet.config import RunConfig, WorldScenario

    s = load_scenario(paper_yaml)
    world, run = s.world_scenario(), s.run_config()
    assert type(world) is WorldScenario and isinstance(run, RunConfig)
    assert set(WorldScenario.model_fields) | set(RunConfig.model_fields) == set(
        type(s).model_fields
    )
    assert not set(WorldScenario.model_fields) & set(RunConfig.model_fields)
    assert {"train", "evaluation", "studies"} == set(RunConfig.model_fields)
    assert world.channel == s.channel and run.train == s.train
    assert world.world_scenario() is world
    assert "train" not in world.to_dict()
