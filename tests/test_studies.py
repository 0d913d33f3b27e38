"""The study framework (aeronet.experiments.studies) and the Fig. 3-7 studies.

Unit tests run the figure and claim functions on synthetic arrays; the integration tests run
every study in quick mode with a stub ``policy_for`` (an untrained scripted linear policy).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from shapely.geometry import box

from aeronet.config import Scenario, StudySpec, with_overrides
from aeronet.experiments import fig3, fig4, fig5, fig6, plotting, timeseries
from aeronet.experiments.executor import Executor, LocalExecutor
from aeronet.experiments.studies import (
    StudyContext,
    StudyResult,
    run_study,
    study_types,
    validate_study,
)
from aeronet.interfaces import Building

ROOT = Path(__file__).resolve().parents[1]


def _ctx(tmp_path: Path, scenario: Scenario | None = None, **kw) -> StudyContext:
    return StudyContext(
        scenario=scenario or Scenario(), out_dir=tmp_path, log=lambda _m: None, **kw
    )


# ----------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------
def test_unknown_type_lists_known_types() -> None:
    with pytest.raises(ValueError, match="unknown study type 'nope'") as exc:
        validate_study(StudySpec(type="nope"), Scenario())
    for name in study_types():
        assert name in str(exc.value)


@pytest.mark.parametrize(
    ("type_", "params"),
    [
        ("trajectories", {"sed": 3}),  # unknown key
        ("altitude_speed_grid", {"altitudes_m": [-50.0]}),  # bound
        ("altitude_speed_grid", {"num_seeds": 0}),
        ("allocation_comparison", {"fronthaul_bps": []}),
        ("altitude_timeseries", {"settle_fraction": 1.5}),
        ("users_timeseries", {"num_users": "many"}),
    ],
)
def test_bad_params_raise_a_clear_error(type_: str, params: dict) -> None:
    with pytest.raises(ValueError, match=f"study type '{type_}': params") as exc:
        validate_study(StudySpec(type=type_, params=params), Scenario())
    if "sed" in params:  # an unknown key lists the known ones
        assert "unknown key 'sed'" in str(exc.value) and "num_seeds" in str(exc.value)


@pytest.mark.parametrize(
    ("type_", "params", "match"),
    [
        ("trajectories", {"planner": "autopilot"}, "unknown planner"),
        ("allocation_comparison", {"allocators": ["magic"]}, "unknown allocator"),
        ("allocation_comparison", {"allocators": ["equal"]}, "reference"),
        ("altitude_speed_grid", {"altitudes_m": [150.0, 100.0]}, "increasing"),
        ("altitude_timeseries", {"num_users": 5}, "group members"),
        ("users_timeseries", {"num_users": [5, 30]}, "group members"),
    ],
)
def test_params_checked_against_scenario(type_: str, params: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        validate_study(StudySpec(type=type_, params=params), Scenario())


def test_defaults_validate_and_validation_stays_light() -> None:
    """Config load validates studies: that must not import matplotlib or the simulator (whose
    plugins may be missing in a minimal install)."""
    code = (
        "import sys\n"
        "from aeronet.config import Scenario, StudySpec\n"
        "from aeronet.experiments.studies import study_types, validate_study\n"
        "for t in study_types(): validate_study(StudySpec(type=t), Scenario())\n"
        "heavy = [m for m in ('matplotlib', 'aeronet.core.simulator') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


# ----------------------------------------------------------------------------------------
# Figure and claim functions on synthetic arrays
# ----------------------------------------------------------------------------------------
def _synthetic_trace(n: int = 12, k: int = 6) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    users = 150 + np.cumsum(rng.normal(0, 2, (n, k, 2)), 0)
    group = np.tile(np.array([0, 0, 1, 1, -1, -1]), (n, 1))
    group[5:, 4] = 1  # user 4 joins group 1 at slot 5
    group[8:, 0] = -1  # user 0 leaves group 0 at slot 8
    rp = np.stack([users[:, :2].mean(1), users[:, 2:4].mean(1)], 1)
    uav = np.stack([np.linspace(100, 160, n), np.linspace(100, 150, n)], -1)[:, None]
    return {"uav_xy": uav, "user_xy": users, "group": group, "rp_xy": rp}


def test_membership_events() -> None:
    joined, left = fig3.membership_events(_synthetic_trace()["group"])
    assert list(zip(*np.nonzero(joined))) == [(5, 4)]
    assert list(zip(*np.nonzero(left))) == [(8, 0)]


def test_tracking_distances_and_claim(tmp_path: Path) -> None:
    tr = _synthetic_trace()
    near = {k: v[None] for k, v in tr.items()}
    far = dict(near, uav_xy=np.full_like(near["uav_xy"], 10.0))
    d = {"ppo": fig3.tracking_distances(near), "kmeans_hover": fig3.tracking_distances(far)}
    assert d["ppo"]["centroid"].shape == (1,)
    assert d["ppo"]["centroid"][0] < d["kmeans_hover"]["centroid"][0]
    claim = fig3.tracking_claim(d, "ppo", "kmeans_hover", _ctx(tmp_path))
    assert claim.verdict == "reproduced" and "m (ppo)" in claim.measured


def test_trajectory_figure_and_gif(tmp_path: Path) -> None:
    tr = _synthetic_trace()
    buildings = [Building(box(20, 20, 60, 70), 30.0), Building(box(200, 200, 240, 260), 55.0)]
    paths = fig3.plot_trajectories(
        tr, buildings, (300.0, 300.0), 1.0, tmp_path, "f3", "ppo", "note"
    )
    assert [p.suffix for p in paths] == [".png", ".pdf"] and all(
        p.stat().st_size > 0 for p in paths
    )
    gif = fig3.animate(
        tr, buildings, (300.0, 300.0), 1.0, tmp_path / "figures" / "f3.gif", max_frames=6
    )
    assert gif.read_bytes()[:3] == b"GIF"


def test_grid_claims_follow_the_numbers(tmp_path: Path) -> None:
    hs, vs = [50.0, 100.0, 150.0, 200.0, 250.0], [5.0, 10.0, 20.0, 30.0, 40.0]
    h_curve = np.array([40.0, 60.0, 80.0, 70.0, 50.0])
    v_curve = np.array([0.8, 0.95, 1.0, 1.01, 1.0])
    peaked = {"ppo": h_curve[:, None] * v_curve[None], "greedy": h_curve[:, None] * np.ones(5)}
    claims = fig4.grid_claims(hs, vs, peaked, ("ppo", "greedy"), _ctx(tmp_path))
    assert [c.verdict for c in claims] == ["reproduced", "reproduced"]
    monotone = {"ppo": np.arange(25, dtype=float).reshape(5, 5)}
    claims = fig4.grid_claims(hs, vs, monotone, ("ppo",), _ctx(tmp_path))
    assert claims[0].verdict == "not reproduced"  # best H at the top edge
    paths = fig4.plot_grid(hs, vs, peaked, tmp_path, "f4", note="synthetic")
    assert all(p.exists() for p in paths)


def _fake_comparison(n: int = 30) -> dict:
    t = np.linspace(0, 1, n)[None]
    exact = 150 + 20 * np.sin(6 * t)
    ok = np.ones((1, n), bool)

    def entry(rate: np.ndarray, qos: np.ndarray = ok, cap_mbps: float = 500.0) -> dict:
        return {
            "sum_rate_bps": rate * 1e6,
            "qos_ok": qos,
            "feasible": qos,
            "at_cap": rate >= cap_mbps * (1 - 1e-3),
            "ms_per_cell": np.asarray(0.1),
        }

    hi = {
        "qos_heuristic": entry(exact * 0.99),
        "dual_ascent": entry(exact * 0.97),
        "exact": entry(exact),
    }
    capped = np.minimum(exact, 150.0)  # binds in about half of the slots
    bad = ok.copy()
    bad[0, ::3] = False
    lo = {
        "qos_heuristic": entry(capped * 0.99, cap_mbps=150.0),
        "dual_ascent": entry(capped * 0.6, bad, cap_mbps=150.0),
        "exact": entry(capped, cap_mbps=150.0),
    }
    return {500e6: hi, 150e6: lo}


def test_allocation_summary_claims_and_figure(tmp_path: Path) -> None:
    res = _fake_comparison()
    s = fig5.summarize_comparison(res, "exact")
    assert s["cf500_exact_gap_to_exact"] == 0.0
    assert s["cf150_dual_ascent_gap_to_exact"] == pytest.approx(0.4)
    assert s["cf150_dual_ascent_qos_met_share"] == pytest.approx(2 / 3)
    assert s["cf150_dual_ascent_binding_gap_to_exact"] == pytest.approx(0.4)
    assert 0.4 < s["cf150_exact_at_cf_share"] < 0.6
    params = fig5.AllocationStudy.Params(fronthaul_bps=(500e6, 150e6))
    claims = fig5.make_claims(s, params, _ctx(tmp_path))
    assert [c.verdict for c in claims] == ["reproduced", "reproduced"]
    assert "40.00%" in claims[1].measured and "binds" in claims[1].measured
    assert all(p.exists() for p in fig5.plot_allocation(res, "exact", 1.0, tmp_path, "f5"))
    rows = fig5.slot_rows(res, [7], 1.0, "exact")
    assert len(rows) == 2 * 3 * 30 and rows[0]["seed"] == 7
    # a dual ascent at the optimum is not "poor"; a sweep whose caps never bind is not judged
    good = {cf: {**per, "dual_ascent": per["exact"]} for cf, per in res.items()}
    s_good = fig5.summarize_comparison(good, "exact")
    assert fig5.make_claims(s_good, params, _ctx(tmp_path))[1].verdict == "not reproduced"
    loose = fig5.make_claims(s, fig5.AllocationStudy.Params(fronthaul_bps=(500e6,)), _ctx(tmp_path))
    assert loose[1].verdict == "not reproduced" and "no cap of the sweep binds" in loose[1].measured
    # the heuristic 22 % below the optimum: a finding, and "not reproduced" against dual ascent
    far = {
        cf: {
            **per,
            "qos_heuristic": {**per["exact"], "sum_rate_bps": per["exact"]["sum_rate_bps"] * 0.78},
        }
        for cf, per in good.items()
    }
    c5a = fig5.make_claims(fig5.summarize_comparison(far, "exact"), params, _ctx(tmp_path))[0]
    assert c5a.verdict == "not reproduced" and "finding" in c5a.reason and "22.0%" in c5a.reason


def test_timeseries_stats_trend_and_figure(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    series = [100 + amp * rng.standard_normal((3, 40)) for amp in (8.0, 4.0, 2.0)]
    stats = [timeseries.series_stats(s, 0.5) for s in series]
    assert stats[0]["window_slots"] == 20
    assert stats[0]["std_within_mbps"] > stats[2]["std_within_mbps"]
    sweep = timeseries.Sweep("uav.altitude_m", [60.0, 150.0, 300.0], series, 1.0, 0.5, stats)
    claim = timeseries.trend_claim("Fig. 6", "x", sweep, "std_within_mbps", -1, "H", _ctx(tmp_path))
    assert claim.verdict == "reproduced" and "rho = -1.00" in claim.measured
    # The best H is the one of largest mean; the verdict follows the top H's loss against it.
    means = [st["mean_mbps"] for st in stats]
    loss = (max(means) - means[-1]) / max(means)
    want = "reproduced" if loss >= 0.01 else "partly" if loss > 0 else "not reproduced"
    assert fig6.height_loss_claim(sweep, _ctx(tmp_path)).verdict == want
    paths = timeseries.plot_timeseries(
        sweep, "H", " m", "std_within_mbps", "std [Mbps]", tmp_path, "f6", "t"
    )
    assert all(p.exists() for p in paths)


def test_spearman_and_csv(tmp_path: Path) -> None:
    assert plotting.spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert np.isnan(plotting.spearman([1], [2]))
    p = plotting.write_csv(tmp_path / "x.csv", [{"a": 1.23456789, "b": True}, {"a": 2, "c": "z"}])
    assert plotting.read_csv(p) == [
        {"a": "1.23457", "b": "1", "c": ""},
        {"a": "2", "b": "", "c": "z"},
    ]


# ----------------------------------------------------------------------------------------
# Every study end to end, quick mode
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def paper() -> Scenario:
    from aeronet.config import load_scenario

    # The study machinery under test, on eq. (13) observations (the stub policies' size; the
    # look-ahead map is the learner's business, tested in test_lookahead.py).
    from aeronet.planners.ppo import EQ13_OVERRIDES

    return load_scenario(ROOT / "scenarios" / "paper.yaml", list(EQ13_OVERRIDES))


@pytest.fixture
def stub_policy_for(tmp_path: Path):
    """``policy_for`` that trains nothing: a scripted Linear(obs_dim, 2) per observation size."""
    calls: list[tuple[int, int | None]] = []
    parents: list[Path | None] = []

    def policy_for(sc: Scenario, iterations: int | None, init_from: Path | None = None) -> Path:
        dim = 2 * sc.uav.count + 2 * sc.users.num_users
        calls.append((dim, iterations))
        parents.append(init_from)
        path = tmp_path / "policies" / f"linear{dim}.pt"
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            torch.manual_seed(dim)
            lin = torch.nn.Linear(dim, 2)
            torch.jit.script(lin).save(str(path))
        return path

    policy_for.calls = calls  # type: ignore[attr-defined]
    policy_for.parents = parents  # type: ignore[attr-defined]
    return policy_for


def _check_result(res: StudyResult, name: str, out: Path, n_claims: int) -> None:
    assert {p.name for p in res.figures} >= {f"{name}.png", f"{name}.pdf"}
    assert all(p.is_file() and p.parent == out / "figures" for p in res.figures)
    assert res.csvs and all(p.is_file() and p.parent == out / "studies" for p in res.csvs)
    assert len(res.claims) == n_claims
    for c in res.claims:
        assert c.verdict in ("reproduced", "partly", "not reproduced") and c.measured
        assert any(ch.isdigit() for ch in c.measured)
    assert res.summary["runtime_s"] > 0
    if name in ("fig6", "fig7"):
        assert_trend_verdict(res, "H" if name == "fig6" else "K", +1 if name == "fig7" else -1)


def assert_trend_verdict(res: StudyResult, short: str, sign: int) -> None:
    """The first claim's verdict, recomputed here from the summary's per-value statistics
    (scipy's Spearman rho and the documented rule: reproduced iff sign * rho >= 0.7, partly iff
    > 0), so a wrong verdict fails whatever the quick run's numbers are."""
    from scipy.stats import spearmanr

    metric = {"H": "std_within_mbps", "K": "cv_within"}[short]
    pairs = sorted(
        (float(k[len(short) : -len(metric) - 1]), v)
        for k, v in res.summary.items()
        if k.startswith(short) and k.endswith("_" + metric)
    )
    assert len(pairs) >= 2, res.summary
    rho = spearmanr([p[0] for p in pairs], [p[1] for p in pairs]).statistic
    expected = (
        "not reproduced"
        if not np.isfinite(rho) or sign * rho <= 0
        else "reproduced"
        if sign * rho >= 0.7
        else "partly"
    )
    assert res.claims[0].verdict == expected, (pairs, rho)
    if short == "H":  # Fig. 6's second claim: the highest H >= 1% below the best H
        means = [v for _, v in sorted(
            (float(k[1 : -len("_mean_mbps")]), v)
            for k, v in res.summary.items()
            if k.startswith("H") and k.endswith("_mean_mbps")
        )]  # fmt: skip
        loss = (max(means) - means[-1]) / max(max(means), 1e-12)
        want = "reproduced" if loss >= 0.01 else "partly" if loss > 0 else "not reproduced"
        assert res.claims[1].verdict == want, (means, loss)


STUDIES = [
    ("fig3", "trajectories", {"planner": "ppo", "num_seeds": 2}, 1),
    ("fig4", "altitude_speed_grid", {"planners": ["ppo", "centroid"], "num_seeds": 2}, 2),
    ("fig5", "allocation_comparison", {"num_seeds": 2}, 2),
    ("fig6", "altitude_timeseries", {"num_seeds": 2}, 2),
    ("fig7", "users_timeseries", {"num_seeds": 2}, 1),
    ("robustness", "robustness", {"num_seeds": 2, "sweep_seeds": 2, "fig5_seeds": 1}, 6),
]


@pytest.mark.parametrize(("name", "type_", "params", "n_claims"), STUDIES)
def test_study_quick(paper, stub_policy_for, tmp_path, name, type_, params, n_claims) -> None:
    ctx = _ctx(tmp_path, paper, quick=True, policy_for=stub_policy_for)
    res = run_study(name, StudySpec(type=type_, params=params), ctx)
    _check_result(res, name, tmp_path, n_claims)
    if name == "fig3":
        assert (tmp_path / "figures" / "fig3.gif").read_bytes()[:3] == b"GIF"
    # quick runs skip fine-tuning: fig4 reuses the main policy, fig6 the K = 20 base policy;
    # fig7 trains each K from scratch (the capped budget); K = 20 -> 42 inputs, K = 22 -> 46
    expected = {
        "fig4": [(46, None)],
        "fig6": [(42, 2)],
        "fig7": [(42, 2), (62, 2)],
        "robustness": [(46, None)],  # quick: the main policy in every regime
    }
    if name in expected:
        assert stub_policy_for.calls == expected[name]
        assert not any(stub_policy_for.parents)
        assert (tmp_path / "studies" / f"{name}.cells.jsonl").is_file()


def test_finetuned_cells_start_from_their_parent(paper, stub_policy_for, tmp_path) -> None:
    """Full mode (tiny grids): fig4 fine-tunes the main policy per cell, fig6 fine-tunes one
    K-user policy trained from scratch per altitude; every policy before any cell runs."""
    sc = with_overrides(paper, ["world.horizon_slots=4"])
    ctx = _ctx(tmp_path, sc, policy_for=stub_policy_for)
    grid = {
        "altitudes_m": [100.0, 150.0],
        "speeds_mps": [10.0],
        "num_seeds": 1,
        "planners": ["ppo", "centroid"],
        "train_iterations": 3,
        "train_num_envs": 16,
    }
    res = run_study("fig4", StudySpec(type="altitude_speed_grid", params=grid), ctx)
    main = tmp_path / "policies" / "linear46.pt"
    assert stub_policy_for.calls == [(46, None), (46, 3), (46, 3)]
    assert stub_policy_for.parents == [None, main, main]
    assert res.summary["ppo_train_iterations_per_cell"] == 3
    assert "fine-tuned for 3 PPO iterations" in res.claims[0].reason
    rows = plotting.read_csv(tmp_path / "studies" / "fig4_grid.csv")
    assert [(r["altitude_m"], r["planner"]) for r in rows] == [
        ("100", "ppo"),
        ("100", "centroid"),
        ("150", "ppo"),
        ("150", "centroid"),
    ]
    stub_policy_for.calls.clear()
    stub_policy_for.parents.clear()
    sweep = {
        "altitudes_m": [60.0, 200.0],
        "num_seeds": 2,
        "train_iterations": 5,
        "finetune_iterations": 4,
    }
    res = run_study("fig6", StudySpec(type="altitude_timeseries", params=sweep), ctx)
    base = tmp_path / "policies" / "linear42.pt"
    assert stub_policy_for.calls == [(42, 5), (42, 4), (42, 4)]
    assert stub_policy_for.parents == [None, base, base]
    assert "fine-tuned for 4 iterations" in res.claims[0].reason


# ----------------------------------------------------------------------------------------
# The executor seam: identical tables on every executor, resumable studies
# ----------------------------------------------------------------------------------------
class RecordingExecutor(Executor):
    """The serial executor, remembering which cells it was asked to compute."""

    def __init__(self) -> None:
        self.ran: list[dict] = []

    def submit_all(self, cells, on_result) -> None:
        self.ran.extend(c.key for c in cells)
        super().submit_all(cells, on_result)


def _tables(out: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted((out / "studies").glob("*.csv"))}


QUICK_EXEC = [
    ("fig4", "altitude_speed_grid", {"planners": ["ppo", "centroid"], "num_seeds": 2}),
    ("fig6", "altitude_timeseries", {"num_seeds": 2}),
]


@pytest.mark.parametrize(("name", "type_", "params"), QUICK_EXEC)
def test_serial_and_local_executors_write_identical_tables(
    paper, stub_policy_for, tmp_path, name, type_, params
) -> None:
    spec = StudySpec(type=type_, params=params)
    tables = {}
    for label, executor in (("serial", Executor()), ("local", LocalExecutor(workers=2))):
        out = tmp_path / label
        ctx = _ctx(out, paper, quick=True, policy_for=stub_policy_for, executor=executor)
        try:
            run_study(name, spec, ctx)
        finally:
            executor.close()
        tables[label] = _tables(out)
        cells = (out / "studies" / f"{name}.cells.jsonl").read_text().splitlines()
        # 2x2 grid cells x 2 planners; 2 H, each one cell holding both seeds
        assert len(cells) == {"fig4": 8, "fig6": 2}[name]
    assert tables["serial"] and tables["serial"] == tables["local"]


def test_interrupted_study_computes_only_the_missing_cells(
    paper, stub_policy_for, tmp_path
) -> None:
    spec = StudySpec(
        type="altitude_speed_grid", params={"planners": ["ppo", "centroid"], "num_seeds": 2}
    )

    def ctx(executor: Executor) -> StudyContext:
        return _ctx(tmp_path, paper, quick=True, policy_for=stub_policy_for, executor=executor)

    first = RecordingExecutor()
    run_study("fig4", spec, ctx(first))
    assert len(first.ran) == 8
    before = _tables(tmp_path)
    store = tmp_path / "studies" / "fig4.cells.jsonl"
    lines = store.read_text().splitlines()
    # "interrupted": two cells lost, the last line cut mid-write
    kept = [line for i, line in enumerate(lines) if i not in (1, 3)]
    store.write_text("\n".join(kept) + "\n" + lines[3][: len(lines[3]) // 2])
    rerun = RecordingExecutor()
    run_study("fig4", spec, ctx(rerun))
    lost = [json.loads(lines[i])["key"] for i in (1, 3)]
    assert sorted(map(json.dumps, rerun.ran)) == sorted(map(json.dumps, lost))
    assert _tables(tmp_path) == before  # the same tables from cached and recomputed cells
    again = RecordingExecutor()
    run_study("fig4", spec, ctx(again))
    assert again.ran == []


def test_fig5_exact_dominates(paper, tmp_path) -> None:
    """Where every allocator meets every QoS target without slack, no one beats the optimum."""
    sc = with_overrides(paper, ["world.horizon_slots=15"])
    seeds = [paper.evaluation.seed_start, paper.evaluation.seed_start + 1]
    gain, active, bctx = fig5.record_channels(sc, "centroid", {}, seeds)
    allocs = fig5.build_allocators(sc, ("qos_heuristic", "dual_ascent", "exact", "equal"), bctx)
    for cf in (500e6, 200e6):
        per = fig5.compare_allocators(gain, active, sc, cf, allocs)
        ex = per["exact"]["sum_rate_bps"]
        assert np.all(ex <= cf * (1 + 1e-3))
        for name, r in per.items():
            both = r["qos_ok"] & r["feasible"] & per["exact"]["feasible"]
            assert np.all(r["sum_rate_bps"][both] <= ex[both] * (1 + 1e-3) + 1e3), name


def test_fig5_deterministic(paper) -> None:
    sc = with_overrides(paper, ["world.horizon_slots=5"])
    a = fig5.record_channels(sc, "centroid", {}, [3])[0]
    b = fig5.record_channels(sc, "centroid", {}, [3])[0]
    assert torch.equal(a, b)
