"""Plugin registries: one per kind, built-ins registered in code, third parties by entry point.

A plugin is a class with a class attribute ``Params`` (a pydantic model that validates the
plugin's YAML ``params``) and the batched methods of its kind's protocol (see
``aeronet.interfaces``). Built-ins are registered as import strings (``"module:Class"``) so
that looking up one name imports only that plugin. Third-party packages declare

    [project.entry-points."aeronet.allocator"]
    my_alloc = "my_pkg.alloc:MyAllocator"

and are discovered lazily: entry-point metadata is read on first lookup, and only the
requested entry point is loaded.
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from pydantic import BaseModel, ValidationError

from aeronet.errors import PluginParamsError, RegistryError
from aeronet.validation import format_errors

#: Every plugin kind. ``agent`` is accepted as the user's word for ``planner``.
KINDS: tuple[str, ...] = (
    "city",
    "mobility",
    "membership",
    "los",
    "channel",
    "association",
    "allocator",
    "planner",
    "reward",
    "study",
)
KIND_ALIASES: dict[str, str] = {"agent": "planner"}


@dataclass
class _Entry:
    name: str
    target: Any  # an import string "module:attr" or the loaded object
    origin: str  # "builtin", "entry point <dist>", or "runtime"

    def load(self) -> Any:
        if isinstance(self.target, str):
            module_name, _, attr = self.target.partition(":")
            try:
                module = importlib.import_module(module_name)
                self.target = getattr(module, attr)
            except (ImportError, AttributeError) as exc:
                raise RegistryError(
                    f"plugin {self.name!r} ({self.origin}) could not be loaded from "
                    f"{self.target!r}: {exc}"
                ) from exc
        return self.target


class Registry:
    """Named plugins of one kind.

    Lookups are lazy: ``get(name)`` imports only that plugin. Names are unique across built-ins,
    runtime registrations and entry points; a clash raises :class:`RegistryError`.
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        #: how messages name one entry: "allocator plugin", "study type"
        self.noun = "study type" if kind == "study" else f"{kind} plugin"
        self.group = f"aeronet.{kind}"
        self._entries: dict[str, _Entry] = {}
        self._entry_points_scanned = False

    # -- registration -------------------------------------------------------------------
    def register(self, name: str, target: Any = None, *, origin: str = "runtime") -> Any:
        """Register ``target`` (a class or a ``"module:attr"`` string) under ``name``.

        Used as a decorator when ``target`` is omitted. A duplicate name raises.
        """
        if target is None:

            def decorator(obj: Any) -> Any:
                self.register(name, obj, origin=origin)
                return obj

            return decorator
        if not name or not name.replace("_", "").replace("-", "").isalnum():
            raise RegistryError(f"{self.kind} plugin name {name!r} must be alphanumeric/_/-")
        self._scan_entry_points()
        if name in self._entries:
            raise RegistryError(
                f"duplicate {self.kind} plugin {name!r}: already registered "
                f"({self._entries[name].origin}), again ({origin})"
            )
        self._entries[name] = _Entry(name, target, origin)
        return target

    def unregister(self, name: str) -> None:
        """Remove a plugin (tests, interactive sessions)."""
        self._entries.pop(name, None)

    def _scan_entry_points(self) -> None:
        if self._entry_points_scanned:
            return
        self._entry_points_scanned = True
        groups = [self.group] + [f"aeronet.{a}" for a, k in KIND_ALIASES.items() if k == self.kind]
        for group in groups:
            for ep in metadata.entry_points(group=group):
                dist = getattr(ep, "dist", None)
                origin = f"entry point {group} ({dist.name if dist else 'unknown dist'})"
                if ep.name in self._entries:
                    existing = self._entries[ep.name]
                    if existing.origin == origin and existing.target == ep.value:
                        continue  # the same distribution seen twice on sys.path
                    raise RegistryError(
                        f"duplicate {self.kind} plugin {ep.name!r}: {existing.origin} and {origin}"
                    )
                self._entries[ep.name] = _Entry(ep.name, ep.value, origin)

    def rescan(self) -> None:
        """Forget entry points seen so far and read them again (after a pip install)."""
        self._entries = {n: e for n, e in self._entries.items() if not e.origin.startswith("entry")}
        self._entry_points_scanned = False
        self._scan_entry_points()

    # -- lookup -------------------------------------------------------------------------
    def names(self) -> list[str]:
        self._scan_entry_points()
        return sorted(self._entries)

    def __contains__(self, name: str) -> bool:
        return name in self.names()

    def get(self, name: str) -> Any:
        """The plugin class registered as ``name``; unknown names list the known ones."""
        return self._entry(name).load()

    def _entry(self, name: str) -> _Entry:
        self._scan_entry_points()
        entry = self._entries.get(name)
        if entry is None:
            known = ", ".join(self.names()) or "(none)"
            raise RegistryError(f"unknown {self.noun} {name!r}; known: {known}")
        return entry

    # -- building -----------------------------------------------------------------------
    def params(
        self,
        spec: Any,
        scenario: Any = None,
        **overrides: Any,
    ) -> BaseModel:
        """The validated ``Params`` of ``spec`` (see :meth:`build`), without building it."""
        return self.resolve(spec, scenario, **overrides)[1]

    def resolve(
        self,
        spec: Any,
        scenario: Any = None,
        **overrides: Any,
    ) -> tuple[type, BaseModel]:
        """``(class, validated Params)`` of ``spec``.

        Args:
            spec: a plugin name, or anything with ``name`` and ``params`` (a mapping or an
                already validated ``Params``), e.g. :class:`aeronet.config.PluginSpec`.
            scenario: if given, the class's ``check_scenario(params, scenario)`` hook runs too
                (cross-field checks at load time; a ``ValueError`` becomes one error line).
            overrides: params that replace the spec's (e.g. ``policy_path=`` of ``ppo``).

        Raises:
            RegistryError: unknown name, or the plugin has no ``Params``.
            PluginParamsError: one line per bad key, unknown keys with the known ones.
        """
        name, raw = (spec, {}) if isinstance(spec, str) else (spec.name, spec.params)
        cls = self.get(name)
        model = getattr(cls, "Params", None)
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            raise RegistryError(f"{self.noun} {name!r} has no pydantic Params class")
        if isinstance(raw, model) and not overrides:
            params = raw
        else:
            if not isinstance(raw, (BaseModel, Mapping)) and raw is not None:
                raise PluginParamsError([f"params must be a mapping, got {raw!r}"])
            data = raw.model_dump() if isinstance(raw, BaseModel) else dict(raw or {})
            try:
                params = model.model_validate({**data, **overrides})
            except ValidationError as exc:
                raise PluginParamsError(
                    format_errors(exc, model, prefix="params"), head=f"{self.noun} {name!r}"
                ) from None
        check = getattr(cls, "check_scenario", None)
        if check is not None and scenario is not None:
            try:
                check(params, scenario)
            except ValueError as exc:
                raise PluginParamsError([f"params: {exc}"], head=f"{self.noun} {name!r}") from None
        return cls, params

    def build(self, spec: Any, *args: Any, scenario: Any = None, **overrides: Any) -> Any:
        """Resolve, validate and construct ``spec``: ``cls(params, *args)``.

        The one way every plugin is built (``args`` is usually the :class:`BuildContext`;
        planners add the simulator). The instance carries its typed ``Params`` as ``.params``
        (set here if the constructor did not). Errors as :meth:`resolve`.
        """
        cls, params = self.resolve(spec, scenario, **overrides)
        obj = cls(params, *args)
        if getattr(obj, "params", None) is not params:
            with contextlib.suppress(AttributeError):  # a slotted/frozen plugin keeps its own
                obj.params = params
        return obj

    def origin(self, name: str) -> str:
        return self._entry(name).origin

    def target(self, name: str) -> str:
        t = self._entry(name).target
        return t if isinstance(t, str) else f"{t.__module__}:{t.__qualname__}"


REGISTRIES: dict[str, Registry] = {kind: Registry(kind) for kind in KINDS}


def registry(kind: str) -> Registry:
    """The registry of ``kind`` (``agent`` is an alias of ``planner``)."""
    kind = KIND_ALIASES.get(kind, kind)
    try:
        return REGISTRIES[kind]
    except KeyError:
        raise RegistryError(f"unknown plugin kind {kind!r}; known: {', '.join(KINDS)}") from None


def get_plugin(kind: str, name: str) -> Any:
    return registry(kind).get(name)


def register(kind: str, name: str, target: Any = None) -> Any:
    """Register a plugin at run time (``@register("allocator", "mine")``)."""
    return registry(kind).register(name, target, origin="runtime")


def _builtin(kind: str, name: str, target: str) -> None:
    REGISTRIES[kind]._entries[name] = _Entry(name, target, "builtin")


# Built-ins, as import strings: nothing below is imported until it is asked for.
_BUILTINS: dict[str, dict[str, str]] = {
    "city": {
        "explicit": "aeronet.city.explicit:ExplicitCity",
        "itu_p1410": "aeronet.city.itu_p1410:ItuP1410City",
        "geojson": "aeronet.city.geojson:GeoJsonCity",
    },
    "mobility": {
        "hybrid_rpgm": "aeronet.mobility.hybrid:HybridRpgm",
        "static": "aeronet.mobility.static:StaticUsers",
    },
    "membership": {
        "distance_probabilistic": "aeronet.mobility.membership:DistanceProbabilistic",
        "fixed": "aeronet.mobility.membership:FixedMembership",
    },
    "los": {
        "geometric": "aeronet.channel.los_geometric:GeometricLoS",
        "al_hourani": "aeronet.channel.los_statistical:AlHouraniLoS",
        "itu_p1410": "aeronet.channel.los_statistical:ItuP1410LoS",
        "always": "aeronet.channel.los_statistical:AlwaysLoS",
    },
    "channel": {
        "rician_rayleigh": "aeronet.channel.fading:RicianRayleighChannel",
    },
    "association": {
        "strongest_gain": "aeronet.core.association:StrongestGain",
        "nearest": "aeronet.core.association:Nearest",
    },
    "allocator": {
        "qos_heuristic": "aeronet.allocation.qos_heuristic:QoSHeuristic",
        "dual_ascent": "aeronet.allocation.dual_ascent:DualAscent",
        "exact": "aeronet.allocation.exact:ExactAllocator",
        "equal": "aeronet.allocation.equal:EqualAllocator",
        "proportional_fair": "aeronet.allocation.proportional_fair:ProportionalFair",
    },
    "planner": {
        "ppo": "aeronet.planners.ppo:PPOPlanner",
        "ppo_eq13": "aeronet.planners.ppo:PPOEq13Planner",
        "kmeans_hover": "aeronet.planners.baselines:KMeansHover",
        "centroid": "aeronet.planners.baselines:Centroid",
        "greedy": "aeronet.planners.greedy:Greedy",
        "greedy_far": "aeronet.planners.greedy:GreedyFar",
        "random": "aeronet.planners.baselines:RandomPlanner",
    },
    "reward": {
        "paper": "aeronet.envs.reward:PaperReward",
        "fly_to_point": "aeronet.envs.reward:FlyToPoint",
    },
    "study": {
        "trajectories": "aeronet.experiments.fig3:TrajectoryStudy",
        "altitude_speed_grid": "aeronet.experiments.fig4:AltitudeSpeedGridStudy",
        "allocation_comparison": "aeronet.experiments.fig5:AllocationStudy",
        "altitude_timeseries": "aeronet.experiments.fig6:AltitudeTimeseriesStudy",
        "users_timeseries": "aeronet.experiments.fig7:UsersTimeseriesStudy",
        "robustness": "aeronet.experiments.robustness:RobustnessStudy",
    },
}
for _kind, _items in _BUILTINS.items():
    for _name, _target in _items.items():
        _builtin(_kind, _name, _target)
