"""List the registered plugins and run their contract checks from the shell.

    python -m aeronet.plugins                         # every plugin, by kind, with its params
    python -m aeronet.plugins list --kind allocator   # one kind
    python -m aeronet.plugins list --json             # machine-readable
    python -m aeronet.plugins list --no-params        # names, origins, targets: imports nothing
    python -m aeronet.plugins check allocator exact   # aeronet.testing on one plugin
    python -m aeronet.plugins check mobility random_waypoint --params '{"pause_max_s": 2}'

For each plugin: its origin (``builtin``, ``entry point <group> (<distribution>)`` or
``runtime``), its target (``module:Class``) and its parameters from the pydantic ``Params``
schema (name, type, default, description, constraints). A plugin is imported only to read its
parameters; one that fails to import is listed with its error instead of ending the listing.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from aeronet.registry import KIND_ALIASES, KINDS, registry

_CONSTRAINTS = ("gt", "ge", "lt", "le", "multiple_of", "min_length", "max_length")


def _type_name(annotation: Any) -> str:
    if annotation is None:
        return "None"
    if isinstance(annotation, type) and not getattr(annotation, "__args__", None):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def _default(field: FieldInfo) -> Any:
    if field.default is not PydanticUndefined:
        value = field.default
    elif field.default_factory is not None:
        try:
            value = field.default_factory()  # type: ignore[call-arg]
        except TypeError:
            return "<factory>"
    else:
        return "<required>"
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    try:
        json.dumps(value)
    except TypeError:
        return repr(value)
    return value


def param_rows(params_model: type[BaseModel]) -> list[dict[str, Any]]:
    """One row per field of a ``Params`` model: name, type, default, description, constraints."""
    rows = []
    for name, field in params_model.model_fields.items():
        constraints = {}
        for meta in field.metadata:
            for key in _CONSTRAINTS:
                value = getattr(meta, key, None)
                if value is not None:
                    constraints[key] = value
        rows.append(
            {
                "name": name,
                "type": _type_name(field.annotation),
                "default": _default(field),
                "required": field.is_required(),
                "description": field.description or "",
                "constraints": constraints,
            }
        )
    return rows


def describe(kind: str, name: str, with_params: bool = True) -> dict[str, Any]:
    """What is known about plugin ``name`` of ``kind``; ``error`` is set if it does not load."""
    reg = registry(kind)
    info: dict[str, Any] = {"name": name, "origin": reg.origin(name), "target": reg.target(name)}
    if not with_params:
        return info
    try:
        cls = reg.get(name)
        model = cls.Params
        info["params"] = param_rows(model)
        doc = (cls.__doc__ or "").strip().splitlines()
        info["summary"] = doc[0] if doc else ""
    except Exception as exc:  # a broken plugin must not end the listing
        info["error"] = f"{type(exc).__name__}: {exc}"
    return info


def catalogue(
    kinds: Sequence[str] = KINDS, with_params: bool = True
) -> dict[str, list[dict[str, Any]]]:
    """``{kind: [plugin info, ...]}`` for every registered plugin of ``kinds``."""
    return {
        kind: [describe(kind, n, with_params) for n in registry(kind).names()] for kind in kinds
    }


def format_text(cat: dict[str, list[dict[str, Any]]]) -> str:
    lines = []
    for kind, plugins in cat.items():
        alias = [a for a, k in KIND_ALIASES.items() if k == kind]
        lines.append(
            f"{kind}"
            + (f" (alias: {', '.join(alias)})" if alias else "")
            + f": {len(plugins)} plugin(s)"
        )
        for p in plugins:
            lines.append(f"  {p['name']}  [{p['origin']}]  {p['target']}")
            if p.get("summary"):
                lines.append(f"      {p['summary']}")
            if "error" in p:
                lines.append(f"      ERROR (does not load): {p['error']}")
            for row in p.get("params", []):
                extra = ", ".join(f"{k}={v}" for k, v in row["constraints"].items())
                default = "required" if row["required"] else f"default {json.dumps(row['default'])}"
                desc = f" -- {row['description']}" if row["description"] else ""
                lines.append(
                    f"      {row['name']}: {row['type']} ({default}{'; ' + extra if extra else ''}){desc}"
                )
            if "params" in p and not p["params"]:
                lines.append("      (no parameters)")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def _cmd_list(args: argparse.Namespace) -> int:
    kinds = [KIND_ALIASES.get(args.kind, args.kind)] if args.kind else list(KINDS)
    for k in kinds:
        if k not in KINDS:
            print(f"unknown plugin kind {args.kind!r}; known: {', '.join(KINDS)}", file=sys.stderr)
            return 2
    cat = catalogue(kinds, with_params=not args.no_params)
    sys.stdout.write(
        json.dumps(cat, indent=2, default=str) + "\n" if args.json else format_text(cat)
    )
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from aeronet.testing import DependencyMissing, check_plugin

    try:
        params = json.loads(args.params) if args.params else None
    except json.JSONDecodeError as exc:
        print(f"--params is not valid JSON: {exc}", file=sys.stderr)
        return 2
    try:
        report = check_plugin(args.kind, args.name, params)
    except AssertionError as exc:
        print(f"FAIL: {exc}", file=sys.stderr)
        return 1
    except DependencyMissing as exc:
        print(f"NOT RUN: {exc}", file=sys.stderr)
        return 3
    except LookupError as exc:  # unknown name or kind, unloadable plugin
        print(f"ERROR: {exc}", file=sys.stderr)
        return 2
    print(f"OK: {report}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m aeronet.plugins", description=__doc__.split("\n\n")[0]
    )
    sub = parser.add_subparsers(dest="command")
    ls = sub.add_parser("list", help="list the registered plugins (the default)")
    ls.add_argument("--kind", help=f"only this kind ({', '.join(KINDS)}; 'agent' = planner)")
    ls.add_argument("--json", action="store_true", help="print JSON")
    ls.add_argument("--no-params", action="store_true", help="do not import plugins to read params")
    ck = sub.add_parser("check", help="run the aeronet.testing contract check on one plugin")
    ck.add_argument("kind")
    ck.add_argument("name")
    ck.add_argument("--params", help="the plugin's params as a JSON object")
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("list", "check", "-h", "--help"):
        argv = ["list", *argv]  # `python -m aeronet.plugins --kind los` lists
    args = parser.parse_args(argv)
    return _cmd_check(args) if args.command == "check" else _cmd_list(args)


if __name__ == "__main__":
    sys.exit(main())
