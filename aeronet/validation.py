"""One formatter for pydantic validation errors: one line per problem, naming the key.

Used by the scenario loader (:mod:`aeronet.config`), the plugin registries
(:meth:`aeronet.registry.Registry.build`) and every nested plugin spec, so that a bad key reads
the same wherever it is: ``users.mobility.params.speed: unknown key 'speed'; known keys: ...``.
Imports nothing from AeroNet.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ValidationError


def model_at(model: type[BaseModel], loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The nested model class found by walking ``loc`` from ``model`` (None if not a model)."""
    current: Any = model
    for part in loc:
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return None
        if isinstance(part, int):
            continue
        field = current.model_fields.get(part)
        if field is None:
            return None
        ann = field.annotation
        # unwrap Optional / tuple[...] / dict[str, X]
        args = getattr(ann, "__args__", None)
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            current = ann
        elif args:
            inner = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
            current = inner[0] if inner else ann
        else:
            current = ann
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


def format_errors(exc: ValidationError, model: type[BaseModel], prefix: str = "") -> list[str]:
    """One line per error of ``exc`` (raised by ``model``), keys prefixed with ``prefix``.

    An unknown key lists the known keys of the model it was found in.
    """
    lines = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        path = ".".join(str(p) if not isinstance(p, int) else f"[{p}]" for p in loc)
        path = (prefix + "." + path if prefix else path).replace(".[", "[")
        if err["type"] == "extra_forbidden":
            parent = model_at(model, loc[:-1])
            known = ", ".join(sorted(parent.model_fields)) if parent else "?"
            lines.append(f"{path}: unknown key {loc[-1]!r}; known keys: {known}")
        else:
            got = err.get("input")
            got_s = "" if isinstance(got, dict) else f" (got {got!r})"
            lines.append(f"{path}: {err['msg']}{got_s}")
    return lines
