"""Contract check of mobility plugins (``aeronet.interfaces.MobilityModel``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from pydantic import BaseModel

from aeronet.interfaces import BuildContext, MobilityState
from aeronet.testing.common import Checker, CheckReport, check_params, resolve, same_device
from aeronet.testing.fixtures import BIG_SEEDS, PERMUTED_ROWS, SEEDS, seeded_rng, standard_context
from aeronet.testing.simulate import check_in_simulator

#: Positions may differ by this much [m] between batch layouts (float reductions of other sizes).
_BATCH_ATOL_M = 1e-4


@dataclass
class _Run:
    """The trajectory of one batch: a list of states, slot 0 = reset."""

    states: list[MobilityState]


def _clone(s: MobilityState) -> MobilityState:
    return MobilityState(
        s.user_xy_m.clone(),
        s.user_group.clone(),
        s.rp_xy_m.clone(),
        {k: v.clone() for k, v in s.extra.items()},
    )


def _fields(s: MobilityState) -> dict[str, torch.Tensor]:
    out = {"user_xy_m": s.user_xy_m, "user_group": s.user_group, "rp_xy_m": s.rp_xy_m}
    out.update({f"extra[{k!r}]": v for k, v in s.extra.items()})
    return out


def _check_state(
    chk: Checker, s: Any, num_envs: int, ctx: BuildContext, when: str, keys: Any = None
) -> None:
    """Shapes, dtypes, device, group ids, and the world rules (in the area, out of buildings)."""
    chk.expect(
        isinstance(s, MobilityState),
        "state-type",
        f"{when} returned {type(s).__name__}, not MobilityState",
    )
    k = ctx.world.layout.num_users
    dev, dt = ctx.world.device, ctx.world.dtype
    chk.tensor(s.user_xy_m, "shapes", f"{when}: user_xy_m", (num_envs, k, 2), dtype=dt, device=dev)
    chk.tensor(
        s.user_group, "shapes", f"{when}: user_group", (num_envs, k), dtype=torch.int64, device=dev
    )
    chk.expect(
        isinstance(s.rp_xy_m, torch.Tensor)
        and s.rp_xy_m.dim() == 3
        and s.rp_xy_m.shape[0] == num_envs,
        "shapes",
        f"{when}: rp_xy_m must be (E, G, 2) with E={num_envs}, got {getattr(s.rp_xy_m, 'shape', None)}",
    )
    g = s.rp_xy_m.shape[1]
    chk.tensor(s.rp_xy_m, "shapes", f"{when}: rp_xy_m", (num_envs, g, 2), dtype=dt, device=dev)
    for name, v in s.extra.items():
        chk.expect(
            isinstance(v, torch.Tensor)
            and v.dim() >= 1
            and v.shape[0] == num_envs
            and same_device(v.device, dev),
            "shapes",
            f"{when}: extra[{name!r}] must be a tensor on {dev} with leading dimension E={num_envs}, "
            f"got {getattr(v, 'shape', type(v).__name__)}",
        )
    if keys is not None:
        got = {n: (tuple(v.shape), v.dtype) for n, v in s.extra.items()}
        chk.expect(
            got == keys,
            "state-stable",
            f"{when}: extra tensors {got} differ from reset's {keys} (the simulator copies into them)",
        )
    chk.ok("shapes")
    bad_g = (s.user_group < -1) | (s.user_group >= g)
    chk.expect(
        not bool(bad_g.any()),
        "groups",
        f"{when}: user_group must be -1 or in [0, {g}), got {s.user_group[bad_g][:5].tolist()}",
    )
    chk.ok("groups")
    chk.finite(s.user_xy_m, "finite", f"{when}: user_xy_m")
    x_max, y_max = ctx.world.area_m
    xy = s.user_xy_m
    tol = 1e-6 * max(x_max, y_max)
    out = (
        (xy[..., 0] < -tol)
        | (xy[..., 0] > x_max + tol)
        | (xy[..., 1] < -tol)
        | (xy[..., 1] > y_max + tol)
    )
    if bool(out.any()):
        e, u = out.nonzero()[0].tolist()
        chk.fail(
            "in-area",
            f"{when}: user {u} of env {e} is at {xy[e, u].tolist()} m, outside [0, {x_max:g}] x [0, {y_max:g}]",
        )
    chk.ok("in-area")
    if ctx.city is not None and ctx.city.num_pieces:
        inside = ctx.city.contains(xy)
        if bool(inside.any()):
            e, u = inside.nonzero()[0].tolist()
            chk.fail(
                "out-of-buildings",
                f"{when}: user {u} of env {e} is inside a building at {xy[e, u].tolist()} m",
            )
        chk.ok("out-of-buildings")


def _run(
    chk: Checker,
    model: Any,
    ctx: BuildContext,
    seeds: tuple[int, ...],
    num_slots: int,
    check_rules: bool,
) -> _Run:
    """Reset then step ``num_slots`` slots, with the simulator's counter discipline."""
    rng = seeded_rng(seeds, ctx.world.device)
    state = model.reset(len(seeds), rng)
    if check_rules:
        _check_state(chk, state, len(seeds), ctx, "reset")
    keys = {n: (tuple(v.shape), v.dtype) for n, v in state.extra.items()}
    states = [_clone(state)]
    rng.advance()  # the simulator's slot 1 draws from counter 1
    for t in range(num_slots):
        prev, before = state, _clone(state)
        state = model.step(state, rng)
        if check_rules:
            _check_state(chk, state, len(seeds), ctx, f"step {t + 1}", keys)
            after = _fields(prev)
            for name, v in _fields(before).items():
                chk.close(after[name], v, "no-mutation", f"step {t + 1} mutated its input {name}")
        states.append(_clone(state))
        rng.advance()
    chk.ok("state-stable")
    chk.ok("no-mutation")
    return _Run(states)


def _compare_runs(
    chk: Checker, a: _Run, rows_a: list[int], b: _Run, rows_b: list[int], check: str, atol: float
) -> None:
    for t, (sa, sb) in enumerate(zip(a.states, b.states)):
        fa, fb = _fields(sa), _fields(sb)
        for name in fa:
            if name not in fb:
                chk.fail(check, f"slot {t}: {name} present in one run only")
            va, vb = fa[name][rows_a], fb[name][rows_b]
            tol = atol if va.dtype.is_floating_point else 0.0
            chk.close(va, vb, check, f"slot {t}: {name} of envs {rows_a} vs {rows_b}", atol=tol)


def check_mobility(
    cls_or_name: Any,
    params: Mapping[str, Any] | BaseModel | None = None,
    ctx: BuildContext | None = None,
    *,
    num_slots: int = 50,
) -> CheckReport:
    """Check a mobility plugin against the :class:`~aeronet.interfaces.MobilityModel` contract.

    Checks: Params rules; state shapes, dtypes (the world's), device; group ids in ``[-1, G)``;
    users inside the area and outside every building at reset and over ``num_slots`` slots;
    ``step`` does not mutate its input and keeps the ``extra`` tensors' shapes; seeded
    reproducibility (bitwise); batch independence (3 envs vs. the same seeds permuted inside 5);
    masked resets (a re-keyed env's new episode depends only on its seed, not on its past or on
    the other envs); a float64 world yields float64 states.

    Args:
        cls_or_name: the plugin class, or its registry name.
        params: the plugin's params (mapping or Params instance); defaults if None.
        ctx: the build context; the standard world of :mod:`aeronet.testing.fixtures` if None.
        num_slots: slots stepped for the world-rule checks.

    Raises:
        AssertionError: naming the plugin, the failed check and the offending values.
    """
    cls, label = resolve("mobility", cls_or_name)
    chk = Checker("mobility", label)
    p = check_params(chk, cls, params)
    ctx = ctx or standard_context()
    model = cls(p, ctx)
    for method in ("reset", "step"):
        chk.expect(callable(getattr(model, method, None)), "protocol", f"has no method {method}()")
    chk.ok("protocol")

    base = _run(chk, model, ctx, SEEDS, num_slots, check_rules=True)
    again = _run(chk, cls(p, ctx), ctx, SEEDS, min(num_slots, 10), check_rules=False)
    _compare_runs(
        chk, base, list(range(len(SEEDS))), again, list(range(len(SEEDS))), "reproducible", 0.0
    )
    chk.ok("reproducible")

    short = min(num_slots, 10)
    big = _run(chk, cls(p, ctx), ctx, BIG_SEEDS, short, check_rules=True)
    _compare_runs(
        chk,
        base,
        list(range(len(SEEDS))),
        big,
        list(PERMUTED_ROWS),
        "batch-independence",
        _BATCH_ATOL_M,
    )
    chk.ok("batch-independence")

    _check_masked_reset(chk, model, ctx, short)

    if ctx.world.dtype != torch.float64:
        ctx64 = standard_context(ctx.world.device, torch.float64)
        if ctx.world.layout == ctx64.world.layout:
            _run(chk, cls(p, ctx64), ctx64, SEEDS, 3, check_rules=True)
            chk.ok("float64")
    check_in_simulator(chk, "mobility", cls, p, ctx)
    return chk.report


def _check_masked_reset(chk: Checker, model: Any, ctx: BuildContext, num_slots: int) -> None:
    """Re-key envs 0 and 2 mid-episode as the simulator does; they must match fresh episodes."""
    dev = ctx.world.device
    n = len(SEEDS)
    rng = seeded_rng(SEEDS, dev)
    state = model.reset(n, rng)
    rng.advance()
    for _ in range(3):
        state = model.step(state, rng)
        rng.advance()
    mask = torch.tensor([True, False, True], device=dev)
    new_seeds = torch.tensor([71, 0, 72], dtype=torch.int64, device=dev)
    rng.reseed(new_seeds, mask)
    state = state.where(mask, model.reset(n, rng))
    rng.counter.add_(mask.to(torch.int64))
    fresh_rng = seeded_rng((71, 72), dev)
    fresh = model.reset(2, fresh_rng)
    fresh_rng.advance()
    for t in range(num_slots + 1):
        for name, v in _fields(state).items():
            got = v[mask]
            want = _fields(fresh)[name]
            tol = _BATCH_ATOL_M if got.dtype.is_floating_point else 0.0
            chk.close(
                got,
                want,
                "masked-reset",
                f"slot {t} after a masked reset: {name} of envs [0, 2]",
                atol=tol,
            )
        state = model.step(state, rng)
        rng.advance()
        fresh = model.step(fresh, fresh_rng)
        fresh_rng.advance()
    chk.ok("masked-reset")
