"""Tests of the TR 36.777 LoS and channel plugins: formulas at hand-computed points,
monotonicity, statistics of the draws, and the AeroNet plugin contract."""

from __future__ import annotations

import math

import pytest
import torch
from pydantic import ValidationError

pytest.importorskip(
    "aeronet_propagation_3gpp",
    reason="aeronet-propagation-3gpp is not installed: pip install -e plugins/aeronet-propagation-3gpp",
)

from aeronet_propagation_3gpp import tr36777
from aeronet_propagation_3gpp.channel import Tr36777UmaChannel, Tr36777UmiChannel, rician_power
from aeronet_propagation_3gpp.los import Tr36777UmaLoS, Tr36777UmiLoS

from aeronet.testing import check_channel, check_los
from aeronet.testing.fixtures import seeded_rng, standard_context

F64 = torch.float64


def t(x: float) -> torch.Tensor:
    return torch.tensor(x, dtype=F64)


# ----------------------------------------------------------------------------------------
# Table B-1: LoS probability
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("fn", "h", "d2", "want"),
    [
        # UMa-AV, h = 50 m: log10 50 = 1.69897, d1 = 460*1.69897 - 700 = 81.526 m,
        # p1 = 4300*1.69897 - 3800 = 3505.57 m; P = 81.526/300 + exp(-300/3505.57) (1 - 0.27175)
        (tr36777.los_probability_uma, 50.0, 300.0, 0.9402703370),
        (tr36777.los_probability_uma, 50.0, 80.0, 1.0),  # d2 <= d1
        (tr36777.los_probability_uma, 100.0, 500.0, 0.9446020592),  # d1 = 220 m, p1 = 4800 m
        (tr36777.los_probability_uma, 150.0, 1000.0, 1.0),  # above 100 m: always LoS
        # h <= 22.5 m: TR 38.901 UMa; h = 10 m (C' = 0): 0.18 + exp(-100/63) 0.82 = 0.34767
        (tr36777.los_probability_uma, 10.0, 100.0, 0.3476708368),
        # h = 20 m: C' = 0.7^1.5 = 0.58566, factor 1 + 0.58566*1.25*exp(-2/3) = 1.37585
        (tr36777.los_probability_uma, 20.0, 100.0, 0.4783467914),
        # UMi-AV, h = 50 m: d1 = 294.05*1.69897 - 432.94 = 66.63 m, p1 = 233.98*1.69897 - 0.95
        (tr36777.los_probability_umi, 50.0, 300.0, 0.5872029681),
        (tr36777.los_probability_umi, 300.0, 1000.0, 0.4205907102),
        # h <= 22.5 m: TR 38.901 UMi: 0.18 + exp(-100/36) 0.82 = 0.23098
        (tr36777.los_probability_umi, 10.0, 100.0, 0.2309847497),
        (tr36777.los_probability_umi, 10.0, 18.0, 1.0),
    ],
)
def test_los_probability_values(fn, h, d2, want):
    assert float(fn(t(h), t(d2))) == pytest.approx(want, abs=1e-9)


@pytest.mark.parametrize("fn", [tr36777.los_probability_uma, tr36777.los_probability_umi])
def test_los_probability_monotone(fn):
    d = torch.linspace(0.0, 3000.0, 1500, dtype=F64)[None, :]
    for lo, hi in ((1.5, 22.5), (22.5 + 1e-9, 300.0)):  # the two regimes of Table B-1
        h = torch.linspace(lo, hi, 300, dtype=F64)[:, None]
        p = fn(h, d)
        assert bool(((p >= 0) & (p <= 1)).all())
        assert bool((p.diff(dim=0) >= -1e-12).all()), "P_LoS must not decrease with height"
        assert bool((p.diff(dim=1) <= 1e-12).all()), "P_LoS must not increase with distance"
        assert bool((p[:, 0] == 1).all())  # right under the UAV
    # Across 22.5 m the table switches formulas; just beyond d2 = 18 m the terrestrial UMa
    # value (with its C'(h) boost) exceeds the aerial one by < 1e-5: a property of the TR.
    across = fn(torch.tensor([[22.5], [22.5 + 1e-9]], dtype=F64), d)
    assert bool((across[1] - across[0] >= -1e-5).all())


def test_los_frequency_matches_probability():
    ctx = standard_context()
    model = Tr36777UmaLoS(Tr36777UmaLoS.Params(), ctx)
    uav = torch.tensor([[[0.0, 0.0, 40.0]]]).expand(4, 1, 3)
    user = torch.zeros((4, 2000, 3))
    user[..., 0] = 300.0  # d2 = 300 m at h = 40 m
    p = float(tr36777.los_probability_uma(t(40.0), t(300.0)))
    rng = seeded_rng((1, 2, 3, 4))
    hits = 0
    for _ in range(5):
        rng.advance()
        hits += int(model.los(uav, user, rng).sum())
    n = 4 * 2000 * 5
    assert abs(hits / n - p) < 4 * math.sqrt(p * (1 - p) / n)


# ----------------------------------------------------------------------------------------
# Table B-2: path loss and shadow fading
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("fn", "h", "d3", "los", "want"),
    [
        # UMa-AV LoS: 28 + 22 log10(100) + 20 log10(2) = 28 + 44 + 6.0206
        (tr36777.pathloss_uma_db, 100.0, 100.0, True, 78.0205999133),
        (tr36777.pathloss_uma_db, 100.0, math.hypot(100.0, 200.0), True, 85.7092699610),
        # UMa-AV NLoS: -17.5 + (46 - 14) 2 + 20 log10(40 pi 2 / 3) = -17.5 + 64 + 38.4624
        (tr36777.pathloss_uma_db, 100.0, 100.0, False, 84.9623720993),
        # UMi-AV LoS: 30.9 + (22.25 - 1) 2 + 6.0206 (> FSPL 78.4684)
        (tr36777.pathloss_umi_db, 100.0, 100.0, True, 79.4205999133),
        # UMi-AV NLoS: 32.4 + (43.2 - 15.2) log10(223.607) + 6.0206
        (tr36777.pathloss_umi_db, 100.0, math.hypot(100.0, 200.0), False, 104.2061799740),
        # UMi-AV LoS takes the free-space loss where it is larger: d3 = 5 m, h = 50 m:
        # FSPL = 32.4478 + 6.0206 + 13.9794 = 52.4478 > 30.9 + 21.4005*0.69897 + 6.0206 = 51.88
        (tr36777.pathloss_umi_db, 50.0, 5.0, True, 52.4477832219),
        # h <= 22.5 m, TR 38.901 UMa NLoS: 13.54 + 78.16 + 6.0206 - 0.6*8.5 = 92.6206
        (tr36777.pathloss_uma_db, 10.0, 100.0, False, 92.6205999133),
        # TR 38.901 UMi LoS PL1: 32.4 + 42 + 6.0206; NLoS: 70.6 + 22.4 + 21.3*0.30103 - 2.55
        (tr36777.pathloss_umi_db, 10.0, 100.0, True, 80.4205999133),
        (tr36777.pathloss_umi_db, 10.0, 100.0, False, 96.8619389076),
    ],
)
def test_pathloss_values(fn, h, d3, los, want):
    assert float(fn(t(h), t(d3), 2.0, torch.tensor(los))) == pytest.approx(want, abs=1e-8)


def test_free_space():
    # 20 log10(4 pi 100 m 2 GHz / c)
    assert float(tr36777.free_space_db(t(100.0), 2.0)) == pytest.approx(78.468383135, abs=1e-8)


def test_shadow_std_values():
    yes, no = torch.tensor(True), torch.tensor(False)
    assert float(tr36777.shadow_std_uma_db(t(100.0), yes)) == pytest.approx(4.64 * math.exp(-0.66))
    assert float(tr36777.shadow_std_uma_db(t(100.0), no)) == 6.0
    assert float(tr36777.shadow_std_umi_db(t(50.0), yes)) == pytest.approx(5 * math.exp(-0.5))
    assert float(tr36777.shadow_std_umi_db(t(200.0), yes)) == 2.0  # the max(., 2) floor
    assert float(tr36777.shadow_std_umi_db(t(100.0), no)) == 8.0
    assert float(tr36777.shadow_std_umi_db(t(10.0), no)) == 7.82


def test_pathloss_grows_with_distance_and_nlos_is_worse():
    for fn in (tr36777.pathloss_uma_db, tr36777.pathloss_umi_db):
        for h in (25.0, 100.0, 300.0):
            d3 = torch.linspace(h, 3000.0, 400, dtype=F64)  # d_3D >= h for a ground user
            pl_los = fn(t(h), d3, 2.0, torch.tensor(True))
            pl_nlos = fn(t(h), d3, 2.0, torch.tensor(False))
            assert bool((pl_los.diff() > 0).all())
            assert bool((pl_nlos >= pl_los - 1e-9).all())


# ----------------------------------------------------------------------------------------
# The channel plugins
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("k_db", [0.0, 9.0, 15.0])
def test_fading_moments(k_db):
    k = 10 ** (k_db / 10)
    rng = seeded_rng((5, 6))
    rng.advance()
    los = torch.ones((2, 4, 20000), dtype=torch.bool)
    los[:, :2] = False
    g = rician_power(los, k, rng, "test.fading", F64)
    assert float(g[:, 2:].mean()) == pytest.approx(1.0, abs=0.02)
    assert float(g[:, :2].mean()) == pytest.approx(1.0, abs=0.02)
    assert float(g[:, 2:].var()) == pytest.approx((1 + 2 * k) / (k + 1) ** 2, rel=0.06)
    assert float(g[:, :2].var()) == pytest.approx(1.0, rel=0.06)  # Rayleigh: exponential


def test_shadowing_statistics_and_gain():
    ctx = standard_context()
    model = Tr36777UmaChannel(Tr36777UmaChannel.Params(fading=False), ctx)
    uav = torch.tensor([[[0.0, 0.0, 100.0]]], dtype=F64).expand(8, 1, 3)
    user = torch.zeros((8, 1000, 3), dtype=F64)
    user[..., 0] = 200.0
    los = torch.ones((8, 1, 1000), dtype=torch.bool)
    rng = seeded_rng(tuple(range(8)))
    rng.advance()
    out = model.sample(uav, user, los, rng)
    pl_db = -10 * torch.log10(out.pathloss_gain)
    assert float(pl_db.mean()) == pytest.approx(85.70927, abs=0.05)  # 8000 draws, sigma 2.4 dB
    assert float(pl_db.std()) == pytest.approx(4.64 * math.exp(-0.66), rel=0.05)
    assert bool((out.fading_power == 1).all())


def test_k_factor_is_own_param_and_rician_keys_are_rejected():
    ctx = standard_context()
    with pytest.raises(ValidationError, match="k_factor_db: 'scenario' is gone"):
        Tr36777UmiChannel.Params(k_factor_db="scenario")
    for key in ("kappa_db", "beta0_db", "alpha_los", "alpha_nlos"):
        with pytest.raises(ValidationError, match=key):
            Tr36777UmiChannel.Params.model_validate({key: 1.0})
    model = Tr36777UmiChannel(Tr36777UmiChannel.Params(k_factor_db=10.0), ctx)
    assert model.k_factor == pytest.approx(10.0)
    uav = torch.tensor([[[0.0, 0.0, 100.0]]], dtype=F64)
    user = torch.tensor([[[0.0, 0.0, 0.0]]], dtype=F64)
    pl = model.pathloss_db(uav, user, torch.ones((1, 1, 1), dtype=torch.bool))
    assert float(pl) == pytest.approx(79.4205999133, abs=1e-8)


@pytest.mark.parametrize("cls", [Tr36777UmaLoS, Tr36777UmiLoS])
def test_los_contract(cls):
    check_los(cls)


@pytest.mark.parametrize("cls", [Tr36777UmaChannel, Tr36777UmiChannel])
def test_channel_contract(cls):
    check_channel(cls)
    check_channel(cls, {"fc_ghz": 3.5, "shadow_std_los_db": 0.0, "k_factor_db": 10.0})
