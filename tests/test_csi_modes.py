"""The three CSI modes (SPEC section 4): the trace's rates are recomputable in each, and
outages are counted under ``statistical`` CSI (and only there)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from aeronet.channel.rate import delivered_rate_bps, gain_hz_per_w, outage, rate_bps
from aeronet.config import load_scenario
from aeronet.experiments.evaluate import rollout, summarize

ROOT = Path(__file__).resolve().parents[1]
SEEDS = [10000, 10001, 10002]


@pytest.fixture(scope="module")
def rollouts() -> dict[str, object]:
    out = {}
    for csi in ("mean", "statistical", "instantaneous"):
        sc = load_scenario(
            ROOT / "scenarios/paper.yaml", [f"channel.csi={csi}", "world.horizon_slots=12"]
        )
        out[csi] = rollout(sc, "centroid", SEEDS)
    return out


def _recomputed(tr: dict[str, np.ndarray], fading: np.ndarray) -> np.ndarray:
    b = tr["bandwidth_hz"].astype(np.float64)
    p = tr["power_w"].astype(np.float64)
    a = tr["pathloss_gain"].astype(np.float64) * fading / float(tr["noise_psd_w_per_hz"])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = b * np.log2(1.0 + a * p / np.where(b > 0, b, 1.0))
    return np.where(b > 0, r, 0.0)


def _check_untrimmed(rate: np.ndarray, full: np.ndarray, cap_bps: float) -> None:
    """``rate <= full`` everywhere, equal in the slots the fronthaul cap did not trim."""
    assert np.all(rate <= full * (1 + 1e-4) + 1.0)
    free = rate.sum(-1) < cap_bps * (1 - 1e-3)
    assert free.any()
    np.testing.assert_allclose(rate[free], full[free], rtol=1e-4, atol=1.0)


def test_default_is_mean() -> None:
    assert load_scenario(ROOT / "scenarios/paper.yaml").channel.csi == "mean"
    fading = load_scenario(ROOT / "scenarios/paper_fading.yaml")
    assert fading.channel.csi == "instantaneous"
    # paper_fading is paper.yaml but for the CSI mode and its name (the same training budget:
    # docs/learning.md measures it as paper.yaml with channel.csi=instantaneous)
    base = load_scenario(ROOT / "scenarios/paper.yaml").to_dict()
    other = fading.to_dict()
    for d in (base, other):
        d.pop("name"), d.pop("description")
        d["channel"].pop("csi")
    assert base == other


@pytest.mark.parametrize("csi", ["mean", "statistical", "instantaneous"])
def test_trace_rates_recomputable(rollouts: dict, csi: str) -> None:
    """The README's recomputation from a trace, in every mode."""
    ro = rollouts[csi]
    tr = ro.trace(0)
    assert str(tr["csi"]) == csi and tr["csi"].shape == ()
    cap = float(tr["fronthaul_bps"])
    g = tr["fading_power"].astype(np.float64)
    rate = tr["rate_bps"].astype(np.float64)
    planned = tr["planned_rate_bps"].astype(np.float64)
    if csi == "instantaneous":
        _check_untrimmed(rate, _recomputed(tr, g), cap)
        np.testing.assert_array_equal(rate, planned)
    elif csi == "mean":
        _check_untrimmed(rate, _recomputed(tr, np.ones_like(g)), cap)
        np.testing.assert_array_equal(rate, planned)
    else:  # planned on g-bar = 1, delivered = min(planned, rate on |g|^2)
        _check_untrimmed(planned, _recomputed(tr, np.ones_like(g)), cap)
        want = np.minimum(planned, _recomputed(tr, g))
        np.testing.assert_allclose(rate, want, rtol=1e-4, atol=1.0)
        assert np.any(rate < planned * (1 - 1e-3))  # the fading did cut some plans


def test_outage_accounting_statistical(rollouts: dict) -> None:
    ro = rollouts["statistical"]
    a = ro.arrays
    rmin = float(ro.scalars["rate_min_bps"])
    target = (rmin - a["slack_bps"].astype(np.float64)) * (1 - 1e-4)
    planned, rate = a["planned_rate_bps"].astype(np.float64), a["rate_bps"].astype(np.float64)
    want = (planned >= target) & (rate < target)
    np.testing.assert_array_equal(a["outage"], want)
    assert a["outage"].any(), "no outage in 36 slots x 22 users: the test would be vacuous"
    share = float(a["outage"].astype(np.float64).mean())
    assert summarize(ro)["outage_share"] == pytest.approx(share)
    # an outage is a delivery below the QoS target, and the plans that met it were delivered
    assert np.all(rate[a["outage"]] < target[a["outage"]])
    assert np.all(planned[a["outage"]] >= target[a["outage"]])


@pytest.mark.parametrize("csi", ["mean", "instantaneous"])
def test_no_outage_without_statistical(rollouts: dict, csi: str) -> None:
    ro = rollouts[csi]
    assert not ro.arrays["outage"].any()
    assert summarize(ro)["outage_share"] == 0.0


def test_rate_functions_by_hand() -> None:
    beta = torch.tensor([1e-10, 1e-10])
    g = torch.tensor([0.25, 4.0])
    n0 = 1e-20
    assert torch.equal(gain_hz_per_w(beta, g, n0, "statistical"), beta / n0)
    assert torch.equal(gain_hz_per_w(beta, g, n0, "mean"), beta / n0)
    assert torch.equal(gain_hz_per_w(beta, g, n0, "instantaneous"), beta * g / n0)
    b, p = torch.tensor([1e6, 1e6]), torch.tensor([0.1, 0.1])
    planned = rate_bps(b, p, beta / n0)
    got = delivered_rate_bps(planned, b, p, beta, g, n0, "statistical")
    # a fade below the mean cuts the plan, a fade above it cannot raise it
    assert got[0] == pytest.approx(1e6 * math.log2(1 + 1e-10 * 0.25 * 0.1 / (n0 * 1e6)))
    assert got[1] == planned[1]
    assert torch.equal(delivered_rate_bps(planned, b, p, beta, g, n0, "mean"), planned)
    miss = outage(planned, got, torch.zeros(2), torch.ones(2, dtype=torch.bool), 1.5e6)
    # planned ~ 1e6 log2(1001) ~ 9.97 Mbps meets 1.5 Mbps; delivered ~ 7.97 Mbps still meets it
    assert not miss.any()
    miss = outage(planned, got, torch.zeros(2), torch.ones(2, dtype=torch.bool), 9e6)
    assert miss.tolist() == [True, False]
    with pytest.raises(ValueError, match="csi must be one of"):
        gain_hz_per_w(beta, g, n0, "perfect")  # type: ignore[arg-type]
