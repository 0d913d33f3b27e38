"""The main job end to end: ``--quick`` artefacts, trace schema and physics, bad input, resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from shapely.geometry import Point, shape

from aeronet.run import main
from tests.conftest import ROOT

PAPER = str(ROOT / "scenarios" / "paper.yaml")
TRACE_KEYS_NK = (
    "bandwidth_hz",
    "power_w",
    "slack_bps",
    "rate_bps",
    "planned_rate_bps",
    "outage",
    "los",
    "pathloss_gain",
    "fading_power",
    "serving_uav",
    "group",
)
SCALARS = (
    "dt_s",
    "altitude_m",
    "v_max_mps",
    "area_m",
    "bandwidth_max_hz",
    "power_max_w",
    "rate_min_bps",
    "fronthaul_bps",
    "noise_psd_w_per_hz",
    "csi",
)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "quick"
    cache = tmp_path_factory.mktemp("cache")
    rc = main([PAPER, "--quick", "--out", str(out), "--cache-dir", str(cache), "--quiet"])
    assert rc == 0
    return out


def test_quick_run_writes_every_artefact(quick_run):
    out = quick_run
    assert json.loads((out / "run.json").read_text())["status"] == "complete"
    for name in (
        "config.yaml",
        "city.geojson",
        "report.md",
        "planners.csv",
        "run.log",
        "policy/checkpoint.pt",
        "policy/policy.pt",
        "policy/training_curve.csv",
    ):
        assert (out / name).is_file(), name
    for fig in ("fig3", "fig4", "fig5", "fig6", "fig7"):
        assert (out / "figures" / f"{fig}.png").is_file() and (
            out / "figures" / f"{fig}.pdf"
        ).is_file()
    assert (out / "figures" / "fig3.gif").is_file()
    assert list((out / "studies").glob("*.csv"))
    report = (out / "report.md").read_text()
    for needle in ("Planner comparison", "paper's claim", "fig5", "reproduced"):
        assert needle in report
    table = (out / "planners.csv").read_text()
    for planner in ("ppo", "kmeans_hover", "centroid", "greedy", "random"):
        assert planner in table
    city = json.loads((out / "city.geojson").read_text())
    assert city["features"] and all("height_m" in f["properties"] for f in city["features"])


def test_traces_obey_schema_and_physics(quick_run):
    traces = sorted((quick_run / "traces").glob("*.npz"))
    assert {p.name.split("_seed")[0] for p in traces} >= {"ppo", "greedy", "random"}
    buildings = [
        shape(f["geometry"])
        for f in json.loads((quick_run / "city.geojson").read_text())["features"]
    ]
    for path in traces:
        t = np.load(path)
        n, k = t["rate_bps"].shape
        u = t["uav_xy"].shape[1]
        assert t["uav_xy"].shape == (n, u, 2) and t["user_xy"].shape == (n, k, 2)
        assert t["rp_xy"].shape[0] == n and t["feasible"].shape == (n,)
        assert t["reward"].shape == (n, u)
        for key in TRACE_KEYS_NK:
            assert t[key].shape == (n, k), key
        for key in SCALARS:
            assert key in t, key
        b, p, s, r = t["bandwidth_hz"], t["power_w"], t["slack_bps"], t["rate_bps"]
        # Budgets per slot (one UAV here) and non-negativity.
        assert (b >= 0).all() and (p >= 0).all()
        assert (b.sum(1) <= t["bandwidth_max_hz"] * (1 + 1e-5)).all()
        assert (p.sum(1) <= t["power_max_w"] * (1 + 1e-5)).all()
        assert (r.sum(1) <= t["fronthaul_bps"] * (1 + 1e-4)).all()
        assert (s >= -1e-6).all() and (s <= t["rate_min_bps"] / 10 * (1 + 1e-5)).all()
        # Rates recomputed from b, p and the gains as the trace's CSI mode says (README):
        # planned <= Shannon on the planning gain, delivered = planned or, under statistical
        # CSI, min(planned, Shannon on |g|^2); QoS of the plan where feasible.
        csi = str(t["csi"])
        fading = t["fading_power"] if csi == "instantaneous" else np.ones_like(t["fading_power"])

        def shannon(g2: np.ndarray, t=t, b=b, p=p) -> np.ndarray:
            gain = t["pathloss_gain"] * g2 / t["noise_psd_w_per_hz"]
            return np.where(b > 0, b * np.log2(1 + gain * p / np.maximum(b, 1e-30)), 0.0)

        planned = t["planned_rate_bps"]
        assert (planned <= shannon(fading) * (1 + 1e-3) + 1.0).all()
        if csi == "statistical":
            want = np.minimum(planned, shannon(t["fading_power"]))
            np.testing.assert_allclose(r, want, rtol=1e-3, atol=1.0)
        else:
            np.testing.assert_array_equal(r, planned)
        ok = t["feasible"]
        assert (planned[ok] >= (t["rate_min_bps"] - s[ok]) * (1 - 1e-3)).all()
        # UAV speed and the area.
        step = np.linalg.norm(np.diff(t["uav_xy"], axis=0), axis=-1)
        assert (step <= t["v_max_mps"] * t["dt_s"] * (1 + 1e-4)).all()
        assert (t["user_xy"] >= 0).all() and (t["user_xy"] <= t["area_m"]).all()
        # Users never inside a building (independent check with shapely on a sample).
        for xy in t["user_xy"][:: max(1, n // 5)].reshape(-1, 2):
            pt = Point(*xy)
            assert not any(bd.contains(pt) for bd in buildings)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["missing.yaml"], "not found"),
        ([PAPER, "--set", "uav.altitud_m=5"], "unknown key"),
        ([PAPER, "--set", "uav.altitude_m"], "KEY=VALUE"),
        ([PAPER, "--study", "fig99"], "fig99"),
        ([PAPER, "--device", "cuda"], "cuda"),
    ],
)
def test_bad_input_exits_with_one_clear_line(args, needle, tmp_path, capsys):
    if "--device" in args and torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    out = tmp_path / "run"
    rc = main([*args, "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("aeronet: error:") and needle in err
    assert "Traceback" not in err
    assert not (out / "run.json").exists()  # nothing left that looks like a run


def test_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    rc = main([PAPER, "--out", str(blocker / "run"), "--quiet"])
    assert rc == 2 and "not writable" in capsys.readouterr().err


def test_complete_run_is_never_overwritten(quick_run, capsys):
    rc = main([PAPER, "--quick", "--out", str(quick_run), "--quiet"])
    assert rc == 2 and "complete run" in capsys.readouterr().err


def test_interrupted_training_resumes_from_its_checkpoint(tmp_path, monkeypatch, capsys):
    import aeronet.train as train

    out, cache = tmp_path / "run", tmp_path / "cache"
    args = [
        PAPER,
        "--quick",
        "--no-studies",
        "--out",
        str(out),
        "--cache-dir",
        str(cache),
        "--quiet",
        "--set",
        "train.iterations=4",
    ]
    real_save = train._save
    saves = []

    def interrupting_save(runner, path, iteration, curve, scenario):
        real_save(runner, path, iteration, curve, scenario)
        saves.append(iteration)
        if iteration == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(train, "_save", interrupting_save)
    assert main(args) == 130
    assert json.loads((out / "run.json").read_text())["status"] == "running"
    assert saves == [1, 2]
    monkeypatch.setattr(train, "_save", real_save)
    assert main(args) == 0
    log = (out / "run.log").read_text()
    assert "resuming" in log and "resuming from checkpoint" in log
    ckpt = torch.load(out / "policy" / "checkpoint.pt", weights_only=False)
    assert ckpt["infos"]["iteration"] == 4
    assert [row["iteration"] for row in ckpt["infos"]["curve"]] == [1, 2, 3, 4]


def test_stage_two_on_a_process_pool_gives_the_serial_rollouts(paper_yaml):
    """Stage 2 runs its planners on a process pool (local executor, CPU, not --quick): each
    planner's rollout is the one the main process computes, bit for bit, in planner order."""
    from types import SimpleNamespace

    from aeronet.config import PluginSpec, load_scenario
    from aeronet.experiments.executor import LocalExecutor
    from aeronet.experiments.pipeline import _planner_rollouts

    s = load_scenario(paper_yaml, ["world.horizon_slots=4", "evaluation.num_envs=2"])
    jobs = [(PluginSpec(name=n), {}) for n in ("greedy", "random", "centroid")]
    seeds = [10000, 10001, 10002]

    pool = LocalExecutor(workers=2)

    def rollouts(executor: str) -> list:
        opts = SimpleNamespace(executor=executor, quick=False)
        run = SimpleNamespace(scenario=s, opts=opts, cell_executor=lambda: pool)
        return list(_planner_rollouts(run, jobs, seeds))

    try:
        pooled, serial = rollouts("local"), rollouts("serial")
        assert pool._pool is not None  # the run's cell executor's workers ran them
    finally:
        pool.close()
    assert [r.planner for r in pooled] == ["greedy", "random", "centroid"]
    for a, b in zip(pooled, serial):
        assert a.seeds == b.seeds and a.arrays.keys() == b.arrays.keys()
        for k in a.arrays:
            assert np.array_equal(a.arrays[k], b.arrays[k]), (a.planner, k)
