"""The study executor seam: identical numbers on every executor, resumable sweeps."""

from __future__ import annotations

import json

import pytest

from aeronet.config import load_scenario
from aeronet.errors import AeroNetError
from aeronet.experiments.executor import (
    Cell,
    CellError,
    Executor,
    LocalExecutor,
    ResultStore,
    make_executor,
)

TINY = ["world.horizon_slots=5", "allocation.allocator.name=equal"]


def cells(paper_yaml, n: int = 3) -> list[Cell]:
    base = load_scenario(paper_yaml, TINY)
    out = []
    for i in range(n):
        s = load_scenario(base, [f"uav.altitude_m={80 + 20 * i}"])
        out.append(
            Cell(
                study="tiny",
                key={"altitude_m": 80 + 20 * i},
                scenario=s.to_dict(),
                planner={"name": "centroid", "params": {}},
                seeds=(100 + i, 200 + i),
            )
        )
    return out


def table(rows: list[dict]) -> str:
    return json.dumps([{k: r[k] for k in ("id", "key", "summary", "series")} for r in rows])


def test_serial_and_process_pool_give_identical_tables(paper_yaml):
    cs = cells(paper_yaml)
    serial = Executor().map(cs)
    ex = LocalExecutor(workers=2)
    try:
        pooled = ex.map(cs)
        pool = ex._pool
        again = ex.map(list(reversed(cs)))  # the same workers, now warm (their caches filled)
        assert ex._pool is pool is not None
    finally:
        ex.close()
    assert ex._pool is None
    assert table(serial) == table(pooled) == table(list(reversed(again)))
    assert [r["key"] for r in serial] == [c.key for c in cs]  # results in the cells' order


@pytest.mark.slow
def test_ray_gives_the_same_table(paper_yaml):
    pytest.importorskip("ray")
    cs = cells(paper_yaml, 2)
    ex = make_executor("ray", workers=2)
    try:
        ray_rows = ex.map(cs)
    finally:
        ex.close()
    assert table(ray_rows) == table(Executor().map(cs))


def test_rerun_computes_only_missing_cells(paper_yaml, tmp_path):
    cs = cells(paper_yaml)
    store = ResultStore(tmp_path / "tiny.cells.jsonl")
    Executor().map(cs[:2], store=store)  # an "interrupted" sweep: two of three done
    seen: list[dict] = []
    rows = Executor().map(cs, store=store, on_result=seen.append)
    assert [r["key"] for r in seen] == [cs[2].key]  # only the missing cell ran
    assert len(rows) == 3 and len(store.load()) == 3


def test_a_failed_cell_is_reported_and_finished_ones_are_kept(paper_yaml, tmp_path):
    cs = cells(paper_yaml, 2)
    broken = Cell(
        study="tiny",
        key={"broken": True},
        scenario=cs[0].scenario,
        planner={"name": "no_such_planner", "params": {}},
        seeds=(1,),
    )
    store = ResultStore(tmp_path / "s.jsonl")
    with pytest.raises(CellError, match="broken"):
        Executor().map([cs[0], broken, cs[1]], store=store)
    assert len(store.load()) == 2


def test_unknown_executor():
    with pytest.raises(AeroNetError, match="known: serial, local, ray"):
        make_executor("slurm")


class KillerCell(Cell):
    """A cell whose worker process dies under it (as a segfault or the OOM killer would)."""

    def run(self) -> dict:
        import os

        os._exit(7)


def test_a_dead_worker_is_named_by_its_cell_and_the_rest_are_kept(paper_yaml, tmp_path):
    good = cells(paper_yaml, 3)
    fields = {f: getattr(good[0], f) for f in ("study", "scenario", "planner", "seeds")}
    killer = KillerCell(**{**fields, "key": {"kills": "its worker"}})
    store = ResultStore(tmp_path / "s.jsonl")
    with pytest.raises(CellError) as info:
        LocalExecutor(workers=2).map([good[0], killer, good[1], good[2]], store=store)
    message = str(info.value)
    assert "1 of 4 cells failed" in message and "{'kills': 'its worker'}" in message
    assert "BrokenProcessPool" in message and "exited with code 7" in message
    assert sorted(store.load()) == sorted(c.cell_id for c in good)  # every other cell kept
    # the rerun computes only the missing cell (the same cell, no longer killing its worker)
    healed = Cell(**{**fields, "key": killer.key})
    assert healed.cell_id == killer.cell_id
    seen: list[dict] = []
    rows = LocalExecutor(workers=2).map([*good, healed], store=store, on_result=seen.append)
    assert [r["key"] for r in seen] == [killer.key]
    assert table(rows[:3]) == table(Executor().map(good))  # bystanders: the same numbers
