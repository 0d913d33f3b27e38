"""Path loss, Rician/Rayleigh fading statistics, batch independence, and the rate helpers."""

from __future__ import annotations

import math

import pytest
import torch

from aeronet.channel.fading import RicianRayleighChannel
from aeronet.channel.rate import gain_hz_per_w, rate_bps
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import BuildContext, ChannelSample, UserLayout, WorldSpec
from aeronet.testing import check_channel

WORLD = WorldSpec((300.0, 300.0), 1.0, 10, 100.0, 1, UserLayout(0, 1, 4))


def model(**channel: float) -> RicianRayleighChannel:
    consts = {"beta0_db": -50.0, "alpha_los": 2.2, "alpha_nlos": 3.5, "kappa_db": 10.0, **channel}
    return RicianRayleighChannel(RicianRayleighChannel.Params(**consts), BuildContext(world=WORLD))


def rng_for(num_envs: int, first_seed: int = 0) -> BatchedRNG:
    rng = BatchedRNG(num_envs)
    rng.reseed(torch.arange(first_seed, first_seed + num_envs))
    return rng


def fading_samples(m: RicianRayleighChannel, los: bool, slots: int = 4) -> torch.Tensor:
    """``slots`` slots of 64 envs x 1 UAV x 1000 users: 256,000 draws of |g|^2 (float64)."""
    rng = rng_for(64)
    mask = torch.full((64, 1, 1000), los)
    out = []
    for _ in range(slots):
        rng.advance()
        out.append(m.fading_power(mask, rng, torch.float64).reshape(-1))
    return torch.cat(out)


@pytest.mark.parametrize("los", [True, False])
def test_mean_fading_power_is_one(los: bool) -> None:
    g2 = fading_samples(model(), los)
    assert float(g2.mean()) == pytest.approx(1.0, abs=0.01)
    assert bool((g2 >= 0).all())


@pytest.mark.parametrize("kappa_db", [0.0, 6.0, 10.0])
def test_rician_k_factor_recovered(kappa_db: float) -> None:
    g2 = fading_samples(model(kappa_db=kappa_db), los=True)
    gamma = float(g2.var() / g2.mean() ** 2)  # = (1 + 2K) / (1 + K)^2 for a Rician |g|^2
    k_hat = math.sqrt(1 - gamma) / (1 - math.sqrt(1 - gamma))
    assert k_hat == pytest.approx(10 ** (kappa_db / 10), rel=0.05)


def test_rayleigh_power_is_exponential() -> None:
    g2, _ = fading_samples(model(), los=False).sort()
    n = g2.numel()
    cdf = 1 - torch.exp(-g2)
    ks = max(
        float((torch.arange(1, n + 1) / n - cdf).max()), float((cdf - torch.arange(n) / n).max())
    )
    assert ks < 1.95 / math.sqrt(n)  # Kolmogorov-Smirnov, alpha = 0.001
    assert float(g2.var()) == pytest.approx(1.0, abs=0.02)  # Exp(1)


@pytest.mark.parametrize("kappa_db", [0.0, 10.0])
def test_rician_power_has_the_noncentral_chi2_law(kappa_db: float) -> None:
    """The whole law, not only its moments: 2 (K + 1) |g|^2 ~ noncentral chi^2 with 2 degrees
    of freedom and non-centrality 2K (Kolmogorov-Smirnov against scipy's ncx2, alpha = 0.001).
    A wrong Box-Muller phase keeps E|g|^2 and its variance but not this law."""
    from scipy import stats

    k = 10 ** (kappa_db / 10)
    g2 = fading_samples(model(kappa_db=kappa_db), los=True).numpy()
    assert stats.kstest(2 * (k + 1) * g2, stats.ncx2(df=2, nc=2 * k).cdf).pvalue > 1e-3


def test_pathloss_hand_values() -> None:
    m = model()
    d = torch.tensor([100.0, 100.0, 1.0, 0.25, 0.0], dtype=torch.float64)
    los = torch.tensor([True, False, True, False, True])
    beta = m.pathloss_gain(d, los)
    want = [10 ** (-5 - 2.2 * 2), 10 ** (-5 - 3.5 * 2), 1e-5, 1e-5, 1e-5]  # clamp at 1 m
    assert beta.tolist() == pytest.approx(want, rel=1e-12, abs=0)
    # sample(): 3-D distance including the user's antenna height
    uav = torch.tensor([[[0.0, 0.0, 100.0]]], dtype=torch.float64)
    user = torch.tensor([[[30.0, 40.0, 50.0], [0.0, 0.0, 0.0]]], dtype=torch.float64)
    s = m.sample(uav, user, torch.tensor([[[True, False]]]), rng_for(1))
    d3 = math.sqrt(30**2 + 40**2 + 50**2)
    want = [1e-5 * d3**-2.2, 1e-5 * 100**-3.5]
    assert s.pathloss_gain[0, 0].tolist() == pytest.approx(want, rel=1e-12, abs=0)
    assert s.pathloss_gain.shape == s.fading_power.shape == (1, 1, 2)


def test_paper_defaults_are_the_params_defaults() -> None:
    m = RicianRayleighChannel(RicianRayleighChannel.Params(), BuildContext(world=WORLD))
    assert (m.beta0_db, m.alpha_los, m.alpha_nlos, m.kappa) == (
        -50.0,
        2.2,
        3.5,
        pytest.approx(10.0),
    )


def test_fading_batch_independence_and_slots() -> None:
    m = model()
    los = torch.rand(8, 2, 6) < 0.5
    small, big = rng_for(3), rng_for(8)  # the first 3 envs have the same seeds
    small.advance()
    big.advance()
    a = m.fading_power(los[:3], small, torch.float32)
    b = m.fading_power(los, big, torch.float32)
    assert torch.equal(a, b[:3])
    assert torch.equal(a, m.fading_power(los[:3], small, torch.float32))  # same slot: same draw
    small.advance()
    assert not torch.equal(a, m.fading_power(los[:3], small, torch.float32))  # redrawn per slot


def test_channel_contract() -> None:
    check_channel("rician_rayleigh")


class _OffLargeScale(RicianRayleighChannel):
    """A broken fading-free path: 1 % off ``sample()``'s gain."""

    def large_scale_gain(self, uav_xyz_m, user_xyz_m, los, rng=None):
        return super().large_scale_gain(uav_xyz_m, user_xyz_m, los) * 1.01

    def sample(self, uav_xyz_m, user_xyz_m, los, rng):
        gain = RicianRayleighChannel.large_scale_gain(self, uav_xyz_m, user_xyz_m, los)
        return ChannelSample(gain, self.fading_power(los, rng, uav_xyz_m.dtype))


def test_contract_catches_a_large_scale_gain_that_is_not_samples() -> None:
    with pytest.raises(AssertionError, match="large_scale_gain"):
        check_channel(_OffLargeScale)


class _SampleOnly:
    """A channel plugin with ``sample`` alone (the optional fast path absent)."""

    def __init__(self, inner: RicianRayleighChannel) -> None:
        self.inner = inner

    def sample(self, uav_xyz_m, user_xyz_m, los, rng):
        return self.inner.sample(uav_xyz_m, user_xyz_m, los, rng)


def test_fading_free_links_are_samples_path_loss_with_unit_fading() -> None:
    """``Simulator.links(fading=False)``: the same LoS and path loss, |g|^2 = 1, with the
    plugin's fast path and through the ``sample()`` fallback alike."""
    from aeronet.core.simulator import Simulator

    sim = Simulator.from_scenario("scenarios/paper.yaml", num_envs=3)
    sim.reset()
    uav = sim.uav_xy_m + torch.tensor([[[30.0, -40.0]]])
    los, full = sim.links(uav, sim.mob.user_xy_m, sim.rng)
    for channel in (sim.channel, _SampleOnly(sim.channel)):
        sim.channel = channel
        los_f, free = sim.links(uav, sim.mob.user_xy_m, sim.rng, fading=False)
        assert torch.equal(los_f, los)
        assert torch.equal(free.pathloss_gain, full.pathloss_gain)
        assert torch.equal(free.fading_power, torch.ones_like(full.fading_power))
        assert not torch.equal(full.fading_power, free.fading_power)


def test_rate_bps() -> None:
    b = torch.tensor([1e6, 0.0, 2e6, 0.0], dtype=torch.float64, requires_grad=True)
    p = torch.tensor([1.0, 1.0, 0.5, 0.0], dtype=torch.float64)
    a = torch.tensor([1e6, 1e6, 1e7, 1e7], dtype=torch.float64)
    r = rate_bps(b, p, a)
    assert r.tolist() == pytest.approx([1e6, 0.0, 2e6 * math.log2(1 + 2.5), 0.0])
    r.sum().backward()
    assert bool(torch.isfinite(b.grad).all())


def test_gain_hz_per_w() -> None:
    n0 = 10 ** ((-170 - 30) / 10)  # -170 dBm/Hz in W/Hz
    assert n0 == pytest.approx(1e-20)
    beta = torch.tensor([1e-9, 1e-12])
    g2 = torch.tensor([0.5, 2.0])
    inst = gain_hz_per_w(beta, g2, n0, csi="instantaneous")
    assert inst.tolist() == pytest.approx([5e10, 2e8])
    assert gain_hz_per_w(beta, g2, n0, csi="mean").tolist() == pytest.approx([1e11, 1e8])
    assert gain_hz_per_w(beta, g2, n0).tolist() == pytest.approx([1e11, 1e8])  # default: mean
    # statistical CSI plans on the mean gain too (the user then gets the delivered rate)
    assert gain_hz_per_w(beta, g2, n0, csi="statistical").tolist() == pytest.approx([1e11, 1e8])
    with pytest.raises(ValueError):
        gain_hz_per_w(beta, g2, 0.0)
    with pytest.raises(ValueError):
        gain_hz_per_w(beta, g2, n0, csi="perfect")  # type: ignore[arg-type]


def test_one_rate_function_everywhere() -> None:
    """The allocators' ``rate`` is the channel's ``rate_bps`` (not a copy), and it is exact 0
    at b = 0 even where ``a p / b`` would overflow (SI gains of a near user)."""
    from aeronet.allocation import common

    assert common.rate is rate_bps
    b = torch.tensor([0.0, 1e6], dtype=torch.float64)
    r = rate_bps(b, torch.tensor([2.0, 2.0], dtype=torch.float64), torch.tensor([1e14, 1e14]))
    assert r[0].item() == 0.0 and torch.isfinite(r).all()
    assert r[1].item() == pytest.approx(1e6 * math.log2(1 + 2e8))


def test_float32_fading_has_the_same_laws() -> None:
    """The float32 path (two 24-bit fields of one hash) draws the same laws as float64: NLoS
    |g|^2 ~ Exp(1) (KS), LoS mean 1 with the Rician K-factor, and u1, u2 independent (the
    Rayleigh power and its phase-driven LoS part are not correlated across the two fields)."""
    m = model()
    rng = rng_for(64)
    rng.advance()
    nlos = m.fading_power(torch.zeros(64, 1, 2000, dtype=torch.bool), rng, torch.float32)
    g2, _ = nlos.double().reshape(-1).sort()
    n = g2.numel()
    cdf = 1 - torch.exp(-g2)
    ks = max(
        float((torch.arange(1, n + 1) / n - cdf).max()), float((cdf - torch.arange(n) / n).max())
    )
    assert ks < 1.95 / math.sqrt(n)
    los = m.fading_power(torch.ones(64, 1, 2000, dtype=torch.bool), rng, torch.float32).double()
    assert nlos.dtype == torch.float32 and float(los.mean()) == pytest.approx(1.0, abs=0.01)
    gamma = float(los.var() / los.mean() ** 2)
    k_hat = math.sqrt(1 - gamma) / (1 - math.sqrt(1 - gamma))
    assert k_hat == pytest.approx(10.0, rel=0.05)
    # Same draws, LoS minus its mean part is linear in x = sqrt(2e) cos(2 pi u2): the LoS and
    # NLoS draws share u1 only through e, so cov(NLoS, LoS) = 2 s^2 var(e) = 1 / (K + 1).
    cov = float(((nlos.double().reshape(-1) - 1) * (los.reshape(-1) - 1)).mean())
    assert cov == pytest.approx(1 / 11, abs=0.01)


def test_statistical_csi_delivers_what_the_channel_carries() -> None:
    """SPEC 4: ``statistical`` delivers min(planned, b log2(1 + p beta |g|^2 / (b N0))); the
    other modes deliver the plan. Hand values."""
    from aeronet.channel.rate import delivered_rate_bps

    n0 = 1e-20
    planned = torch.tensor([2e6, 2e6, 1e5], dtype=torch.float64)
    b = torch.tensor([1e6, 1e6, 1e6], dtype=torch.float64)
    p = torch.tensor([1e-3, 1e-3, 1e-3], dtype=torch.float64)
    beta = torch.tensor([1e-10, 1e-10, 1e-10], dtype=torch.float64)
    g2 = torch.tensor([0.1, 8.0, 0.1], dtype=torch.float64)
    carried = [1e6 * math.log2(1 + 1e-3 * 1e-10 * g / (1e6 * n0)) for g in (0.1, 8.0, 0.1)]
    assert carried[0] < 2e6 < carried[1]  # a fade below the plan, a peak above it
    got = delivered_rate_bps(planned, b, p, beta, g2, n0, "statistical")
    assert got.tolist() == pytest.approx([carried[0], 2e6, 1e5], rel=1e-12)
    for csi in ("mean", "instantaneous"):
        assert torch.equal(delivered_rate_bps(planned, b, p, beta, g2, n0, csi), planned)
    with pytest.raises(ValueError, match="csi must be one of"):
        delivered_rate_bps(planned, b, p, beta, g2, n0, "perfect")  # type: ignore[arg-type]


def test_outage_hand_cases() -> None:
    """Outage: served, the plan met R_min - s (within 1e-4), the delivered rate did not."""
    from aeronet.channel.rate import outage

    r_min = 1e6
    planned = torch.tensor([1e6, 1e6, 1e6, 0.8e6, 1e6, 0.99995e6, 0.7e6], dtype=torch.float64)
    deliv = torch.tensor([0.5e6, 1e6, 0.5e6, 0.5e6, 0.99995e6, 0.5e6, 0.6e6], dtype=torch.float64)
    slack = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3e6], dtype=torch.float64)
    served = torch.tensor([True, True, False, True, True, True, True])
    got = outage(planned, deliv, slack, served, r_min)
    # 0: outage; 1: delivered; 2: not served; 3: plan missed QoS anyway; 4: delivered within
    # the tolerance; 5: plan met within the tolerance, delivery did not; 6: slack lowers the
    # target to 0.7e6 (plan meets it, delivery 0.6e6 does not)
    assert got.tolist() == [True, False, False, False, False, True, True]
    exact = outage(planned, deliv, slack, served, r_min, rel_tol=0.0).tolist()
    assert exact == [True, False, False, False, True, False, True]  # 1: delivered == target


def test_pathloss_clamp_is_the_configured_minimum_distance() -> None:
    """Links shorter than ``min_distance_m`` (2 m here) get the gain at 2 m, for LoS and NLoS."""
    m = model(min_distance_m=2.0)
    d = torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64)
    got = m.pathloss_gain(d, torch.tensor([True, False, True]))
    want = [1e-5 * 2.0**-2.2, 1e-5 * 2.0**-3.5, 1e-5 * 2.0**-2.2]
    assert got.tolist() == pytest.approx(want, rel=1e-12)


def test_float32_fading_phase_uses_its_whole_24_bit_field() -> None:
    """The second uniform of a float32 draw is a 24-bit field of the hash: its low 8 bits take
    every value (a field cut to 8 bits would leave the phase 256 values)."""
    m = model()
    rng = rng_for(64)
    rng.advance()
    _, u2 = m._uniforms(rng, (1, 2000), torch.float32)
    field = (u2.double() * 2**24).floor().long()
    assert int(torch.unique(field).numel()) > 100_000
    assert int(torch.unique(field % 256).numel()) == 256


def test_csi_and_noise_errors_name_the_value() -> None:
    beta, g2 = torch.tensor([1e-9]), torch.tensor([1.0])
    with pytest.raises(ValueError, match=r"^noise_psd_w_per_hz must be > 0, got 0\.0$"):
        gain_hz_per_w(beta, g2, 0.0)
    with pytest.raises(
        ValueError, match=r"^csi must be one of mean, statistical, instantaneous, got 'perfect'$"
    ):
        gain_hz_per_w(beta, g2, 1e-20, csi="perfect")  # type: ignore[arg-type]
