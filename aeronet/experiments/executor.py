"""One executor seam for study cells: serial, a local process pool, or Ray.

A :class:`Cell` is a pure, picklable task (a resolved scenario, a planner, seeds) whose result
depends only on its fields: every cell runs with one torch thread, on its own simulator, seeded
by its seeds, so the numbers are bit-for-bit the same whichever executor ran it. Results are
appended to a JSON-lines :class:`ResultStore` as they arrive, so a failed or interrupted sweep
keeps the finished cells and a rerun computes only the missing ones.

A worker process that dies (``os._exit``, a crash in native code, the OOM killer) is a cell
error like any other, named by the cell's key: the process pool marks which cells had started
when it broke, reruns each of those alone in a fresh process (the one that dies again is the
culprit, reported with its exit code; the others were bystanders and finish) and puts the cells
that had not started into a fresh pool.

**Joint cells.** Cells of one study that share a scenario, a seed list and ``per_seed`` but
fly different planners (Fig. 4's ``ppo`` and ``greedy`` of one grid point, the robustness
study's planners of one regime) run as one joint rollout, up to ``joint_envs`` environments
in all (:func:`joint_groups`, :func:`run_joint`): one simulator, each planner on its own block
of environments, and one look-ahead map per slot for all of them. Small cells are bound by
per-operation overhead (a slot of 16 environments costs about one of 8), so the pair costs
about one cell. Each cell's row is the one it gives alone, bit for bit (the simulator and
every planner are batch-invariant; tested), so the stores, the tables and the cell ids do not
change. A cell whose joint rollout fails is run again alone, so an error names its own cell.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import traceback
import weakref
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from aeronet.errors import AeroNetError


class CellError(AeroNetError):
    """A cell failed; the message carries its id, its key and the worker's traceback."""


@dataclass(frozen=True)
class Cell:
    """One unit of a sweep.

    Attributes:
        study: the study it belongs to.
        key: what identifies the cell in the study's table (JSON-able, e.g. altitude and speed).
        scenario: the resolved scenario as a dict (``Scenario.to_dict()``).
        planner: the planner spec as a dict (``{"name": ..., "params": {...}}``).
        seeds: the episode seeds it runs.
        planner_params: extra planner params (e.g. a ``policy_path``).
        per_seed: also return each seed's own summary and series (``"per_seed"``); the seeds
            still run batched, and each seed's numbers are the ones a cell of that seed alone
            returns (the simulator and every planner are batch-invariant).
    """

    study: str
    key: dict[str, Any]
    scenario: dict[str, Any]
    planner: dict[str, Any]
    seeds: tuple[int, ...]
    planner_params: dict[str, Any] = field(default_factory=dict)
    per_seed: bool = False

    @property
    def cell_id(self) -> str:
        fields = asdict(self)
        if not self.per_seed:  # the ids of cells from before the field existed stay valid
            del fields["per_seed"]
        blob = json.dumps(fields, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:20]

    def run(self) -> dict[str, Any]:
        """Run this cell in this process (:func:`run_cell`)."""
        return run_cell(self)


def run_cell(cell: Cell) -> dict[str, Any]:
    """Run one cell in this process: ``{"id", "key", "summary", "series"}`` (and
    ``"per_seed"``: ``[{"seed", "summary", "series"}]`` in seed order, with ``cell.per_seed``).

    ``series`` holds per-slot means over the cell's seeds (sum rate in Mbps, Jain, QoS share,
    feasible share, outage share of users, alive share), for time-series figures.
    """
    import torch

    from aeronet.config import PluginSpec, load_scenario
    from aeronet.experiments.evaluate import rollout

    torch.set_num_threads(1)  # the same arithmetic whatever the executor
    scenario = load_scenario(cell.scenario)
    ro = rollout(
        scenario,
        PluginSpec.model_validate(cell.planner),
        list(cell.seeds),
        num_envs=len(cell.seeds),
        planner_params=dict(cell.planner_params),
        device="cpu",
    )
    return _cell_row(cell, ro)


#: Cells of one scenario and seed list run jointly up to this many environments in all: where
#: a slot is still bound by per-operation overhead on this CPU (E = 16 costs about E = 8).
JOINT_ENVS = 64


def joint_groups(cells: Iterable[Cell], max_envs: int = JOINT_ENVS) -> list[list[Cell]]:
    """``cells`` in groups that :func:`run_joint` runs as one rollout: one study, scenario,
    seed list and ``per_seed``, at most ``max_envs`` environments in all (``max_envs`` below
    twice a cell's seeds: every cell alone). A :class:`Cell` subclass (its own ``run``) is
    always alone. Groups come in the order of their first cell."""
    groups: list[list[Cell]] = []
    open_: dict[str, list[Cell]] = {}  # the group each key is filling
    for cell in cells:
        if type(cell) is not Cell:
            groups.append([cell])
            continue
        key = json.dumps(
            [cell.study, cell.scenario, list(cell.seeds), cell.per_seed],
            sort_keys=True,
            default=str,
        )
        group = open_.get(key)
        if group is None or (len(group) + 1) * len(cell.seeds) > max_envs:
            group = open_[key] = []
            groups.append(group)
        group.append(cell)
    return groups


def run_joint(cells: list[Cell]) -> list[dict[str, Any]]:
    """Run a :func:`joint_groups` group in this process: one joint rollout of every cell's
    planner (:func:`~aeronet.experiments.evaluate.rollout_joint`), and each cell's row as
    :func:`run_cell` gives it, in the cells' order."""
    if len(cells) == 1:
        return [cells[0].run()]
    import torch

    from aeronet.config import PluginSpec, load_scenario
    from aeronet.experiments.evaluate import rollout_joint

    torch.set_num_threads(1)  # the same arithmetic whatever the executor
    scenario = load_scenario(cells[0].scenario)
    planners = [(PluginSpec.model_validate(c.planner), dict(c.planner_params)) for c in cells]
    ros = rollout_joint(scenario, planners, list(cells[0].seeds), device="cpu")
    return [_cell_row(c, ro) for c, ro in zip(cells, ros, strict=True)]


def _cell_row(cell: Cell, ro: Any) -> dict[str, Any]:
    """A cell's row from its rollout (:func:`run_cell`)."""
    from aeronet.experiments.evaluate import Rollout, summarize

    row = {"id": cell.cell_id, "key": cell.key, "summary": summarize(ro), "series": _series(ro)}
    if cell.per_seed:
        # each seed's own slice through the same code: the numbers of a one-seed cell
        row["per_seed"] = []
        for i, seed in enumerate(ro.seeds):
            one = Rollout(
                ro.planner, [seed], {k: v[i : i + 1] for k, v in ro.arrays.items()}, ro.scalars
            )
            row["per_seed"].append(
                {"seed": seed, "summary": summarize(one), "series": _series(one)}
            )
    return row


def _series(ro: Any) -> dict[str, list[float]]:
    """Per-slot means over a rollout's seeds (see :func:`run_cell`)."""
    import numpy as np

    rate = ro.arrays["rate_bps"].astype(np.float64)
    total = rate.sum(-1)  # (S,N)
    jain = total**2 / np.maximum(rate.shape[-1] * (rate**2).sum(-1), 1e-30)
    qos = (rate >= ro.scalars["rate_min_bps"] * (1 - 1e-4)).mean(-1)
    return {
        "sum_rate_mbps": (total.mean(0) / 1e6).tolist(),
        "jain": jain.mean(0).tolist(),
        "qos_satisfaction": qos.mean(0).tolist(),
        "feasible": ro.arrays["feasible"].astype(np.float64).mean(0).tolist(),
        "outage": ro.arrays["outage"].astype(np.float64).mean((0, 2)).tolist(),
        "alive": ro.arrays["alive"].astype(np.float64).mean(0).tolist(),
    }


def _safe_run(cell: Cell) -> dict[str, Any]:
    try:
        return cell.run()
    except Exception as exc:  # reported with the cell, never lost
        return _error_row(cell, f"{type(exc).__name__}: {exc}", traceback.format_exc())


def _safe_run_group(cells: list[Cell]) -> list[dict[str, Any]]:
    """A :func:`joint_groups` group's rows; if the joint rollout fails, each cell alone (so an
    error row names the cell that fails)."""
    if len(cells) == 1:
        return [_safe_run(cells[0])]
    try:
        return run_joint(cells)
    except Exception:
        return [_safe_run(c) for c in cells]


def _error_row(cell: Cell, error: str, trace: str = "") -> dict[str, Any]:
    return {"id": cell.cell_id, "key": cell.key, "error": error, "traceback": trace}


def _marked_run(cells: list[Cell], marks: str) -> list[dict[str, Any]]:
    """In a pool worker: leave a mark that these cells started, then run them."""
    for cell in cells:
        (Path(marks) / cell.cell_id).touch()
    return _safe_run_group(cells)


def _piped_run(cell: Cell, conn: Any) -> None:
    """In a lone process: run the cell and send its row back."""
    conn.send(_safe_run(cell))
    conn.close()


def _died(cell: Cell, exitcode: int | None) -> dict[str, Any]:
    how = (
        f"was killed by signal {-exitcode}"
        if exitcode is not None and exitcode < 0
        else f"exited with code {exitcode}"
    )
    return _error_row(
        cell,
        f"BrokenProcessPool: the worker process running this cell {how} (os._exit, a crash "
        "in native code or out of memory); the other cells were kept",
    )


def run_isolated(cells: list[Cell]) -> list[dict[str, Any]]:
    """Run each cell alone in a fresh spawned process, all at once: rows in the cells' order,
    an error row naming the exit code for a cell whose process died."""
    ctx = get_context("spawn")
    started = []
    for cell in cells:
        recv, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_piped_run, args=(cell, send), daemon=True)
        proc.start()
        send.close()  # the child holds the only writer: recv() sees EOF if it dies
        started.append((cell, proc, recv))
    rows = []
    for cell, proc, recv in started:
        try:
            row = recv.recv()
        except EOFError:
            row = None
        recv.close()
        proc.join()
        rows.append(row if row is not None else _died(cell, proc.exitcode))
    return rows


class ResultStore:
    """Append-only JSON lines of finished cells (``<study>.cells.jsonl``)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def load(self) -> dict[str, dict[str, Any]]:
        if not self.path.is_file():
            return {}
        out = {}
        for line in self.path.read_text().splitlines():
            if line.strip():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:  # a line cut by an interruption
                    continue
                if "error" not in row:
                    out[row["id"]] = row
        return out

    def append(self, row: dict[str, Any]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a") as f:
            f.write(json.dumps(row) + "\n")
            f.flush()
            os.fsync(f.fileno())


class Executor:
    """Runs cells; subclasses decide where. ``map`` returns results in the cells' order."""

    name = "serial"
    #: cells run jointly up to this many environments in all (:func:`joint_groups`; 0: alone)
    joint_envs: int = JOINT_ENVS

    def submit_all(self, cells: list[Cell], on_result: Callable[[dict], None]) -> None:
        for group in joint_groups(cells, self.joint_envs):
            for row in _safe_run_group(group):
                on_result(row)

    def map(
        self,
        cells: Iterable[Cell],
        store: ResultStore | None = None,
        on_result: Callable[[dict[str, Any]], None] | None = None,
    ) -> list[dict[str, Any]]:
        """Run the cells not already in ``store``; raise :class:`CellError` after all finished
        cells are saved if any failed."""
        cells = list(cells)
        done = store.load() if store is not None else {}
        todo = [c for c in cells if c.cell_id not in done]
        failures: list[dict[str, Any]] = []

        def handle(row: dict[str, Any]) -> None:
            if "error" in row:
                failures.append(row)
            else:
                done[row["id"]] = row
                if store is not None:
                    store.append(row)
            if on_result is not None:
                on_result(row)

        if todo:
            self.submit_all(todo, handle)
        if failures:
            first = failures[0]
            raise CellError(
                f"{len(failures)} of {len(todo)} cells failed; first: key {first['key']} "
                f"(id {first['id']}): {first['error']}\n{first.get('traceback', '')}"
            )
        return [done[c.cell_id] for c in cells]

    def close(self) -> None:
        pass


class LocalExecutor(Executor):
    """A process pool sized to the machine: one torch thread per worker, one worker per core."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or max(1, os.cpu_count() or 1)
        # One pool for every study of a run (a spawned worker takes ~1.5 s to import torch and
        # aeronet), replaced when a worker dies; the caches a worker keeps (city rasters) are
        # keyed by content, so a cell's bits do not depend on what the worker ran before.
        self._pool: ProcessPoolExecutor | None = None

    def submit_all(self, cells: list[Cell], on_result: Callable[[dict], None]) -> None:
        if self.workers == 1 or len(joint_groups(cells, self.joint_envs)) == 1:
            return super().submit_all(cells, on_result)
        marks = tempfile.mkdtemp(prefix="aeronet-cells-")
        try:
            todo = list(cells)
            while todo:  # every round finishes or settles at least one cell
                todo = self._pool_round(todo, on_result, marks)
        finally:
            shutil.rmtree(marks, ignore_errors=True)

    def _pool_round(
        self, cells: list[Cell], on_result: Callable[[dict], None], marks: str
    ) -> list[Cell]:
        """Run ``cells`` in one pool (in :func:`joint_groups`); if a worker dies, settle the
        cells that had started one by one and return those that had not (for a fresh pool)."""
        pool = self.process_pool()
        group_of: dict[Future, list[Cell]] = {
            pool.submit(_marked_run, g, marks): g for g in joint_groups(cells, self.joint_envs)
        }
        pending = set(group_of)
        broken = False
        while pending and not broken:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                try:
                    rows = fut.result()
                except BrokenProcessPool:
                    broken = True
                    continue
                for row in rows:
                    on_result(row)
        if not broken:
            return []
        self._pool = None
        pool.shutdown(wait=True)
        unfinished: list[Cell] = []
        for fut in pending:  # rows may still have arrived before the pool broke
            if fut.done() and fut.exception() is None:
                for row in fut.result():
                    on_result(row)
            else:
                unfinished += group_of[fut]
        for f, g in group_of.items():
            if f not in pending and f.exception():
                unfinished += g
        started = [c for c in unfinished if (Path(marks) / c.cell_id).exists()]
        waiting = [c for c in unfinished if c not in started]
        # The culprit is among the started cells (or, if none left a mark, anywhere).
        suspects = started or waiting
        for row in run_isolated(suspects):
            on_result(row)
        return waiting if started else []

    def process_pool(self) -> ProcessPoolExecutor:
        """The executor's worker pool (started on first use), for other work of the run that
        wants the same warm workers (stage 2's rollouts): submit picklable functions to it."""
        if self._pool is None:  # spawn: torch's thread pools do not survive fork reliably
            self._pool = ProcessPoolExecutor(self.workers, mp_context=get_context("spawn"))
            # an executor dropped without close() does not leave its workers idling
            weakref.finalize(self, self._pool.shutdown, False)
        return self._pool

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


class RayExecutor(Executor):
    """Cells as Ray tasks (``pip install "aeronet[ray]"``); a local Ray when no address."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise AeroNetError("executor 'ray' needs Ray: pip install \"aeronet[ray]\"") from None
        self.ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address:
                kwargs["address"] = address
            else:
                kwargs["num_cpus"] = num_cpus or os.cpu_count()
            ray.init(**kwargs)
        self._remote = ray.remote(num_cpus=1)(_safe_run_group)

    def submit_all(self, cells: list[Cell], on_result: Callable[[dict], None]) -> None:
        group_of = {}
        for g in joint_groups(cells, self.joint_envs):
            group_of[self._remote.remote(g)] = g
        pending = list(group_of)
        while pending:
            finished, pending = self.ray.wait(pending, num_returns=1)
            for ref in finished:
                try:
                    rows = self.ray.get(ref)
                except Exception as exc:  # e.g. WorkerCrashedError: named by the cells' keys
                    rows = [_error_row(c, f"{type(exc).__name__}: {exc}") for c in group_of[ref]]
                for row in rows:
                    on_result(row)

    def close(self) -> None:
        if self._owns and self.ray.is_initialized():
            self.ray.shutdown()


def make_executor(
    name: str = "local", address: str | None = None, workers: int | None = None
) -> Executor:
    """``serial``, ``local`` (process pool) or ``ray``."""
    if name == "serial":
        return Executor()
    if name == "local":
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(address, workers)
    raise AeroNetError(f"unknown executor {name!r}; known: serial, local, ray")
