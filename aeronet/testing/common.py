"""Shared plumbing of the contract checks: resolving a plugin, failing loudly, comparing tensors.

Every failure is an :class:`AssertionError` whose message starts with
``"<kind> plugin <label> failed [<check>]: "`` and then names the offending values, so a plugin
author sees at once which rule broke and where.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from pydantic import BaseModel, ValidationError

from aeronet.interfaces import NoParams, PluginParams
from aeronet.registry import registry


class DependencyMissing(RuntimeError):
    """A check needs a part of AeroNet that does not import here (e.g. the simulator's built-ins).

    Not an AssertionError: the plugin under test has not been shown to be wrong.
    """


@dataclass
class CheckReport:
    """What a check function verified: the plugin's label and the names of the passed checks."""

    kind: str
    plugin: str
    checks: list[str] = field(default_factory=list)

    def passed(self, name: str) -> None:
        self.checks.append(name)

    def __str__(self) -> str:
        return f"{self.kind} plugin {self.plugin}: {len(self.checks)} checks passed ({', '.join(self.checks)})"


class Checker:
    """Raises AssertionErrors that name the plugin and the check; records what passed."""

    def __init__(self, kind: str, label: str) -> None:
        self.report = CheckReport(kind, label)

    def fail(self, check: str, message: str) -> None:
        raise AssertionError(
            f"{self.report.kind} plugin {self.report.plugin} failed [{check}]: {message}"
        )

    def expect(self, condition: bool, check: str, message: str) -> None:
        if not condition:
            self.fail(check, message)

    def ok(self, check: str) -> None:
        if check not in self.report.checks:
            self.report.passed(check)

    # -- tensor helpers ------------------------------------------------------------------
    def tensor(
        self,
        value: Any,
        check: str,
        what: str,
        shape: tuple[int, ...],
        *,
        dtype: torch.dtype | None = None,
        floating: bool = False,
        device: torch.device | None = None,
    ) -> torch.Tensor:
        """Assert ``value`` is a tensor of ``shape`` (and dtype / floating / device)."""
        self.expect(
            isinstance(value, torch.Tensor),
            check,
            f"{what} is {type(value).__name__}, not a tensor",
        )
        self.expect(
            tuple(value.shape) == tuple(shape),
            check,
            f"{what} has shape {tuple(value.shape)}, expected {tuple(shape)}",
        )
        if dtype is not None:
            self.expect(
                value.dtype == dtype, check, f"{what} has dtype {value.dtype}, expected {dtype}"
            )
        if floating:
            self.expect(
                value.dtype.is_floating_point,
                check,
                f"{what} has dtype {value.dtype}, expected floating",
            )
        if device is not None:
            self.expect(
                same_device(value.device, device),
                check,
                f"{what} is on {value.device}, the inputs are on {device}",
            )
        return value

    def finite(self, value: torch.Tensor, check: str, what: str) -> None:
        bad = ~torch.isfinite(value)
        if bool(bad.any()):
            idx = bad.nonzero()[0].tolist()
            self.fail(
                check,
                f"{what} has {int(bad.sum())} non-finite entries, first at {idx}: {value[tuple(idx)].item()}",
            )

    def close(
        self,
        got: torch.Tensor,
        want: torch.Tensor,
        check: str,
        what: str,
        *,
        rtol: float = 0.0,
        atol: float = 0.0,
    ) -> None:
        """``got`` equals ``want`` (bitwise when both tolerances are 0; NaNs equal NaNs)."""
        self.expect(
            got.shape == want.shape,
            check,
            f"{what}: shape {tuple(got.shape)} vs {tuple(want.shape)}",
        )
        if not got.dtype.is_floating_point:
            diff = got != want
        elif rtol == 0.0 and atol == 0.0:
            diff = ~((got == want) | (torch.isnan(got) & torch.isnan(want)))
        else:
            diff = ~torch.isclose(got.double(), want.double(), rtol=rtol, atol=atol, equal_nan=True)
        if bool(diff.any()):
            idx = tuple(diff.nonzero()[0].tolist())
            self.fail(
                check,
                f"{what} differs at {list(idx)}: {got[idx].item()!r} vs {want[idx].item()!r} "
                f"({int(diff.sum())} of {diff.numel()} entries differ)",
            )


def same_device(a: torch.device | str, b: torch.device | str) -> bool:
    """``cuda`` and ``cuda:0`` are the same device when one of them leaves the index open."""
    a, b = torch.device(a), torch.device(b)
    return a.type == b.type and (a.index is None or b.index is None or a.index == b.index)


def resolve(kind: str, cls_or_name: Any) -> tuple[type, str]:
    """The plugin class and a label for messages: a registry name or a class."""
    if isinstance(cls_or_name, str):
        cls = registry(kind).get(cls_or_name)
        return cls, f"{cls_or_name!r} ({registry(kind).target(cls_or_name)})"
    cls = cls_or_name
    return cls, f"{getattr(cls, '__module__', '?')}:{getattr(cls, '__qualname__', repr(cls))}"


def check_params(
    chk: Checker, cls: type, params: Mapping[str, Any] | BaseModel | None
) -> BaseModel:
    """The rules every ``Params`` obeys; returns the validated instance to build the plugin with.

    ``Params`` is a :class:`PluginParams` (or :class:`NoParams`) subclass, frozen, with unknown
    keys rejected; its defaults validate (or ``params`` is given for its required fields).
    """
    model = getattr(cls, "Params", None)
    chk.expect(
        isinstance(model, type) and issubclass(model, BaseModel),
        "params-model",
        f"class attribute Params is {model!r}, expected a pydantic model (subclass of PluginParams)",
    )
    chk.expect(
        issubclass(model, (PluginParams, NoParams)),
        "params-model",
        f"Params {model.__qualname__} must subclass aeronet.interfaces.PluginParams",
    )
    config = model.model_config
    chk.expect(
        config.get("extra") == "forbid",
        "params-model",
        f"Params.model_config extra={config.get('extra')!r}: unknown keys must be errors ('forbid')",
    )
    chk.expect(
        bool(config.get("frozen")), "params-model", "Params.model_config must set frozen=True"
    )
    chk.ok("params-model")
    if isinstance(params, BaseModel):
        chk.expect(
            isinstance(params, model),
            "params-defaults",
            f"params is a {type(params).__name__}, not {model.__qualname__}",
        )
        given: dict[str, Any] = params.model_dump()
    else:
        given = dict(params or {})
    required = [n for n, f in model.model_fields.items() if f.is_required() and n not in given]
    if required:
        chk.fail(
            "params-defaults",
            f"Params has required fields {required} without defaults: pass params={{...}} to check it",
        )
    try:
        validated = model.model_validate(given)
    except ValidationError as exc:
        chk.fail("params-defaults", f"Params rejects {given!r}: {exc}")
    chk.ok("params-defaults")
    try:
        model.model_validate({**given, "__not_a_field__": 1})
    except ValidationError:
        pass
    else:
        chk.fail("params-model", "Params accepted the unknown key '__not_a_field__'")
    if model.model_fields:
        name = next(iter(model.model_fields))
        try:
            setattr(validated, name, getattr(validated, name))
        except (ValidationError, TypeError, AttributeError):
            pass
        else:
            chk.fail("params-model", f"Params instance allowed assignment to {name!r} (not frozen)")
    return validated
