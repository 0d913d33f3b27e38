"""Every policy a run will train, known before any is trained: one schedule for all stages.

A staged study acquires its policies in :meth:`~aeronet.experiments.sweep.StagedStudy.sweep`
(through ``ctx.policy`` / ``ctx.planner`` / ``ctx.prefetch_policies``) and evaluates nothing
there. :func:`study_requests` runs each study's ``sweep`` with a context that trains nothing:
it records every request and answers with the cache folder the policy *will* have (a policy's
folder is a hash of its training problem, so it is known in advance, and a fine-tune's key
names its parent's folder). Stage 1 then trains the run's own policies and every study's as
one forest on the process pool (:meth:`PolicyCache.train_side_by_side`): the studies' scratch
policies fill the core the main policy leaves idle, and fine-tunes start as soon as their
parent is done. The studies later find every policy in the cache.

Why: on 2 cores, training stage by stage left one core idle while the main policy (and each
study's own base policy) trained alone. Where a policy is trained does not change it: the
same weights bit for bit (tests/test_side_by_side_training.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from aeronet.config import Scenario
from aeronet.experiments.policy_cache import PolicyCache, Request
from aeronet.experiments.studies import StudyContext
from aeronet.experiments.sweep import StagedStudy
from aeronet.registry import registry
from aeronet.train import POLICY


class _Recorder:
    """``policy_for`` and ``prefetch`` of a planning context: record, train nothing."""

    def __init__(self, cache: PolicyCache) -> None:
        self.cache = cache
        self.requests: list[Request] = []

    def policy_for(
        self, scenario: Scenario, iterations: int | None = None, init_from: Path | None = None
    ) -> Path:
        self.requests.append((scenario, iterations, init_from))
        return self.cache.folder(scenario, iterations, init_from) / POLICY

    def prefetch(self, requests: Sequence[Request]) -> None:
        self.requests += list(requests)


def study_requests(
    scenario: Scenario, names: Sequence[str], cache: PolicyCache, out_dir: Path, quick: bool
) -> list[Request]:
    """The training requests of studies ``names`` of ``scenario``, in the order their sweeps
    make them (duplicates included; the cache dedupes by folder). Study types that are not
    staged (a plugin's own ``run``) are skipped: they train on demand as before."""
    rec = _Recorder(cache)
    for name in names:
        spec = scenario.studies[name]
        study = registry("study").build(spec, scenario=scenario)
        if not isinstance(study, StagedStudy):
            continue
        ctx = StudyContext(
            scenario=scenario,
            out_dir=out_dir,
            quick=quick,
            policy_for=rec.policy_for,
            log=lambda _msg: None,
            prefetch=rec.prefetch,
        )
        study.sweep(ctx, study.params, name)
    return rec.requests
