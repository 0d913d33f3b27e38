"""Scenario configuration: YAML -> a frozen, typed, validated :class:`Scenario`.

Everything is checked before anything is built: unknown keys (with the known ones listed),
wrong types, out-of-range values, cross-field rules (groups vs. user count, buildings vs.
area), and every plugin's ``params`` against that plugin's own ``Params`` model. Command-line
overrides (``--set channel.kappa_db=6``) are applied to the raw mapping and go through the
same validation. Errors are :class:`aeronet.errors.ConfigError` with one line per problem.
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from aeronet.errors import ConfigError, PluginParamsError, RegistryError
from aeronet.interfaces import CsiMode
from aeronet.registry import registry
from aeronet.validation import format_errors


class Strict(BaseModel):
    """Frozen, and an unknown key is an error."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class PluginSpec(Strict):
    """A plugin by registry name with its parameters (validated against the plugin's Params)."""

    name: str
    params: dict[str, Any] = Field(default_factory=dict)


def _spec(name: str, **params: Any) -> Any:
    return Field(default_factory=lambda: PluginSpec(name=name, params=dict(params)))


class WorldConfig(Strict):
    area_m: tuple[float, float] = Field((300.0, 300.0), description="x_max, y_max [m]")
    dt_s: float = Field(1.0, gt=0, description="slot duration delta [s]")
    horizon_slots: int = Field(120, ge=1, description="episode length N [slots]")

    @field_validator("area_m")
    @classmethod
    def _positive_area(cls, v: tuple[float, float]) -> tuple[float, float]:
        if v[0] <= 0 or v[1] <= 0:
            raise ValueError(f"both sides must be > 0 m, got {v}")
        return v


class UsersConfig(Strict):
    num_users: int = Field(22, ge=1, description="K")
    num_groups: int = Field(3, ge=0, description="G")
    group_size: int = Field(4, ge=1, description="members per group at the start")
    mobility: PluginSpec = _spec("hybrid_rpgm")
    height_m: float = Field(0.0, ge=0, description="antenna height of ground users [m]")

    @model_validator(mode="after")
    def _groups_fit(self) -> UsersConfig:
        if self.num_groups * self.group_size > self.num_users:
            raise ValueError(
                f"num_groups * group_size = {self.num_groups}*{self.group_size} = "
                f"{self.num_groups * self.group_size} exceeds num_users = {self.num_users}"
            )
        return self

    @property
    def num_individuals(self) -> int:
        return self.num_users - self.num_groups * self.group_size


class UavConfig(Strict):
    count: int = Field(1, ge=1, description="U")
    altitude_m: float = Field(100.0, gt=0, description="fixed flight altitude H [m]")
    speed_max_mps: float = Field(16.0, ge=0, description="v_max [m/s]")
    min_separation_m: float = Field(0.0, ge=0, description="minimum horizontal UAV spacing [m]")
    init: Literal["kmeans", "center", "random"] = "kmeans"
    association: PluginSpec = _spec("strongest_gain")


class ChannelConfig(Strict):
    """The radio link: LoS and channel plugins (path loss and fading constants are the channel
    plugin's own ``params``), the noise and the CSI mode shared by all of them."""

    los: PluginSpec = _spec("geometric")
    model: PluginSpec = _spec("rician_rayleigh")
    noise_psd_dbm_per_hz: float = Field(-170.0, description="N0 [dBm/Hz]")
    csi: CsiMode = Field(
        "mean",
        description="what the allocator and the rates see of the fading (SPEC section 4): "
        "mean (the paper: plan and rate on g-bar = 1), statistical (plan on g-bar, deliver "
        "min(plan, rate on |g|^2), outages counted) or instantaneous (plan and rate on |g|^2)",
    )

    @property
    def noise_psd_w_per_hz(self) -> float:
        return 10.0 ** ((self.noise_psd_dbm_per_hz - 30.0) / 10.0)


#: Keys that moved, old dotted path -> new one (an old key fails with a line naming the new).
MOVED_KEYS: dict[str, str] = {
    f"channel.{k}": f"channel.model.params.{k}"
    for k in ("beta0_db", "alpha_los", "alpha_nlos", "kappa_db")
}


class AllocationConfig(Strict):
    allocator: PluginSpec = _spec("qos_heuristic")
    bandwidth_max_hz: float = Field(20e6, gt=0, description="B_max [Hz]")
    power_max_w: float = Field(2.0, gt=0, description="P_max [W]")
    rate_min_bps: float = Field(1e6, ge=0, description="R_min [bit/s]")
    fronthaul_bps: float = Field(500e6, gt=0, description="HAP fronthaul capacity C_f [bit/s]")


class WarmStartConfig(Strict):
    """Behaviour cloning of a teacher planner before PPO (``aeronet.warm_start``); off unless
    ``planner`` is set. PPO still trains the final policy."""

    planner: str | None = Field(None, description="teacher planner, e.g. greedy; null = off")
    slots: int = Field(120, ge=1, description="slots of teacher rollouts on every world")
    epochs: int = Field(20, ge=1)
    mini_batches: int = Field(8, ge=1)
    learning_rate: float = Field(1e-3, gt=0)
    critic: bool = Field(True, description="also fit the critic to the rollouts' returns")


class SelectConfig(Strict):
    """Checkpoint selection on validation episodes (early stopping, ``aeronet.train``): off
    unless ``every`` > 0. The policy is snapshotted every ``every`` iterations; at the end each
    snapshot and the final policy fly ``num_seeds`` validation episodes (seeds ``seed_start
    ...``, which must not meet the evaluation's) and the best mean reward per slot is kept as
    ``policy.pt`` and ``checkpoint.pt``. Every candidate is a PPO policy of this training run."""

    every: int = Field(0, ge=0, description="snapshot interval in iterations; 0 = off")
    num_seeds: int = Field(32, ge=1, description="validation episodes per candidate")
    seed_start: int = Field(
        20000, ge=0, description="first validation episode seed (disjoint from evaluation's)"
    )


class TrainConfig(Strict):
    """PPO (rsl-rl-lib) training budget and hyper-parameters."""

    num_envs: int = Field(256, ge=1)
    num_steps_per_env: int = Field(24, ge=1)
    iterations: int = Field(150, ge=1)
    save_interval: int = Field(25, ge=1)
    hidden_dims: tuple[int, ...] = (128, 128)
    activation: Literal["elu", "relu", "tanh", "selu", "lrelu"] = "elu"
    init_noise_std: float = Field(0.6, gt=0)
    learning_rate: float = Field(1e-3, gt=0)
    gamma: float = Field(0.95, gt=0, le=1)
    lam: float = Field(0.95, gt=0, le=1)
    num_learning_epochs: int = Field(4, ge=1)
    num_mini_batches: int = Field(4, ge=1)
    clip_param: float = Field(0.2, gt=0)
    entropy_coef: float = Field(0.003, ge=0)
    value_loss_coef: float = Field(1.0, ge=0)
    max_grad_norm: float = Field(1.0, gt=0)
    desired_kl: float | None = Field(0.01, gt=0)
    schedule: Literal["adaptive", "fixed"] = "adaptive"
    obs_normalization: bool = True
    zero_init_actions: bool = Field(
        False,
        description="zero the actor's output layer so the untrained policy's mean action is 0: "
        "with action.mode residual it starts as the look-ahead's own decision (greedy)",
    )
    correction_weight: float = Field(
        0.0,
        ge=0.0,
        description="training only, action.mode residual: subtract this times the squared norm "
        "of the (unit-disc) correction from each training reward, so PPO keeps the "
        "look-ahead's decision unless a correction pays for itself",
    )
    torch_threads: int = Field(2, ge=1)
    seed: int = 0
    warm_start: WarmStartConfig = Field(default_factory=WarmStartConfig)
    select: SelectConfig = Field(default_factory=SelectConfig)


class EvalConfig(Strict):
    seed_start: int = Field(
        10_000, description="held-out seeds start here (training never uses them)"
    )
    num_seeds: int = Field(100, ge=1)
    num_envs: int = Field(100, ge=1, description="episodes evaluated in parallel")
    planners: tuple[PluginSpec, ...] = Field(
        default_factory=lambda: tuple(
            PluginSpec(name=n) for n in ("ppo", "kmeans_hover", "centroid", "greedy", "random")
        )
    )


class LookaheadConfig(Strict):
    """The one-step look-ahead map as an observation (``aeronet.core.lookahead``)."""

    enabled: bool = Field(False, description="append the map to the observation")
    num_directions: int = Field(8, ge=1, le=64, description="headings per step fraction")
    step_fractions: tuple[float, ...] = Field(
        (1.0, 0.5),
        min_length=1,
        description="candidate step lengths / (v_max * dt); values above 1 look further than "
        "one slot can fly (a view of the map, not a reachable move)",
    )
    allocator: str | None = Field(
        "equal",
        description="allocator of the candidate worlds: a registered allocator name, or null "
        "for the scenario's own (exact scores, about 2x the cost with qos_heuristic)",
    )

    best_move: bool = Field(
        False,
        description="also append the map's best reachable move (step fraction <= 1, not "
        "blocked) as (dx, dy) / (v_max * dt): the look-ahead's own decision, which a policy "
        "can follow or refine",
    )
    pursue_far: bool = Field(
        False,
        description="the best move (and a residual action's base) is the best open candidate "
        "of the whole map: one beyond one slot (step fraction > 1) is flown toward along its "
        "chord at v_max, as greedy flies such candidates (planner greedy_far); false = the best "
        "candidate within one step",
    )

    @field_validator("step_fractions")
    @classmethod
    def _fractions(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not (0.0 < f <= 4.0) for f in v):
            raise ValueError(f"every step fraction must lie in (0, 4], got {list(v)}")
        return v


class ObservationConfig(Strict):
    """What the policy sees (eq. 13 by default)."""

    frame: Literal["absolute", "relative"] = Field(
        "absolute",
        description="absolute: eq. (13), every position / area side in [0, 1]; relative: own "
        "position absolute, the others' and the users' relative to it, in [-1, 1]",
    )
    channel: bool = Field(
        False,
        description="append, per user, the last slot's LoS flag and large-scale gain to the "
        "UAV (log10 beta mapped to [0, 1]): the CSI a base station has, beyond eq. (13)",
    )
    time: bool = Field(
        False,
        description="append the episode's elapsed fraction slot / horizon in [0, 1] (a finite "
        "horizon makes the value of a state depend on the time left)",
    )
    lookahead: LookaheadConfig = Field(
        default_factory=LookaheadConfig,
        description="append the one-step look-ahead map: each candidate move's expected "
        "reward minus hovering's (what positions alone cannot tell a policy)",
    )


class ActionConfig(Strict):
    """How a raw policy action becomes a UAV displacement (``aeronet.envs.actions``)."""

    mode: Literal["displacement", "residual"] = Field(
        "displacement",
        description="displacement: the raw action is the move / (v_max dt); residual: it is "
        "added to the look-ahead's best reachable move (needs observation.lookahead.enabled), "
        "so a zero action flies the look-ahead's own decision and PPO learns the correction",
    )
    deadzone: float = Field(
        0.0,
        ge=0.0,
        lt=1.0,
        description="raw actions shorter than this fraction of the unit disc hover exactly; "
        "longer ones are rescaled so that full speed is still reached at norm 1",
    )


class StudySpec(Strict):
    """One study of the run (a figure): its type (a ``study`` plugin) and its parameters."""

    type: str
    params: dict[str, Any] = Field(default_factory=dict)

    @property
    def name(self) -> str:
        """The registry name (``registry("study")``) of the study type."""
        return self.type


class WorldScenario(Strict):
    """The world: everything the simulator reads (area, city, users, UAVs, channel,
    allocation, reward, observation), and nothing a run reads. Frozen."""

    name: str = "scenario"
    description: str = ""
    seed: int = 0
    device: str = Field("cpu", description="'cpu', 'cuda', 'cuda:N' or 'auto'")
    dtype: Literal["float32", "float64"] = "float32"
    world: WorldConfig = Field(default_factory=WorldConfig)
    city: PluginSpec = _spec("itu_p1410")
    users: UsersConfig = Field(default_factory=UsersConfig)
    uav: UavConfig = Field(default_factory=UavConfig)
    channel: ChannelConfig = Field(default_factory=ChannelConfig)
    allocation: AllocationConfig = Field(default_factory=AllocationConfig)
    reward: PluginSpec = _spec("paper")
    observation: ObservationConfig = Field(default_factory=ObservationConfig)
    action: ActionConfig = Field(default_factory=ActionConfig)

    @model_validator(mode="after")
    def _residual_needs_lookahead(self) -> WorldScenario:
        if self.action.mode == "residual" and not self.observation.lookahead.enabled:
            raise ValueError(
                "action.mode: 'residual' adds the raw action to the look-ahead's best move; "
                "set observation.lookahead.enabled: true (or action.mode: displacement)"
            )
        return self

    @field_validator("device")
    @classmethod
    def _device_form(cls, v: str) -> str:
        if v in ("cpu", "cuda", "auto") or (v.startswith("cuda:") and v[5:].isdigit()):
            return v
        raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'auto', got {v!r}")

    def world_plugin_specs(self) -> list[tuple[str, str, PluginSpec]]:
        """Every plugin the simulator builds: (location, kind, spec)."""
        return [
            ("city", "city", self.city),
            ("users.mobility", "mobility", self.users.mobility),
            ("uav.association", "association", self.uav.association),
            ("channel.los", "los", self.channel.los),
            ("channel.model", "channel", self.channel.model),
            ("allocation.allocator", "allocator", self.allocation.allocator),
            ("reward", "reward", self.reward),
        ]

    def params_of(self, spec: PluginSpec, kind: str) -> BaseModel:
        """The validated ``Params`` instance of ``spec`` (a plugin of ``kind``)."""
        return registry(kind).params(spec)

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")

    def config_hash(self, *sections: str) -> str:
        """A short stable hash of the whole config (or of the named top-level sections)."""
        data = self.to_dict()
        if sections:
            data = {k: data[k] for k in sections}
        blob = json.dumps(data, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def world_scenario(self) -> WorldScenario:
        """The world part alone (itself if it is one already)."""
        if type(self) is WorldScenario:
            return self
        return WorldScenario.model_validate(
            {k: getattr(self, k) for k in WorldScenario.model_fields}
        )


class RunConfig(Strict):
    """What a run reads besides the world: training, evaluation and the studies."""

    train: TrainConfig = Field(default_factory=TrainConfig)
    evaluation: EvalConfig = Field(default_factory=EvalConfig)
    studies: dict[str, StudySpec] = Field(default_factory=dict)


class Scenario(WorldScenario):
    """A whole validated scenario file: the world (:class:`WorldScenario`, what the simulator
    reads) plus the run (:class:`RunConfig`: ``train``, ``evaluation``, ``studies``), in one flat
    YAML mapping. Frozen: derive variants with :func:`with_overrides`."""

    train: TrainConfig = Field(default_factory=TrainConfig)
    evaluation: EvalConfig = Field(default_factory=EvalConfig)
    studies: dict[str, StudySpec] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _validation_seeds_are_not_evaluation_seeds(self) -> Scenario:
        sel, ev = self.train.select, self.evaluation
        if sel.every > 0:
            lo, hi = sel.seed_start, sel.seed_start + sel.num_seeds
            if lo < ev.seed_start + ev.num_seeds and ev.seed_start < hi:
                raise ValueError(
                    f"train.select: validation seeds {lo}..{hi - 1} overlap the evaluation "
                    f"seeds {ev.seed_start}..{ev.seed_start + ev.num_seeds - 1}: move "
                    "train.select.seed_start (a policy chosen on the test episodes is not tested)"
                )
        return self

    def run_config(self) -> RunConfig:
        """The run part alone."""
        return RunConfig(train=self.train, evaluation=self.evaluation, studies=self.studies)

    def plugin_specs(self) -> list[tuple[str, str, PluginSpec]]:
        """Every plugin named in the scenario: (location, kind, spec)."""
        specs = self.world_plugin_specs()
        specs += [
            (f"evaluation.planners[{i}]", "planner", p)
            for i, p in enumerate(self.evaluation.planners)
        ]
        return specs


# ----------------------------------------------------------------------------------------
# Errors that name the key and the allowed values
# ----------------------------------------------------------------------------------------
def _check_plugins(scenario: Scenario) -> list[str]:
    """Every plugin (and study) resolved and validated by its registry, with its
    ``check_scenario`` hook; one line per problem, prefixed with where the spec is."""
    specs: list[tuple[str, str, Any]] = list(scenario.plugin_specs())
    specs += [(f"studies.{name}", "study", study) for name, study in scenario.studies.items()]
    lines = []
    for loc, kind, spec in specs:
        try:
            registry(kind).resolve(spec, scenario)
        except RegistryError as exc:
            lines.append(f"{loc}.{'type' if kind == 'study' else 'name'}: {exc}")
        except PluginParamsError as exc:
            lines += [f"{loc}.{line}" for line in exc.lines]
    return lines


def _moved_keys(data: Mapping[str, Any]) -> list[str]:
    """One line per key of :data:`MOVED_KEYS` present in the raw mapping."""
    lines = []
    for old, new in MOVED_KEYS.items():
        node: Any = data
        for part in old.split("."):
            node = node.get(part, _MISSING) if isinstance(node, Mapping) else _MISSING
        if node is not _MISSING:
            lines.append(f"{old} moved to {new} (a parameter of the channel plugin)")
    return lines


_MISSING = object()


def validate_scenario(data: Mapping[str, Any], source: str = "scenario") -> Scenario:
    """Validate a raw mapping into a :class:`Scenario`, or raise one :class:`ConfigError`."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: the top level must be a mapping, got {type(data).__name__}")
    moved = _moved_keys(data)
    if moved:
        raise ConfigError(f"{source}: " + "\n  ".join(moved))
    try:
        scenario = Scenario.model_validate(dict(data))
    except ValidationError as exc:
        raise ConfigError(f"{source}: " + "\n  ".join(format_errors(exc, Scenario))) from None
    lines = _check_plugins(scenario)
    if lines:
        raise ConfigError(f"{source}: " + "\n  ".join(lines))
    return scenario


# ----------------------------------------------------------------------------------------
# Overrides and loading
# ----------------------------------------------------------------------------------------
def apply_override(data: dict[str, Any], assignment: str) -> None:
    """Apply ``"a.b.c=value"`` to the raw mapping (value parsed as YAML) in place."""
    if "=" not in assignment:
        raise ConfigError(f"override {assignment!r}: expected KEY=VALUE, e.g. uav.altitude_m=150")
    key, _, raw = assignment.partition("=")
    key = key.strip()
    parts = key.split(".")
    if not key or any(not p for p in parts):
        raise ConfigError(f"override {assignment!r}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(f"override {assignment!r}: value is not valid YAML ({exc})") from None
    node: Any = data
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part) if isinstance(node, dict) else None
        if nxt is None:
            nxt = {}
            node[part] = nxt
        if not isinstance(nxt, dict):
            raise ConfigError(
                f"override {assignment!r}: {'.'.join(parts[: i + 1])} is not a section"
            )
        node = nxt
    node[parts[-1]] = value


def read_yaml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"scenario file not found: {p}")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from None
    if data is None:  # an empty (or comments-only) file is more likely a mistake than a choice
        raise ConfigError(
            f"{p}: empty scenario (no keys); write {{}} to run with every default explicitly"
        )
    return data


def load_scenario(
    source: str | Path | Mapping[str, Any] | Scenario, overrides: Iterable[str] = ()
) -> Scenario:
    """Load a scenario from a YAML path, a mapping or a Scenario, then apply ``overrides``."""
    overrides = list(overrides)
    if isinstance(source, Scenario):
        if not overrides:
            return source
        data, name = source.to_dict(), source.name
    elif isinstance(source, Mapping):
        data, name = copy.deepcopy(dict(source)), "scenario"
    else:
        data, name = read_yaml(source), str(source)
        base_dir = Path(source).parent
        # Relative file paths inside the scenario (e.g. a GeoJSON city) are relative to it.
        city = data.get("city") if isinstance(data, dict) else None
        if isinstance(city, dict) and isinstance(city.get("params"), dict):
            path = city["params"].get("path")
            if isinstance(path, str) and not Path(path).is_absolute():
                city["params"]["path"] = str((base_dir / path).resolve())
    for assignment in overrides:
        apply_override(data, assignment)
    return validate_scenario(data, source=name)


def with_overrides(scenario: Scenario, overrides: Iterable[str]) -> Scenario:
    """A new validated scenario: ``scenario`` with ``"key=value"`` overrides applied."""
    return load_scenario(scenario, overrides)
