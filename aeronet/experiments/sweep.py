"""The study framework's skeleton: sweep -> cells -> table -> figure -> claims.

Every figure study runs the same five stages (:meth:`StagedStudy.run`); a figure module writes
only its own:

1. :meth:`~StagedStudy.sweep` -- the points: scenario variants and their planners, with every
   ``ppo`` policy trained here, before anything is evaluated (a :class:`SweepPlan`). It must
   only plan: the pipeline also calls it with a context that trains nothing, to learn every
   policy the run needs before stage 1 (:mod:`aeronet.experiments.training_plan`);
2. :meth:`~StagedStudy.measure` -- the evaluation. In a :class:`SweepStudy` these are executor
   cells (:meth:`~SweepStudy.cells`: one per point holding every seed, batched; with
   :attr:`~SweepStudy.per_seed` it also returns each seed's own results), run on
   ``ctx.executor`` and cached in
   ``studies/<name>.cells.jsonl``; a study that needs more than a cell's summary (Fig. 3's
   traced rollouts, Fig. 5's allocators on recorded channels) measures in process;
3. :meth:`~StagedStudy.table` -- the results as numbers (:class:`Table`: the study's own data
   for the later stages, and the CSV rows written to ``studies/<name>_<table>.csv``);
4. :meth:`~StagedStudy.figure` -- the figure files (``figures/<name>.png/.pdf``);
5. :meth:`~StagedStudy.claims` -- the paper's claims next to the measurement, and
   :meth:`~StagedStudy.summary` -- scalar numbers for the report.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from aeronet.config import Scenario
from aeronet.experiments import plotting
from aeronet.experiments.executor import Cell
from aeronet.experiments.studies import Claim, Study, StudyContext, StudyParams, StudyResult


@dataclass
class SweepPoint:
    """One point of a sweep: its key (the swept coordinates, e.g. ``{"value": 100.0}``), the
    scenario variant there, and the planner flown with its params (e.g. ``policy_path``)."""

    key: dict[str, Any]
    variant: Scenario
    planner: str
    planner_params: dict[str, Any] = field(default_factory=dict)


@dataclass
class SweepPlan:
    """Stage 1's output: the points in cell order, the evaluation seeds, and ``how`` the
    ``ppo`` policies were obtained ("" without ppo), for figure notes and claim reasons."""

    points: list[SweepPoint]
    seeds: list[int]
    how: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class Table:
    """Stage 3's output: ``data`` for the figure and the claims (the study's own type) and
    ``csvs``: table name -> rows, written as ``studies/<study>_<table>.csv`` in this order."""

    data: Any
    csvs: dict[str, list[dict[str, Any]]] = field(default_factory=dict)


class StagedStudy(Study):
    """A study run as sweep -> measure -> table -> figure -> claims (the module docstring)."""

    def run(self, ctx: StudyContext, params: Any, name: str) -> StudyResult:
        plan = self.sweep(ctx, params, name)
        results = self.measure(ctx, params, name, plan)
        table = self.table(ctx, params, name, plan, results)
        csvs = [
            plotting.write_csv(ctx.tables / f"{name}_{t}.csv", rows)
            for t, rows in table.csvs.items()
        ]
        figures = self.figure(ctx, params, name, plan, table)
        claims = self.claims(ctx, params, name, plan, table)
        return StudyResult(name, figures, csvs, claims, self.summary(ctx, params, plan, table))

    # -- the stages a figure module writes -------------------------------------------------
    def sweep(self, ctx: StudyContext, params: Any, name: str) -> SweepPlan:
        """The points (variants, planners, trained policies) and the seeds."""
        raise NotImplementedError

    def measure(self, ctx: StudyContext, params: Any, name: str, plan: SweepPlan) -> Any:
        """Evaluate the plan; whatever :meth:`table` reads."""
        raise NotImplementedError

    def table(
        self, ctx: StudyContext, params: Any, name: str, plan: SweepPlan, results: Any
    ) -> Table:
        """The measurement as the study's numbers and CSV rows."""
        raise NotImplementedError

    def figure(
        self, ctx: StudyContext, params: Any, name: str, plan: SweepPlan, table: Table
    ) -> list[Path]:
        raise NotImplementedError

    def claims(
        self, ctx: StudyContext, params: Any, name: str, plan: SweepPlan, table: Table
    ) -> list[Claim]:
        raise NotImplementedError

    def summary(
        self, ctx: StudyContext, params: Any, plan: SweepPlan, table: Table
    ) -> dict[str, float]:
        return {}


class SweepStudy(StagedStudy):
    """A staged study whose measurement is executor cells over the sweep points."""

    #: Each point's cell also returns every seed's own summary and series (an episode's own
    #: series is what a within-episode statistic needs); the seeds still run batched in one
    #: cell, and a seed's numbers are those it gives alone (every planner is batch-invariant).
    per_seed: ClassVar[bool] = False

    def measure(
        self, ctx: StudyContext, params: Any, name: str, plan: SweepPlan
    ) -> list[dict[str, Any]]:
        """The cells' results, in :meth:`cells` order."""
        return ctx.run_cells(name, self.cells(ctx, params, name, plan))

    def cells(self, ctx: StudyContext, params: Any, name: str, plan: SweepPlan) -> list[Cell]:
        """Executor cells of ``plan``, one per point (holding every seed), in point order."""
        return [
            ctx.cell(
                name,
                p.key,
                p.variant,
                ctx.planner_spec(p.planner),
                p.planner_params,
                plan.seeds,
                per_seed=self.per_seed,
            )
            for p in plan.points
        ]


def per_seed_results(results: list[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    """Each seed's own results of :attr:`SweepStudy.per_seed` cells: ``[point][seed]``, each
    ``{"seed", "summary", "series"}``."""
    missing = [r["key"] for r in results if "per_seed" not in r]
    if missing:
        raise ValueError(f"cells without per-seed results (per_seed=False): {missing}")
    return [r["per_seed"] for r in results]


__all__ = ["StudyParams", "SweepPlan", "SweepPoint", "SweepStudy", "Table", "per_seed_results"]
