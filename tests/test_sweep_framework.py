"""The study framework (aeronet.experiments.sweep): stages run in order, cells follow the plan,
tables become CSVs, claims and summary reach the result. A fake executor answers the cells, so
nothing is simulated."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, replace
from pathlib import Path

import pytest

from aeronet.config import Scenario, load_scenario
from aeronet.experiments import plotting
from aeronet.experiments.executor import Cell, Executor
from aeronet.experiments.studies import Claim, StudyContext, StudyParams
from aeronet.experiments.sweep import SweepPlan, SweepPoint, SweepStudy, Table, per_seed_results


class EchoExecutor(Executor):
    """Answers each cell with its first seed as the 'sum rate'."""

    def submit_all(self, cells, on_result) -> None:
        for c in cells:
            on_result(
                {
                    "id": c.cell_id,
                    "key": c.key,
                    "summary": {"mean_sum_rate_mbps": float(c.seeds[0]), "qos_satisfaction": 1.0},
                }
            )


class Toy(SweepStudy):
    class Params(StudyParams):
        values: tuple[float, ...] = (1.0, 2.0)

    calls: list[str]

    def sweep(self, ctx, params, name):
        self.calls = ["sweep"]
        points = [
            SweepPoint({"value": v}, ctx.scenario, "kmeans_hover") for v in ctx.grid(params.values)
        ]
        return SweepPlan(points, [7, 8], how="no ppo")

    def table(self, ctx, params, name, plan, results):
        self.calls.append("table")
        rows = [{"key": str(r["key"]), "rate": r["summary"]["mean_sum_rate_mbps"]} for r in results]
        return Table([r["summary"]["mean_sum_rate_mbps"] for r in results], {"rows": rows})

    def figure(self, ctx, params, name, plan, table):
        self.calls.append("figure")
        return []

    def claims(self, ctx, params, name, plan, table):
        self.calls.append("claims")
        return [Claim("Toy", "x", f"{table.data}", "reproduced", plan.how)]

    def summary(self, ctx, params, plan, table):
        return {"n": float(len(table.data))}


def _ctx(tmp_path: Path) -> StudyContext:
    return StudyContext(Scenario(), tmp_path, log=lambda _m: None, executor=EchoExecutor())


def test_stages_run_in_order_and_fill_the_result(tmp_path: Path) -> None:
    study = Toy(Toy.Params())
    res = study.run(_ctx(tmp_path), study.params, "toy")
    assert study.calls == ["sweep", "table", "figure", "claims"]
    assert res.summary == {"n": 2.0} and res.claims[0].reason == "no ppo"
    assert [p.name for p in res.csvs] == ["toy_rows.csv"]
    rows = plotting.read_csv(res.csvs[0])
    assert [r["rate"] for r in rows] == ["7", "7"]  # one cell per point, holding both seeds


def test_per_seed_cells_hold_every_seed_and_group_by_point(tmp_path: Path) -> None:
    class PerSeed(Toy):
        per_seed = True

    study = PerSeed(PerSeed.Params())
    ctx = _ctx(tmp_path)
    plan = study.sweep(ctx, study.params, "t")
    cells = study.cells(ctx, study.params, "t", plan)
    assert [c.key for c in cells] == [{"value": 1.0}, {"value": 2.0}]
    assert all(c.seeds == (7, 8) and c.per_seed for c in cells)
    rows = [{"key": c.key, "per_seed": [{"seed": s} for s in c.seeds]} for c in cells]
    assert per_seed_results(rows) == [[{"seed": 7}, {"seed": 8}]] * 2
    with pytest.raises(ValueError, match="per-seed"):
        per_seed_results([{"key": {"value": 1.0}, "summary": {}}])
    assert isinstance(ctx.scenario, Scenario)
    # a plain cell keeps the id it had before the field existed (resumed runs find it)
    plain = replace(cells[0], per_seed=False)
    legacy = {k: v for k, v in asdict(plain).items() if k != "per_seed"}
    blob = json.dumps(legacy, sort_keys=True, default=str).encode()
    assert plain.cell_id == hashlib.sha256(blob).hexdigest()[:20] != cells[0].cell_id


def test_a_per_seed_cell_gives_each_seed_the_numbers_of_its_own_cell(paper_yaml) -> None:
    """Batched seeds with ``per_seed`` return, per seed, exactly the summary and series of a
    cell of that seed alone (the planners are batch-invariant: tests/test_batch_invariance)."""
    s = load_scenario(paper_yaml, ["world.horizon_slots=5"]).to_dict()
    spec = {"name": "greedy", "params": {}}
    both = Cell("t", {"v": 1}, s, spec, (3, 4), per_seed=True).run()
    assert [r["seed"] for r in both["per_seed"]] == [3, 4]
    for r in both["per_seed"]:
        alone = Cell("t", {"v": 1}, s, spec, (r["seed"],)).run()
        assert r["summary"] == alone["summary"] and r["series"] == alone["series"]
    assert "per_seed" not in Cell("t", {"v": 1}, s, spec, (3, 4)).run()
