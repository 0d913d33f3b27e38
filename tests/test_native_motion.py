"""The world step's C loops: the motion rule (:mod:`aeronet.native.motion`), the hybrid RPGM
passes (:mod:`aeronet.native.rpgm`) and the RNG (:mod:`aeronet.native.rng`): torch's and
numpy's bits, and out of the way where they cannot run. (The city query's, the pairs
included: ``tests/test_native.py``.)"""

from __future__ import annotations

import ctypes
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from shapely.geometry import Polygon, box

import aeronet.core.rng as rng_mod
from aeronet.city.geometry import CityGeometry
from aeronet.core.motion import move, obstacles, reflect
from aeronet.core.rng import BatchedRNG
from aeronet.interfaces import Building
from aeronet.native import build
from aeronet.native import city as native_city
from aeronet.native import motion as native_motion
from aeronet.native import rng as native_rng
from tests.test_allocation_tail import require_native
from tests.test_native import paper_city


def require_native_motion() -> None:
    require_native(native_motion.kernel() is not None, native_motion.status(), "the C move")


def require_native_rng() -> None:
    require_native(native_rng.kernel() is not None, native_rng.status(), "the C RNG")


def torch_and_c(fn, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """``fn()`` with torch's rule (and torch's city query), then with the C loops."""
    monkeypatch.setattr(native_motion, "ENABLED", False)
    monkeypatch.setattr(native_city, "ENABLED", False)
    want = fn()
    monkeypatch.setattr(native_motion, "ENABLED", True)
    monkeypatch.setattr(native_city, "ENABLED", True)
    return want, fn()


def _rng(n: int, seed: int = 3) -> BatchedRNG:
    rng = BatchedRNG(n)
    rng.reseed(torch.arange(n, dtype=torch.int64) + seed)
    return rng


def grazing_movers(city: CityGeometry, area_m, e: int, m: int, seed: int):  # type: ignore[no-untyped-def]
    """``(e, m, 2)`` positions and steps: uniform in the area, just outside walls and corners
    aimed into them, at the area's edges aimed out (reflections), and long steps (two)."""
    g = np.random.default_rng(seed)
    n = e * m
    bb = city.bbox_m.double().numpy()
    lx, ly = area_m
    xy = g.uniform([0, 0], [lx, ly], (n, 2))
    ang = g.uniform(0, 2 * np.pi, n)
    length = g.choice([0.5, 2.0, 4.0, 12.0, 60.0], n) * g.uniform(0.2, 1.0, n)
    step = np.stack([length * np.cos(ang), length * np.sin(ang)], 1)
    q = n // 4
    p = g.integers(0, bb.shape[0], n)
    side = g.integers(0, 4, q)
    off = g.uniform(1e-4, 1.5, q)
    x0, y0, x1, y1 = (bb[p[:q], i] for i in range(4))
    t = g.uniform(0, 1, q)
    xy[:q, 0] = np.select([side == 0, side == 1], [x0 - off, x1 + off], x0 + t * (x1 - x0))
    xy[:q, 1] = np.select([side == 2, side == 3], [y0 - off, y1 + off], y0 + t * (y1 - y0))
    aim = np.stack([(x0 + x1) / 2, (y0 + y1) / 2], 1) - xy[:q]
    step[:q] = aim / np.linalg.norm(aim, axis=1, keepdims=True) * g.uniform(0.5, 5.0, (q, 1))
    corner = np.stack([bb[p[q : 2 * q], 2 * g.integers(0, 2, q)],
                       bb[p[q : 2 * q], 1 + 2 * g.integers(0, 2, q)]], 1)  # fmt: skip
    xy[q : 2 * q] = corner + g.uniform(-1.0, 1.0, (q, 2))
    edge = 2 * q + np.arange(q // 2)
    xy[edge, 0] = g.choice([0.0, 0.3, lx - 0.3, lx], edge.size)
    step[edge, 0] = np.where(xy[edge, 0] < lx / 2, -1.0, 1.0) * g.uniform(0.1, 6.0, edge.size)
    xy = np.clip(xy, 0, [lx, ly])
    return tuple(torch.as_tensor(x, dtype=torch.float32).reshape(e, m, 2) for x in (xy, step))


def _assert_same(want, got, xy=None, step=None, area_m=None) -> None:  # type: ignore[no-untyped-def]
    """Equal answers; with the movers given, the case also has blocked first tries that
    retried to a free end (the C loop's second pass ran)."""
    assert torch.equal(got[0], want[0]), int((got[0] != want[0]).any(-1).sum())
    assert torch.equal(got[1], want[1])
    if xy is not None:
        retried = (want[0] != reflect(xy, step, area_m)).any(-1) & ~want[1]
        assert int(retried.sum()) >= 5


@pytest.mark.parametrize(
    ("e", "m", "retries", "shrink", "min_height_m"),
    [
        (64, 80, 8, 0.5, -math.inf),  # one exact query for the first try, one for the retries
        (3, 20, 8, 0.5, -math.inf),  # few movers: torch tests every try at once
        (32, 50, 3, 0.6, -math.inf),
        (32, 50, 0, 0.5, -math.inf),  # no retries: a blocked mover stays
        (64, 40, 8, 0.5, 30.0),  # movers above 30 m: only the taller buildings block
    ],
)
def test_c_move_is_torchs_on_the_paper_city(
    e: int,
    m: int,
    retries: int,
    shrink: float,
    min_height_m: float,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Movers uniform in the area, grazing walls and corners, reflected at the area's edges,
    with long steps: the C rule's positions and blocked flags are torch's, bit for bit."""
    require_native_motion()
    city = paper_city()
    area = (500.0, 500.0)
    xy, step = grazing_movers(city, area, e, m, seed=e + m + retries)
    active = torch.rand(e, m, generator=torch.Generator().manual_seed(1)) < 0.9
    for act in (None, active):

        def run(act=act):  # type: ignore[no-untyped-def]
            return move(xy, step, area, city, _rng(e), "t", min_height_m, retries, shrink, act)

        want, got = torch_and_c(run, monkeypatch)
        _assert_same(want, got, *((xy, step, area) if retries else ()))
        assert retries or bool(want[1].any())  # without retries, blocked movers stay
    assert native_motion.status() == "on"


def test_c_move_with_the_callers_retry_uniforms(monkeypatch: pytest.MonkeyPatch) -> None:
    """Retry directions from the caller's uniforms (the users' one draw per slot) or from the
    rule's own stream: the same answers in torch and C."""
    require_native_motion()
    city = paper_city()
    xy, step = grazing_movers(city, (500.0, 500.0), 16, 60, seed=9)
    u = _rng(16).uniform("retry", (60,))
    for kw in ({"retry_uniform": u}, {}):
        want, got = torch_and_c(
            lambda kw=kw: move(xy, step, (500.0, 500.0), city, _rng(16), "t", **kw), monkeypatch
        )
        _assert_same(want, got, xy, step, (500.0, 500.0))


def test_c_move_in_a_rectangular_area(monkeypatch: pytest.MonkeyPatch) -> None:
    """A non-square area (per-axis bounds) with blocks touching its walls."""
    require_native_motion()
    area = (300.0, 120.0)
    city = CityGeometry.from_buildings(
        [Building(box(40 + 50 * i, 10 + 30 * (i % 3), 70 + 50 * i, 35 + 30 * (i % 3)), 20.0)
         for i in range(5)] + [Building(box(0, 50, 10, 70), 8.0), Building(box(280, 0, 300, 20), 8.0)]
    )  # fmt: skip
    xy, step = grazing_movers(city, area, 32, 64, seed=4)
    want, got = torch_and_c(lambda: move(xy, step, area, city, _rng(32), "t"), monkeypatch)
    _assert_same(want, got, xy, step, area)
    assert bool((want[0][..., 0] > 120.0).any())


def test_the_simulators_traces_are_the_same_with_the_c_loops(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Users, groups, RPs, UAVs and rewards over 12 slots of the paper's world (and three
    UAVs, and 50 users), with every C loop on and with none."""
    require_native_motion()
    require_native_rng()
    from aeronet.config import load_scenario
    from aeronet.core.simulator import Simulator
    from tests.conftest import ROOT

    def trace(overrides: list[str]) -> list[torch.Tensor]:
        sim = Simulator(load_scenario(ROOT / "scenarios" / "paper.yaml", overrides), 16, seed=2)
        gen = torch.Generator().manual_seed(1)
        out = []
        for _ in range(12):
            d = (torch.rand(16, sim.num_uavs, 2, generator=gen) * 2 - 1) * sim.step_max_m
            r = sim.step(d)
            out += [sim.mob.user_xy_m.clone(), sim.mob.user_group.clone(), sim.mob.rp_xy_m.clone()]
            out += [sim.uav_xy_m.clone(), r.reward.clone()]
        return out

    for ov in ([], ["uav.count=3"], ["users.num_users=50"]):
        monkeypatch.setattr(native_rng, "ENABLED", False)
        want, got = torch_and_c(lambda ov=ov: trace(ov), monkeypatch)
        monkeypatch.setattr(native_rng, "ENABLED", True)
        got = trace(ov)
        assert all(torch.equal(a, b) for a, b in zip(want, got))


def test_non_finite_movers_go_to_torch(monkeypatch: pytest.MonkeyPatch) -> None:
    """A NaN or infinite coordinate follows torch's rule (its NaN rules), whole."""
    require_native_motion()
    city = paper_city()
    xy, step = grazing_movers(city, (500.0, 500.0), 4, 30, seed=5)
    xy[0, 0, 0] = float("nan")
    step[1, 2, 1] = float("inf")
    calls = []
    real = native_motion.move
    monkeypatch.setattr(native_motion, "move", lambda *a: calls.append(r := real(*a)) or r)
    want, got = torch_and_c(lambda: move(xy, step, (500.0, 500.0), city, _rng(4), "t"), monkeypatch)
    assert calls[-1] is None  # the C loop refused
    assert torch.equal(torch.nan_to_num(got[0]), torch.nan_to_num(want[0]))
    assert torch.equal(got[1], want[1])


def test_cities_with_other_pieces_keep_torchs_rule() -> None:
    """A triangle is not a rectangle: the C segment query has no Cyrus-Beck stage, so the
    rule stays torch's for such a city."""
    city = CityGeometry.from_buildings(
        [Building(box(0, 0, 10, 10), 20.0), Building(Polygon([(30, 0), (40, 0), (35, 9)]), 20.0)]
    )
    obs = obstacles(city, -math.inf, (50.0, 50.0), torch.float32)
    a = torch.full((4, 2), 20.0)
    assert native_motion.move(obs, (50.0, 50.0), a, a * 0 + 1, None, 8, lambda i: a) is None


def test_the_probes_refuse_other_arithmetic() -> None:
    """The loaders compare the kernels with torch (hypot) and with an independent reference
    (the hashes): a kernel that computes otherwise is refused."""

    def hypot_zero(n, xy, out) -> None:  # type: ignore[no-untyped-def]
        np.ctypeslib.as_array(out, (n,))[:] = 0.0

    assert "hypot" in native_motion._probe_mismatch(SimpleNamespace(aeronet_hypot=hypot_zero))

    def bits_zero(parts, kind, e, n, key, counter, sid, out, out2) -> None:  # type: ignore[no-untyped-def]
        ptr = ctypes.cast(out, ctypes.POINTER(ctypes.c_uint64))
        np.ctypeslib.as_array(ptr, (e * n,))[:] = 0

    assert "hashes" in native_rng._probe_mismatch(SimpleNamespace(aeronet_rng_draw=bits_zero))


def test_turned_off_the_world_loops_are_torchs_and_numpys(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``AERONET_NATIVE=0``: none of them loads, and each says so."""
    from aeronet.native import rpgm

    monkeypatch.setenv("AERONET_NATIVE", "0")
    for mod in (native_motion, native_rng, rpgm):
        monkeypatch.setattr(mod, "_STATE", {})
        assert mod.kernel() is None
        assert "turned off" in mod.status()
    assert build.enabled() is False


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16])
def test_c_draws_are_numpys(dtype: torch.dtype, monkeypatch: pytest.MonkeyPatch) -> None:
    """Uniforms and raw hashes of many shapes, keys and counters (a fork's too): the C loop's
    values are numpy's, bit for bit."""
    require_native_rng()
    rng = _rng(37, seed=11)
    rng.counter.add_(torch.arange(37) * 1000)
    fork = rng.fork(0x1234, repeats=3)
    for r in (rng, fork):
        for shape in ((1,), (27, 3), (5, 7, 2), (0,)):
            for index in (0, 3):
                monkeypatch.setattr(native_rng, "ENABLED", False)
                want_u = r.uniform("s", shape, dtype, index)
                want_b = r.bits("s", shape, index)
                monkeypatch.setattr(native_rng, "ENABLED", True)
                got_u, got_b = r.uniform("s", shape, dtype, index), r.bits("s", shape, index)
                assert got_u.dtype == want_u.dtype == dtype
                assert torch.equal(got_u, want_u) and torch.equal(got_b, want_b)
            monkeypatch.setattr(native_rng, "ENABLED", False)
            want_f = r.uniform_fields24("f", shape)
            monkeypatch.setattr(native_rng, "ENABLED", True)
            got_f = r.uniform_fields24("f", shape)
            assert all(torch.equal(a, b) for a, b in zip(got_f, want_f))
            assert got_f[0].shape == (r.num_envs, *shape)
    monkeypatch.setattr(rng_mod, "NUMPY_ON_CPU", False)  # and torch's own path agrees
    want_u = rng.uniform("s", (27, 3), dtype)
    monkeypatch.setattr(rng_mod, "NUMPY_ON_CPU", True)
    assert torch.equal(rng.uniform("s", (27, 3), dtype), want_u)


# ----------------------------------------------------------------------------------------
# The hybrid RPGM mobility's passes (aeronet.native.rpgm)
# ----------------------------------------------------------------------------------------
RPGM_CASES = {
    "paper": [],
    "resample": ["users.mobility.params.deviation=resample"],
    "always_join_and_leave": [
        "users.mobility.params.membership.params.p_join=1.0",
        "users.mobility.params.membership.params.p_leave=1.0",
        "users.mobility.params.membership.params.radius_m=8.0",
    ],
    "fixed": [
        "users.mobility.params.membership.name=fixed",
        "users.mobility.params.membership.params={radius_m: 20.0}",
    ],
    "fixed_unbounded": [
        "users.mobility.params.membership.name=fixed",
        "users.mobility.params.membership.params={radius_m: null}",
    ],
}


def _mobility_slots(overrides: list[str], scatter: bool, slots: int = 8):  # type: ignore[no-untyped-def]
    """``slots`` mobility steps from one state with torch's step, then with the C passes
    (the same RNG counters): both traces. ``scatter`` puts the users uniformly in the area
    first, so members start far from their RPs (their steps are capped, many leave)."""
    from aeronet.config import load_scenario
    from aeronet.core.simulator import Simulator
    from aeronet.native import rpgm
    from tests.conftest import ROOT

    sim = Simulator(load_scenario(ROOT / "scenarios" / "paper.yaml", overrides), 32, seed=4)
    if scatter:
        g = torch.Generator().manual_seed(2)
        sim.mob.user_xy_m.copy_(torch.rand(sim.mob.user_xy_m.shape, generator=g) * 500.0)
    traces = []
    for enabled in (False, True):
        rpgm.ENABLED = enabled
        try:
            state, counter, out = sim.mob, sim.rng.counter.clone(), []
            for _ in range(slots):
                state = sim.mobility.step(state, sim.rng)
                out.append(state)
                sim.rng.advance()
            sim.rng.counter.copy_(counter)
        finally:
            rpgm.ENABLED = True
        traces.append(out)
    return traces


def _fields(state) -> list[torch.Tensor]:  # type: ignore[no-untyped-def]
    return [state.user_xy_m, state.user_group, state.rp_xy_m, *state.extra.values()]


@pytest.mark.parametrize("scatter", [False, True], ids=["as-placed", "scattered"])
@pytest.mark.parametrize("case", list(RPGM_CASES))
def test_c_rpgm_steps_are_torchs(case: str, scatter: bool) -> None:
    """Users, groups, RPs, deviations, joins and leaves over 8 slots, for both deviation
    models and the built-in membership rules: the C passes' values are torch's, bit for bit;
    the cases join, leave and cap members' steps."""
    from aeronet.native import rpgm

    require_native(rpgm.kernel() is not None, rpgm.status(), "the C RPGM step")
    want, got = _mobility_slots(RPGM_CASES[case], scatter)
    for a, b in zip(want, got):
        assert [x.dtype for x in _fields(a)] == [x.dtype for x in _fields(b)]
        assert all(torch.equal(x, y) for x, y in zip(_fields(a), _fields(b)))
    joined = sum(int(s.extra["joined"].sum()) for s in want)
    left = sum(int(s.extra["left"].sum()) for s in want)
    if case in ("paper", "always_join_and_leave"):
        assert joined > 0 and left > 0


def test_a_plugins_membership_rule_keeps_torchs_step() -> None:
    """The C passes implement the built-in rules only: a plugin's rule (here a subclass that
    could override anything) runs torch's step."""
    from aeronet.config import load_scenario
    from aeronet.core.simulator import Simulator
    from aeronet.mobility.membership import DistanceProbabilistic
    from aeronet.native import rpgm
    from tests.conftest import ROOT

    require_native(rpgm.kernel() is not None, rpgm.status(), "the C RPGM step")
    sim = Simulator(load_scenario(ROOT / "scenarios" / "paper.yaml"), 4, seed=1)
    assert sim.mobility._step_native(sim.mob, sim.rng) is not None
    rule = sim.mobility.membership

    class Custom(DistanceProbabilistic):
        pass

    sim.mobility.membership = Custom(rule.params)
    assert sim.mobility._step_native(sim.mob, sim.rng) is None
