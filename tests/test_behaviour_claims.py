"""The claim logic of Figs. 6 and 7 on synthetic sweeps whose verdict is known by hand.

Series alternate ``m + a, m - a`` so that, over the settled window, the within-episode
standard deviation is exactly ``a`` and the coefficient of variation ``a / m``: the ranks of
the swept value against the metric are fixed by construction, and so is Spearman's rho
(``1 - 6 sum d^2 / (n (n^2 - 1))``). The verdict rule is the documented one: ``reproduced`` if
``sign * rho >= 0.7``, ``partly`` if ``sign * rho > 0``, else ``not reproduced``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aeronet.config import Scenario, StudySpec, load_scenario
from aeronet.experiments import fig6, timeseries
from aeronet.experiments.studies import StudyContext, run_study
from tests.conftest import ROOT

K_VALUES = [20.0, 30.0, 40.0, 50.0]


def alternating(mean: float, amp: float, seeds: int = 3, slots: int = 40) -> np.ndarray:
    n = np.arange(slots)
    return np.tile(mean + amp * (-1.0) ** n, (seeds, 1))


def sweep_with_cv(cvs: list[float], mean: float = 50.0) -> timeseries.Sweep:
    series = [alternating(mean, cv * mean) for cv in cvs]
    stats = [timeseries.series_stats(s, 0.5) for s in series]
    return timeseries.Sweep("users.num_users", K_VALUES, series, 1.0, 0.5, stats)


def ctx(tmp_path: Path) -> StudyContext:
    return StudyContext(scenario=Scenario(), out_dir=tmp_path, log=lambda _m: None)


def test_synthetic_series_have_the_intended_statistics() -> None:
    st = timeseries.series_stats(alternating(80.0, 8.0), 0.5)
    assert st["mean_mbps"] == pytest.approx(80.0)
    assert st["std_within_mbps"] == pytest.approx(8.0)
    assert st["cv_within"] == pytest.approx(0.1)
    assert st["window_slots"] == 20


# CV by K -> rho (by hand) -> verdict of "a smaller K is smoother" (sign +1).
CASES = [
    ([0.01, 0.02, 0.03, 0.04], 1.0, "reproduced"),  # ranks 1 2 3 4
    ([0.02, 0.01, 0.03, 0.04], 0.8, "reproduced"),  # 2 1 3 4: sum d^2 = 2
    ([0.02, 0.01, 0.04, 0.03], 0.6, "partly"),  # 2 1 4 3: sum d^2 = 4
    ([0.03, 0.04, 0.01, 0.02], -0.6, "not reproduced"),  # 3 4 1 2: sum d^2 = 16
    ([0.04, 0.03, 0.02, 0.01], -1.0, "not reproduced"),  # smaller K is rougher
]


@pytest.mark.parametrize(("cvs", "rho", "verdict"), CASES)
def test_fig7_trend_claim_verdicts(tmp_path: Path, cvs, rho, verdict) -> None:
    claim = timeseries.trend_claim(
        "Fig. 7", "smaller K smoother", sweep_with_cv(cvs), "cv_within", +1, "K", ctx(tmp_path)
    )
    assert claim.verdict == verdict
    assert f"rho = {rho:+.2f}" in claim.measured


@pytest.mark.parametrize(("cvs", "rho", "verdict"), CASES)
def test_fig7_study_claims_from_its_sweep(tmp_path: Path, monkeypatch, cvs, rho, verdict) -> None:
    """The Fig. 7 study itself (its choice of metric, sign and label), on a synthetic sweep:
    the evaluation is replaced, the claim logic is not."""
    monkeypatch.setattr(timeseries, "sweep_of", lambda *a, **k: sweep_with_cv(cvs))

    sc = load_scenario(ROOT / "scenarios" / "paper.yaml")
    c = StudyContext(scenario=sc, out_dir=tmp_path, log=lambda _m: None)
    params = {"num_users": [int(k) for k in K_VALUES], "planner": "centroid", "num_seeds": 1}
    res = run_study("fig7", StudySpec(type="users_timeseries", params=params), c)
    assert [cl.verdict for cl in res.claims] == [verdict]
    assert f"rho = {rho:+.2f}" in res.claims[0].measured
    assert res.summary["K20_cv_within"] == pytest.approx(cvs[0])


@pytest.mark.parametrize(
    ("means", "verdict"),
    [
        ([100.0, 120.0, 110.0], "reproduced"),  # the top H is 8.3% below the best: >= 1%
        ([100.0, 120.0, 119.5], "partly"),  # 0.4% below the best: a loss, under 1%
        ([100.0, 110.0, 120.0], "not reproduced"),  # the highest H is the best
    ],
)
def test_fig6_height_loss_verdicts(tmp_path: Path, means, verdict) -> None:
    series = [alternating(m, 1.0) for m in means]
    stats = [timeseries.series_stats(s, 0.5) for s in series]
    sweep = timeseries.Sweep("uav.altitude_m", [60.0, 150.0, 300.0], series, 1.0, 0.5, stats)
    assert fig6.height_loss_claim(sweep, ctx(tmp_path)).verdict == verdict
