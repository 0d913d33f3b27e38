"""The study framework: the paper's figures as typed, validated, runnable studies.

A scenario's ``studies:`` section maps a name to ``{type, params}``. Each *type* is a class
with a pydantic ``Params`` model (frozen, unknown keys rejected, bounds checked) and
``run(ctx, params) -> StudyResult``. :func:`validate_study` is called by
:mod:`aeronet.config` at load time, so a typo in a study fails before anything runs.

Types (one module each): ``trajectories`` (Fig. 3, :mod:`.fig3`), ``altitude_speed_grid``
(Fig. 4, :mod:`.fig4`), ``allocation_comparison`` (Fig. 5, :mod:`.fig5`),
``altitude_timeseries`` (Fig. 6, :mod:`.fig6`), ``users_timeseries`` (Fig. 7, :mod:`.fig7`).

Every study writes ``out_dir/figures/<name>.png`` and ``.pdf`` and ``out_dir/studies/<name>*.csv``
and returns :class:`Claim` s: the paper's statement, what this run measured (numbers computed
by the code) and a verdict. Study modules import the simulator lazily, inside ``run``, so that
validating a scenario stays cheap and works before every plugin is importable.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, ValidationError

from aeronet.config import PluginSpec, Scenario, StudySpec, with_overrides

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
        policy_for: ``(scenario variant, iterations or None) -> policy.pt`` for that exact
            config (the pipeline trains or reuses a cache). Needed only by ``ppo`` planners.
        log: one-line progress messages.
        progress: a tqdm-like wrapper ``progress(iterable, desc=..., total=...)``.
        device: torch device for rollouts (None: the scenario's).
    """

    scenario: Scenario
    out_dir: Path
    quick: bool = False
    policy_for: Callable[[Scenario, int | None], Path] | None = None
    log: Callable[[str], None] = print
    progress: Callable[..., Iterable[Any]] = _no_progress
    device: str | None = None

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

    def variant(self, overrides: Sequence[str] = ()) -> Scenario:
        """The scenario with ``overrides`` (what a policy is trained for)."""
        return with_overrides(self.scenario, list(overrides)) if overrides else self.scenario

    def eval_scenario(self, variant: Scenario) -> Scenario:
        """``variant`` as evaluated: the horizon cut to :data:`QUICK_HORIZON` in quick mode."""
        if self.quick and variant.world.horizon_slots > QUICK_HORIZON:
            return with_overrides(variant, [f"world.horizon_slots={QUICK_HORIZON}"])
        return variant

    # -- planners ------------------------------------------------------------------------
    def planner(
        self, name: str, variant: Scenario, iterations: int | None = None
    ) -> tuple[PluginSpec, dict[str, Any]]:
        """``(spec, planner_params)`` for :func:`rollout`: the scenario's own spec of that
        planner if it lists one (its params apply), and for ``ppo`` the policy trained for
        ``variant`` with ``iterations`` (None: the run's main budget)."""
        spec = next(
            (p for p in self.scenario.evaluation.planners if p.name == name), PluginSpec(name=name)
        )
        if name != "ppo":
            return spec, {}
        if "policy_path" in spec.params and variant is self.scenario and iterations is None:
            return spec, {}  # the scenario names its own policy file for the base config
        if self.policy_for is None:
            raise ValueError(
                "planner 'ppo' needs a trained policy but this study context has no policy_for; "
                "pass policy_for=... or choose a baseline planner (greedy, centroid, ...)"
            )
        path = self.policy_for(variant, self.iterations(iterations))
        return spec, {"policy_path": str(path)}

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
# The registry of study types (lazy: importing this module imports no study module)
# ----------------------------------------------------------------------------------------
_BUILTIN_TYPES: dict[str, str] = {
    "trajectories": "aeronet.experiments.fig3:TrajectoryStudy",
    "altitude_speed_grid": "aeronet.experiments.fig4:AltitudeSpeedGridStudy",
    "allocation_comparison": "aeronet.experiments.fig5:AllocationStudy",
    "altitude_timeseries": "aeronet.experiments.fig6:AltitudeTimeseriesStudy",
    "users_timeseries": "aeronet.experiments.fig7:UsersTimeseriesStudy",
}


class _StudyTypes(Mapping[str, type]):
    """``name -> study class``; a built-in is imported on first access."""

    def __init__(self, targets: dict[str, str]) -> None:
        self._targets: dict[str, str | type] = dict(targets)

    def __getitem__(self, name: str) -> type:
        target = self._targets[name]
        if isinstance(target, str):
            import importlib

            module, _, attr = target.partition(":")
            target = getattr(importlib.import_module(module), attr)
            self._targets[name] = target
        return target

    def __iter__(self) -> Iterator[str]:
        return iter(self._targets)

    def __len__(self) -> int:
        return len(self._targets)

    def register(self, name: str, cls: type) -> type:
        if name in self._targets:
            raise ValueError(f"study type {name!r} is already registered")
        self._targets[name] = cls
        return cls


#: Every study type by name.
STUDY_TYPES = _StudyTypes(_BUILTIN_TYPES)


def register_study_type(name: str, cls: type) -> type:
    """Add a study type (a class with ``Params`` and ``run(ctx, params)``)."""
    return STUDY_TYPES.register(name, cls)


def study_class(type_name: str) -> type:
    if type_name not in STUDY_TYPES:
        raise ValueError(
            f"unknown study type {type_name!r}; known types: {', '.join(sorted(STUDY_TYPES))}"
        )
    return STUDY_TYPES[type_name]


def validate_study(spec: StudySpec, scenario: Scenario | None = None) -> BaseModel:
    """The validated ``Params`` of ``spec``. ValueError for an unknown type (the known types
    listed), bad params (one clause per problem, unknown keys with the known ones) and a
    params/scenario mismatch (e.g. an unknown planner)."""
    cls = study_class(spec.type)
    try:
        params = cls.Params.model_validate(spec.params)
    except ValidationError as exc:
        # one line per problem, unknown keys with the known ones (config's own formatter)
        from aeronet.config import _format_errors

        lines = _format_errors(exc, cls.Params, prefix="params")
        raise ValueError(f"study type {spec.type!r}: " + "; ".join(lines)) from None
    check = getattr(cls, "check", None)
    if check is not None and scenario is not None:
        check(params, scenario)
    return params


def run_study(name: str, spec: StudySpec, ctx: StudyContext) -> StudyResult:
    """Validate and run one study; the result's summary gains ``runtime_s``."""
    params = validate_study(spec, ctx.scenario)
    cls = study_class(spec.type)
    ctx.log(f"study {name} ({spec.type}){' [quick]' if ctx.quick else ''}: start")
    t0 = time.perf_counter()
    result = cls().run(ctx, params, name=name)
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
    policy_for: Callable[[Scenario, int | None], Path] | None = None,
    device: str | None = None,
    log: Callable[[str], None] = print,
    **params: Any,
) -> StudyResult:
    """Run one study outside a pipeline (tqdm progress, printed log)."""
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
    )
    spec = StudySpec(type=type_name, params=params)
    return run_study(name or type_name, spec, ctx)


def check_planners(names: Iterable[str]) -> None:
    """ValueError naming the unknown planners (and the known ones)."""
    from aeronet.registry import registry

    known = registry("planner").names()
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown planner(s) {', '.join(bad)}; known: {', '.join(known)}")
