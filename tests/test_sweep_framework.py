"""The study framework (aeronet.experiments.sweep): stages run in order, cells follow the plan,
tables become CSVs, claims and summary reach the result. A fake executor answers the cells, so
nothing is simulated."""

from __future__ import annotations

from pathlib import Path

from aeronet.config import Scenario
from aeronet.experiments import plotting
from aeronet.experiments.executor import Executor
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


def test_cell_per_seed_and_grouping(tmp_path: Path) -> None:
    class PerSeed(Toy):
        cell_per_seed = True

    study = PerSeed(PerSeed.Params())
    ctx = _ctx(tmp_path)
    plan = study.sweep(ctx, study.params, "t")
    cells = study.cells(ctx, study.params, "t", plan)
    assert [c.key for c in cells] == [
        {"value": 1.0, "seed": 7},
        {"value": 1.0, "seed": 8},
        {"value": 2.0, "seed": 7},
        {"value": 2.0, "seed": 8},
    ]
    assert all(len(c.seeds) == 1 for c in cells)
    grouped = per_seed_results(plan, list(range(4)))
    assert grouped == [[0, 1], [2, 3]]
    assert isinstance(ctx.scenario, Scenario)
