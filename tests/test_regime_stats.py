"""Figs. 6/7 statistics over feasible slots (SPEC section 6), the paper's termination rule and
the infeasible share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aeronet.config import load_scenario
from aeronet.experiments import timeseries
from aeronet.experiments.studies import StudyContext
from tests.conftest import require_plugin_package

ROOT = Path(__file__).resolve().parents[1]


def _ctx(tmp_path: Path) -> StudyContext:
    return StudyContext(scenario=load_scenario(ROOT / "scenarios/paper.yaml"), out_dir=tmp_path)


def _cells(total: np.ndarray, feasible: np.ndarray) -> list[dict]:
    return [
        {"series": {"sum_rate_mbps": t.tolist(), "feasible": f.astype(float).tolist()}}
        for t, f in zip(total, feasible)
    ]


def test_stats_over_feasible_slots(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    total = 100.0 + rng.standard_normal((2, 20))
    feasible = np.ones((2, 20), bool)
    # seed 0: infeasible slots at the floor (19 Mbps) in the window, and one before it
    feasible[0, [4, 12, 15]] = False
    total[0, [4, 12, 15]] = 19.0
    sweep = timeseries.sweep_of(_ctx(tmp_path), "t", "k", [1.0], [_cells(total, feasible)], 0.5)
    st = sweep.stats[0]
    # judged: feasible slots only (the floor slots are left out)
    w0, w1 = total[0, 10:][feasible[0, 10:]], total[1, 10:]
    assert st["std_within_mbps"] == pytest.approx((np.std(w0) + np.std(w1)) / 2)
    assert st["infeasible_share"] == pytest.approx(2 / 20)
    assert st["counted_slot_share"] == pytest.approx(18 / 20)
    # all slots: the floor slots inflate the fluctuation
    assert st["std_within_mbps_all"] > 10 * st["std_within_mbps"]
    # the paper's rule: seed 0 ended at slot 4, before the window; only seed 1 counts
    assert st["std_within_mbps_terminated"] == pytest.approx(np.std(w1))
    assert st["ended_share"] == pytest.approx(0.5)
    claim = timeseries.trend_claim(
        "Fig. 7",
        "x",
        timeseries.Sweep("k", [1.0, 2.0], sweep.series * 2, 1.0, 0.5, [st, st]),
        "cv_within",
        1,
        "K",
        _ctx(tmp_path),
    )
    assert "over feasible slots" in claim.measured and "infeasible share" in claim.measured
    assert "paper's rule" in claim.measured


def test_all_infeasible_value_gives_nan_not_error(tmp_path: Path) -> None:
    total = np.full((2, 10), 19.0)
    feasible = np.zeros((2, 10), bool)
    sweep = timeseries.sweep_of(_ctx(tmp_path), "t", "k", [1.0], [_cells(total, feasible)], 0.5)
    st = sweep.stats[0]
    assert np.isnan(st["cv_within"]) and st["infeasible_share"] == 1.0
    assert st["cv_within_all"] == 0.0


def test_robustness_names_the_regimes_where_a_result_holds() -> None:
    from aeronet.experiments.robustness import _where

    assert _where({"mean": True, "statistical": True}) == (
        "reproduced",
        "holds in every regime (mean, statistical)",
    )
    verdict, reason = _where({"mean": True, "statistical": False, "instantaneous": False})
    assert verdict == "partly" and reason.startswith("holds only in mean;")
    assert "not in statistical, instantaneous" in reason
    assert _where({"mean": False})[0] == "not reproduced"


def test_robustness_rejects_a_bad_regime_override() -> None:
    from aeronet.config import ConfigError

    with pytest.raises((ConfigError, ValueError), match=r"regime 'bad'.*alpha_nlos_typo"):
        load_scenario(
            ROOT / "scenarios/paper.yaml",
            ["studies.robustness.params.regimes.bad=[channel.model.params.alpha_nlos_typo=3]"],
        )


def test_spearman_leaves_nan_out() -> None:
    from aeronet.experiments.plotting import spearman

    # a NaN (no feasible slot at that value) must not be ranked as the largest value
    assert spearman([1, 2, 3, 4], [0.3, 0.2, 0.1, float("nan")]) == pytest.approx(-1.0)
    assert np.isnan(spearman([1, 2], [0.3, float("nan")]))


def test_robustness_regime_of_another_channel_plugin_is_skipped_not_an_error() -> None:
    from aeronet.experiments.robustness import not_applicable

    paper = load_scenario(ROOT / "scenarios/paper.yaml")
    assert not_applicable(("channel.model.params.alpha_nlos=3.0",), paper) is None
    require_plugin_package("aeronet-propagation-3gpp")
    other = load_scenario(
        ROOT / "scenarios/paper.yaml",
        ["channel.model.name=tr36777_uma", "channel.model.params={fc_ghz: 2.0}"],
    )
    why = not_applicable(("channel.model.params.alpha_nlos=3.0",), other)
    assert why is not None and "tr36777_uma" in why
