"""The study framework: the paper's figures as typed, validated, runnable studies.

A scenario's ``studies:`` section maps a name to ``{type, params}``. Each *type* is a class
with a pydantic ``Params`` model (frozen, unknown keys rejected, bounds checked) and
``run(ctx, params) -> StudyResult``. Study types are plugins of kind ``study``
(:mod:`aeronet.registry`): :mod:`aeronet.config` validates them at load time through the
registry, so a typo in a study fails before anything runs.

Types (one module each): ``trajectories`` (Fig. 3, :mod:`.fig3`), ``altitude_speed_grid``
(Fig. 4, :mod:`.fig4`), ``allocation_comparison`` (Fig. 5, :mod:`.fig5`),
``altitude_timeseries`` (Fig. 6, :mod:`.fig6`), ``users_timeseries`` (Fig. 7, :mod:`.fig7`),
``robustness`` (the claims under other CSI modes and channel constants, :mod:`.robustness`).

Every study writes ``out_dir/figures/<name>.png`` and ``.pdf`` and ``out_dir/studies/<name>*.csv``
and returns :class:`Claim` s: the paper's statement, what this run measured (numbers computed
by the code) and a verdict. Study modules import the simulator lazily, inside ``run``, so that
validating a scenario stays cheap and works before every plugin is importable.

Evaluation work goes through the executor seam (:mod:`aeronet.experiments.executor`): a study
trains its policies first, in this process (``ctx.policy_for``), then builds pure, picklable
:class:`~aeronet.experiments.executor.Cell` s (a resolved scenario, a planner with its
``policy_path``, seeds) and runs them with :meth:`StudyContext.run_cells` on ``ctx.executor``
(serial, a local process pool or Ray: the same numbers whichever). Finished cells are appended
to ``studies/<name>.cells.jsonl`` as they arrive, so a rerun into the same run folder computes
only the missing ones. Cells run on the CPU with one torch thread each.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

from aeronet.config import PluginSpec, Scenario, StudySpec, with_overrides
from aeronet.errors import RegistryError
from aeronet.experiments.executor import Cell, Executor, ResultStore
from aeronet.registry import registry

#: Quick mode (CI smoke runs): grids cut to their first values, few seeds, short episodes.
QUICK_GRID = 2
QUICK_SEEDS = 2
QUICK_HORIZON = 20
QUICK_TRAIN_ITERATIONS = 2

Verdict = Literal["reproduced", "partly", "not reproduced"]


class StudyParams(BaseModel):
    """Base of every study's ``Params``: frozen, and an unknown key is an error."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def _no_progress(
    iterable: Iterable[Any], desc: str = "", total: int | None = None
) -> Iterable[Any]:
    return iterable


def _tqdm_progress(
    iterable: Iterable[Any], desc: str = "", total: int | None = None
) -> Iterable[Any]:
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return iterable
    return tqdm(iterable, desc=desc, total=total, leave=False)


@dataclass
class StudyContext:
    """What a study needs from the run that hosts it.

    Attributes:
        scenario: the run's scenario (studies derive variants with ``with_overrides``).
        out_dir: the run folder; figures go to ``figures/``, tables to ``studies/``.
        quick: tiny budgets (first values of each grid, <= 2 seeds, 20-slot episodes).
        policy_for: ``(scenario variant, iterations or None, init_from=None) -> policy.pt``
            for that exact config (the pipeline trains or reuses a cache); ``init_from``, a
            parent ``policy.pt`` with the same observation size, warm-starts a fine-tune.
            Needed only by ``ppo`` planners.
        log: one-line progress messages.
        progress: a tqdm-like wrapper ``progress(iterable, desc=..., total=...)``.
        device: torch device for in-process rollouts (None: the scenario's); cells always
            run on the CPU.
        executor: where cells run (default serial, in this process).
    """

    scenario: Scenario
    out_dir: Path
    quick: bool = False
    policy_for: Callable[..., Path] | None = None
    log: Callable[[str], None] = print
    progress: Callable[..., Iterable[Any]] = _no_progress
    device: str | None = None
    executor: Executor = field(default_factory=Executor)
    #: ``prefetch(requests)``: trains independent ``(variant, iterations, init_from)``
    #: policies side by side before a study's serial loop asks for them (None: no-op).
    prefetch: Callable[[list[tuple[Scenario, int | None, Path | None]]], None] | None = None

    # -- budgets -------------------------------------------------------------------------
    def grid(self, values: Sequence[Any]) -> list[Any]:
        """A sweep's values (the first :data:`QUICK_GRID` in quick mode)."""
        return list(values[:QUICK_GRID] if self.quick else values)

    def num_seeds(self, n: int) -> int:
        return min(n, QUICK_SEEDS) if self.quick else n

    def seeds(self, n: int, start: int | None = None) -> list[int]:
        """Held-out evaluation seeds (``evaluation.seed_start + i``; training never sees them)."""
        first = self.scenario.evaluation.seed_start if start is None else start
        return [first + i for i in range(self.num_seeds(n))]

    def iterations(self, n: int | None) -> int | None:
        """A per-variant PPO budget (capped in quick mode); None = the run's main budget, which
        the pipeline owns (so the main policy's cache entry is shared with the other stages)."""
        if n is None:
            return None
        return min(n, QUICK_TRAIN_ITERATIONS) if self.quick else n

    def variant(self, overrides: Sequence[str] = (), train_num_envs: int | None = None) -> Scenario:
        """The scenario with ``overrides`` (what a policy is trained for); ``train_num_envs``
        sets ``train.num_envs`` of its policy (ignored in quick mode, which keeps its own)."""
        extra = [f"train.num_envs={train_num_envs}"] if train_num_envs and not self.quick else []
        overrides = [*overrides, *extra]
        return with_overrides(self.scenario, overrides) if overrides else self.scenario

    def eval_scenario(self, variant: Scenario) -> Scenario:
        """``variant`` as evaluated: the horizon cut to :data:`QUICK_HORIZON` in quick mode."""
        if self.quick and variant.world.horizon_slots > QUICK_HORIZON:
            return with_overrides(variant, [f"world.horizon_slots={QUICK_HORIZON}"])
        return variant

    # -- planners ------------------------------------------------------------------------
    def policy(
        self, variant: Scenario, iterations: int | None = None, init_from: Path | None = None
    ) -> Path:
        """``policy.pt`` trained for ``variant`` with ``iterations`` (capped in quick mode;
        None: the run's main budget), fine-tuned from ``init_from`` if given."""
        if self.policy_for is None:
            raise ValueError(
                "planner 'ppo' needs a trained policy but this study context has no policy_for; "
                "pass policy_for=... or choose a baseline planner (greedy, centroid, ...)"
            )
        it = self.iterations(iterations)
        if init_from is None:
            return self.policy_for(variant, it)
        return self.policy_for(variant, it, init_from=init_from)

    def prefetch_policies(
        self, requests: Sequence[tuple[Scenario, int | None, Path | None]]
    ) -> None:
        """Train the policies that ``policy(variant, iterations, init_from)`` will be asked
        for, side by side where the context can (the same weights, bit for bit)."""
        if self.prefetch is not None and self.policy_for is not None:
            self.prefetch([(v, self.iterations(it), init) for v, it, init in requests])

    def planner_spec(self, name: str) -> PluginSpec:
        """The scenario's own spec of planner ``name`` if it lists one, else a bare spec."""
        return next(
            (p for p in self.scenario.evaluation.planners if p.name == name), PluginSpec(name=name)
        )

    def planner(
        self,
        name: str,
        variant: Scenario,
        iterations: int | None = None,
        init_from: Path | None = None,
    ) -> tuple[PluginSpec, dict[str, Any]]:
        """``(spec, planner_params)`` for :func:`rollout`: the scenario's own spec of that
        planner if it lists one (its params apply), and for ``ppo`` the policy trained for
        ``variant`` with ``iterations`` (None: the run's main budget), warm-started from
        ``init_from`` if given."""
        spec = self.planner_spec(name)
        if name != "ppo":
            return spec, {}
        if (
            "policy_path" in spec.params
            and variant is self.scenario
            and iterations is None
            and init_from is None
        ):
            return spec, {}  # the scenario names its own policy file for the base config
        path = self.policy(variant, iterations, init_from)
        return spec, {"policy_path": str(path)}

    # -- cells ---------------------------------------------------------------------------
    def cell(
        self,
        study: str,
        key: dict[str, Any],
        variant: Scenario,
        spec: PluginSpec,
        planner_params: dict[str, Any],
        seeds: Sequence[int],
        per_seed: bool = False,
    ) -> Cell:
        """A cell evaluating ``spec`` on ``variant`` as evaluated (:meth:`eval_scenario`);
        ``per_seed``: it also returns each seed's own results (:class:`Cell`)."""
        return Cell(
            study=study,
            key=key,
            scenario=self.eval_scenario(variant).to_dict(),
            planner=spec.model_dump(mode="json"),
            seeds=tuple(int(s) for s in seeds),
            planner_params=dict(planner_params),
            per_seed=per_seed,
        )

    def cell_store(self, name: str) -> ResultStore:
        """``studies/<name>.cells.jsonl``: the finished cells of study ``name``."""
        return ResultStore(self.tables / f"{name}.cells.jsonl")

    def run_cells(self, name: str, cells: Sequence[Cell]) -> list[dict[str, Any]]:
        """Run ``cells`` on :attr:`executor` (results in the cells' order), skipping those
        already in :meth:`cell_store`, logging each as it finishes; a failed cell raises
        :class:`~aeronet.experiments.executor.CellError` after the finished ones are saved."""
        import torch

        store = self.cell_store(name)
        _end_with_newline(store.path)
        ids = {c.cell_id for c in cells}
        cached = len(ids & set(store.load()))
        todo = len(ids) - cached
        self.log(
            f"{name}: {len(cells)} cells on executor {self.executor.name!r}"
            + (f" ({cached} already done in {store.path.name})" if cached else "")
        )
        t0, count = time.perf_counter(), [0]

        def on_result(row: dict[str, Any]) -> None:
            count[0] += 1
            dt = time.perf_counter() - t0
            eta = dt / count[0] * (todo - count[0])
            if "error" in row:
                self.log(f"{name}: cell {row['key']} FAILED: {row['error']}")
                return
            s = row["summary"]
            self.log(
                f"{name}: cell {count[0]}/{todo} {_fmt_key(row['key'])}: "
                f"{s['mean_sum_rate_mbps']:.1f} Mbps, QoS {s['qos_satisfaction']:.3f} "
                f"[{dt:.0f} s, ETA {eta:.0f} s]"
            )

        threads = torch.get_num_threads()  # a serial cell sets 1 thread in this process
        try:
            return self.executor.map(cells, store=store, on_result=on_result)
        finally:
            torch.set_num_threads(threads)

    def num_envs(self, num_seeds: int) -> int:
        return max(1, min(num_seeds, self.scenario.evaluation.num_envs))

    @property
    def figures(self) -> Path:
        from aeronet.experiments.plotting import figures_dir

        return figures_dir(self.out_dir)

    @property
    def tables(self) -> Path:
        from aeronet.experiments.plotting import studies_dir

        return studies_dir(self.out_dir)


@dataclass
class Claim:
    """One of the paper's claims next to this run's measurement."""

    figure: str
    paper_claim: str
    measured: str
    verdict: Verdict
    reason: str = ""

    def __post_init__(self) -> None:
        if self.verdict not in ("reproduced", "partly", "not reproduced"):
            raise ValueError(
                f"verdict must be reproduced/partly/not reproduced, got {self.verdict!r}"
            )


@dataclass
class StudyResult:
    """What a study produced: file paths, claims and scalar summary numbers."""

    name: str
    figures: list[Path] = field(default_factory=list)
    csvs: list[Path] = field(default_factory=list)
    claims: list[Claim] = field(default_factory=list)
    summary: dict[str, float] = field(default_factory=dict)


def _end_with_newline(path: Path) -> None:
    """Close a line cut by an interruption, so that the next appended row is a line of its own
    (the store skips the cut one)."""
    if path.is_file() and path.stat().st_size:
        with path.open("rb+") as f:
            f.seek(-1, 2)
            if f.read(1) != b"\n":
                f.write(b"\n")


def _fmt_key(key: dict[str, Any]) -> str:
    return " ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in key.items())


def verdict_of(full: bool, some: bool) -> Verdict:
    """``reproduced`` if the whole claim holds, ``partly`` if some of it does."""
    return "reproduced" if full else "partly" if some else "not reproduced"


def quick_reason(ctx: StudyContext, reason: str) -> str:
    """Append a caveat to a claim's reason when the numbers come from a quick run."""
    if not ctx.quick:
        return reason
    caveat = (
        f"quick run ({QUICK_HORIZON}-slot episodes, <= {QUICK_SEEDS} seeds, cut grids): "
        "not evidence"
    )
    return f"{reason}; {caveat}" if reason else caveat


# ----------------------------------------------------------------------------------------
# Study types are plugins of kind "study" (aeronet.registry): built-ins by import string,
# third parties by the entry-point group "aeronet.study" or register_study_type.
# ----------------------------------------------------------------------------------------
class Study:
    """Base of a study type: ``Params`` (a :class:`StudyParams`), built as ``cls(params)`` by
    ``registry("study").build(spec)``; ``check_scenario(params, scenario)`` (optional) checks
    the params against the scenario at load time; ``run(ctx, params, name)`` runs it."""

    Params: type[StudyParams] = StudyParams

    def __init__(self, params: StudyParams | None = None) -> None:
        self.params = params if params is not None else self.Params()

    def run(self, ctx: StudyContext, params: Any, name: str) -> StudyResult:
        raise NotImplementedError


def study_types() -> list[str]:
    """Every study type by name (built-ins and plugins)."""
    return registry("study").names()


def register_study_type(name: str, cls: type) -> type:
    """Add a study type (a class with ``Params``, built as ``cls(params)``, and ``run``)."""
    return registry("study").register(name, cls)


def study_class(type_name: str) -> type:
    """The class of study type ``type_name`` (ValueError listing the known types)."""
    return registry("study").get(type_name)


def validate_study(spec: StudySpec, scenario: Scenario | None = None) -> BaseModel:
    """The validated ``Params`` of ``spec``. ValueError for an unknown type (the known types
    listed), bad params (one clause per problem, unknown keys with the known ones) and a
    params/scenario mismatch (e.g. an unknown planner)."""
    try:
        return registry("study").params(spec, scenario)
    except RegistryError as exc:
        raise ValueError(str(exc)) from None


def run_study(name: str, spec: StudySpec, ctx: StudyContext) -> StudyResult:
    """Validate and run one study; the result's summary gains ``runtime_s``."""
    try:
        study = registry("study").build(spec, scenario=ctx.scenario)
    except RegistryError as exc:
        raise ValueError(str(exc)) from None
    ctx.log(f"study {name} ({spec.type}){' [quick]' if ctx.quick else ''}: start")
    t0 = time.perf_counter()
    result = study.run(ctx, study.params, name=name)
    result.summary["runtime_s"] = time.perf_counter() - t0
    for c in result.claims:
        ctx.log(f"  {c.figure}: {c.paper_claim} -> {c.verdict} ({c.measured})")
    ctx.log(f"study {name}: done in {result.summary['runtime_s']:.1f} s")
    return result


def run_standalone(
    type_name: str,
    scenario: Scenario | str | Path,
    out_dir: str | Path,
    *,
    name: str | None = None,
    quick: bool = False,
    policy_for: Callable[..., Path] | None = None,
    device: str | None = None,
    log: Callable[[str], None] = print,
    executor: Executor | None = None,
    **params: Any,
) -> StudyResult:
    """Run one study outside a pipeline (tqdm progress, printed log, serial by default)."""
    from aeronet.config import load_scenario

    sc = load_scenario(scenario)
    ctx = StudyContext(
        scenario=sc,
        out_dir=Path(out_dir),
        quick=quick,
        policy_for=policy_for,
        log=log,
        progress=_tqdm_progress,
        device=device,
        executor=executor or Executor(),
    )
    spec = StudySpec(type=type_name, params=params)
    return run_study(name or type_name, spec, ctx)


def check_planners(names: Iterable[str]) -> None:
    """ValueError naming the unknown planners (and the known ones)."""
    known = registry("planner").names()
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown planner(s) {', '.join(bad)}; known: {', '.join(known)}")
