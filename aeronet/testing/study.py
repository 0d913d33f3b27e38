"""Contract check of study types (the ``study`` plugin kind, :mod:`aeronet.experiments.studies`).

A study is run, not stepped, so the check is static: ``Params`` is a frozen pydantic model that
rejects unknown keys and whose defaults (or the given params) validate; the registry builds it
as ``cls(params)``; it has ``run(ctx, params, name)``; a ``check_scenario`` hook, if any, accepts
the default scenario or raises ``ValueError``. Running a study is the job of its own tests.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel

from aeronet.testing.common import Checker, CheckReport, resolve


def check_study(
    cls_or_name: Any, params: Mapping[str, Any] | BaseModel | None = None, **_: Any
) -> CheckReport:
    """Check a study type (a class or a registered name); see the module docstring."""
    cls, label = resolve("study", cls_or_name)
    chk = Checker("study", label)
    model = getattr(cls, "Params", None)
    chk.expect(
        isinstance(model, type) and issubclass(model, BaseModel),
        "params-model",
        f"class attribute Params is {model!r}, expected a pydantic model (a StudyParams)",
    )
    config = model.model_config
    chk.expect(
        config.get("extra") == "forbid" and bool(config.get("frozen")),
        "params-model",
        "Params.model_config must set extra='forbid' and frozen=True",
    )
    chk.ok("params-model")
    p = params if isinstance(params, model) else model.model_validate(dict(params or {}))
    chk.ok("params-defaults")
    study = cls(p)
    chk.expect(callable(getattr(study, "run", None)), "run", "a study needs run(ctx, params, name)")
    chk.ok("build")
    check = getattr(cls, "check_scenario", None)
    if check is not None:
        from aeronet.config import Scenario

        with contextlib.suppress(ValueError):  # a clear refusal is allowed, nothing else
            check(p, Scenario())
        chk.ok("check-scenario")
    return chk.report
