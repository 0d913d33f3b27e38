"""``qos_heuristic``: the paper's Algorithm 1 (QoS-aware bandwidth-power allocation), batched.

Per row (cell), in normalised float64 units (:mod:`aeronet.allocation.common`), as written:

1. ``b_k = B/K``, ``s_k = 0`` over the active users.
2. Fronthaul slack (Alg. 1 lines 4-6): while ``sum_k R_hat_k > C_f`` add ``delta_s`` to the
   slack of ``argmin chi``. (Slack changes nothing else inside the ``for`` loop, so this loop only
   ever runs in the first iteration and is run once, before it.)
3. For ``i = 1..I_max``: ``p_min`` by eq. (9); stop if ``sum p_min <= P_max``; ``chi`` by eq. (10);
   move ``delta_b`` from ``argmax chi`` to ``argmin chi`` (``max(., 0)``, renormalised to
   ``B_max``). With ``bandwidth_update="inverse_chi"`` the step is eq. (11),
   ``b_k = B w_k / sum w``, ``w = 1/chi``, instead.
4. Power slack (lines 14-16): while ``sum p_min > P_max`` add ``delta_s`` to ``argmin chi``.
5. Water-filling eq. (12): ``dp_k = [mu - b_k/a_k]^+`` (the paper's form, on top of ``p_min``)
   with the largest ``mu`` such that ``sum dp <= P_rem`` *and* ``sum_k R_k <= C_f``: under a
   binding fronthaul the power that would only raise rates past ``C_f`` stays unspent.

Both ``while`` loops become masked loops over the rows still busy (at most
``K ceil(R_min / (10 delta_s)) + 1`` passes); the ``for`` loop runs on a shrinking set of
rows. Infeasibility: when the slack loop would push the ``argmin chi`` user's slack past
``R_min/10`` the row stops there. Its *least-violating* allocation keeps the bandwidth, serves
users at ``p_min`` in increasing order of ``p_min`` while the power lasts, and gives every
remaining user the same fraction of its ``p_min`` with what is left. Rows that no allocation can
serve (the wideband power floor ``sum_k 0.9 R_min ln2 / a_k > P_max``) end there whatever the
loops do: they skip them and get that allocation on the equal split. Reported slack and
``feasible`` are honest: ``s_k = min(R_min/10, [R_min - R_k]^+)`` of the delivered rates.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch
from pydantic import Field

from aeronet.allocation.common import (
    LN2,
    TINY,
    Problem,
    cap_rates,
    finish,
    normalize,
    rate,
    slack_and_feasible,
    waterfill_paper,
)
from aeronet.interfaces import Allocation, Budget, BuildContext, PluginParams
from aeronet.native import alg1 as native_alg1

_INF = float("inf")


def _need(
    b: torch.Tensor, r_hat: torch.Tensor, a: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``p_min`` (eq. 9) and ``chi`` (eq. 10), finite: ``b (2^{R/b} - 1) / a`` and ``a / (2^{R/b}-1)``."""
    e = torch.expm1((r_hat / b.clamp_min(1e-12)).clamp(max=700.0) * LN2)
    p_min = (b * e / a.clamp_min(TINY)).clamp(max=1e250)
    chi = a / e.clamp_min(TINY)
    return p_min, chi


def _slack_loop(
    s: torch.Tensor,
    b: torch.Tensor,
    prob: Problem,
    ds: float,
    kind: str,
    max_passes: int,
    need_out: dict[str, torch.Tensor] | None = None,
    skip: torch.Tensor | None = None,
    r_hat: torch.Tensor | None = None,
) -> torch.Tensor:
    """Alg. 1's slack loops: while the fronthaul (``kind="fronthaul"``: ``sum R_hat > C_f``) or
    the power (``"power"``: ``sum p_min > P_max``) is short, add ``ds`` to ``argmin chi``.

    Each pass jumps, per row, over the whole run of increments that go to the same user: it
    ends when the need is met, when that user's ``chi`` passes the second smallest (then the
    argmin changes) or at ``R_min/10``; the count comes in closed form from eqs. (9)-(10). So
    a pass is one change of ``argmin chi``, not one ``ds``. Updates ``s (N, K)`` in place and
    returns ``stuck (N,)``: rows whose ``argmin chi`` user already sat at ``R_min/10`` when more
    slack was needed (the heuristic's infeasible rows). ``need_out`` receives the ``busy``
    rows, the only ones the loop may change, and from the power loop the ``p_min (N, K)`` it
    starts from. Rows flagged in ``skip (N,)`` are never busy; ``r_hat (N, K)``, if given, is
    ``(R_min - s) * actf`` at the ``s`` passed in (the caller's, computed once).
    """
    stuck = torch.zeros(s.shape[0], dtype=torch.bool, device=s.device)
    smax, t, cap = prob.slack_max, prob.rate_min, prob.cap
    sr, br, ar, act = s, b, prob.a, prob.act
    if r_hat is None:
        r_hat = (t - sr) * prob.actf
    if kind == "fronthaul":  # the usual case: no row is short, and p_min is not needed
        rh_sum = r_hat.sum(1, keepdim=True)
        busy = rh_sum > cap * (1.0 + 1e-12)
        need = None
    else:
        need = _need(br, r_hat, ar)
        p_sum = need[0].sum(1, keepdim=True)
        busy = p_sum > 1.0 + 1e-12
    if skip is not None:
        busy &= ~skip.unsqueeze(1)
    # Rows that need no slack leave before the first pass (most rows: it would only copy them).
    rows = busy.squeeze(1).nonzero().squeeze(1)
    if need_out is not None:
        need_out["busy"] = rows
        if need is not None:
            need_out["p_min"] = need[0]
    if kind != "fronthaul":  # the power passes never read or update the fronthaul sums
        rh_sum = p_sum
    if rows.numel() == 0:
        return stuck
    sr, br, ar, act, r_hat, rh_sum = (
        x.index_select(0, rows) for x in (sr, br, ar, act, r_hat, rh_sum)
    )
    if need is None:
        p_min, chi = _need(br, r_hat, ar)
        p_sum = p_min.sum(1, keepdim=True)
    else:
        p_min, chi, p_sum = (x.index_select(0, rows) for x in (*need, p_sum))
    chi = torch.where(act, chi, _INF)
    # Only the chosen user's slack changes in a pass: the sums and chi are kept up to date by it.
    if _numpy_tail(s, rows, max_rows=_NUMPY_SLACK_ROWS):
        # A few rows, many passes: the same passes in numpy (see _slack_passes_numpy).
        args = (sr, br, ar, chi, p_min, p_sum, rh_sum)
        s_rows, hit = _slack_passes(*(x.numpy() for x in args), prob, ds, kind, max_passes)
        s.index_copy_(0, rows, torch.from_numpy(s_rows))
        stuck.index_fill_(0, rows[torch.from_numpy(hit)], True)
        return stuck
    inf_col = torch.full_like(p_sum, _INF)
    for _ in range(max_passes):
        busy = (rh_sum > cap * (1.0 + 1e-12)) if kind == "fronthaul" else (p_sum > 1.0 + 1e-12)
        if chi.shape[1] > 1:
            low2 = chi.topk(2, 1, largest=False)
            k, chi2 = low2.indices[:, :1], low2.values[:, 1:]
        else:
            k, chi2 = torch.zeros_like(p_sum, dtype=torch.int64), inf_col
        cur, bk, ak, pk = sr.gather(1, k), br.gather(1, k), ar.gather(1, k), p_min.gather(1, k)
        blocked = busy & (cur >= smax * (1.0 - 1e-12))
        # Slack at which the need is met by this user alone, and at which its chi passes chi2.
        if kind == "fronthaul":
            s_met = cur + (rh_sum - cap)
        else:
            room = 1.0 - (p_sum - pk)
            s_met = t - bk * torch.log2(1.0 + ak * room.clamp_min(0.0) / bk.clamp_min(TINY))
            s_met = torch.where(room > 0, s_met, inf_col)
        s_pass = t - bk * torch.log2(1.0 + ak / chi2.clamp_min(TINY))
        n_met = torch.ceil((s_met - cur) / ds - 1e-9)
        n_pass = torch.floor((s_pass - cur) / ds + 1e-9) + 1.0
        grow = busy & ~blocked
        n = torch.minimum(n_met, n_pass).clamp(1.0, 1e12) * grow
        new = (cur + n * ds).clamp(max=smax)
        p_new, chi_new = _need(bk, t - new, ak)
        sr = sr.scatter(1, k, new)
        chi, p_min = chi.scatter(1, k, chi_new), p_min.scatter(1, k, p_new)
        p_sum = p_sum + (p_new - pk)
        if kind == "fronthaul":
            rh_sum = rh_sum - (new - cur)
        if not bool(grow.all()):
            s.index_copy_(0, rows, sr)
            stuck.index_fill_(0, rows[blocked.squeeze(1)], True)
            keep = grow.squeeze(1).nonzero().squeeze(1)
            rows, sr, br, ar, chi, p_min, p_sum, rh_sum, inf_col = (
                t_.index_select(0, keep)
                for t_ in (rows, sr, br, ar, chi, p_min, p_sum, rh_sum, inf_col)
            )
        if rows.numel() == 0:
            break
    s.index_copy_(0, rows, sr)
    return stuck


#: The bandwidth loop hands its working set to :func:`_transfer_tail`, and the slack loops
#: theirs to :func:`_slack_passes_numpy`, at or below this many rows (on CPU): there each
#: torch operation costs its ~5 us of overhead, not its arithmetic.
_NUMPY_TAIL_ROWS = 2048


#: ... and the bandwidth loop after this many iterations whatever its rows: the rows still
#: short then are the long tail, where the numpy loop's cycle jump saves most iterations.
_NUMPY_TAIL_AFTER = 4
#: The slack loops' passes go to numpy up to this many busy rows: each pass changes one entry
#: per row, so numpy's passes cost less than torch's well past 2,048 rows (measured in one
#: process on the same states: the look-ahead map at K = 50, E = 128 and 256, where 2,000 to
#: 6,000 rows need power slack, 1.04-1.06x faster; K = 22 unchanged, its rows are fewer).
_NUMPY_SLACK_ROWS = 8192


def _numpy_tail(
    x: torch.Tensor, rows: torch.Tensor, it: int | None = None, max_rows: int | None = None
) -> bool:
    """Whether a loop on the working set ``rows`` of ``x`` continues in numpy (on CPU, outside
    autograd): at most ``max_rows`` rows (default ``_NUMPY_TAIL_ROWS``), or the bandwidth
    loop's iteration ``it`` is past the first ones."""
    limit = _NUMPY_TAIL_ROWS if max_rows is None else max_rows
    few = rows.numel() <= limit or (it is not None and it >= _NUMPY_TAIL_AFTER)
    return few and x.device.type == "cpu" and not x.requires_grad


def _torch_fn(fn: object, x: np.ndarray) -> np.ndarray:
    """A torch kernel on a numpy array (zero-copy): transcendental functions stay torch's, so
    the numpy passes round exactly as the torch loop does."""
    return fn(torch.from_numpy(x)).numpy()  # type: ignore[operator]


def _need_numpy(b: np.ndarray, r_hat: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`_need` on numpy arrays, operation for operation."""
    e = _torch_fn(torch.expm1, np.minimum(r_hat / np.maximum(b, 1e-12), 700.0) * LN2)
    return np.minimum(b * e / np.maximum(a, TINY), 1e250), a / np.maximum(e, TINY)


def _final_p_min(
    prob: Problem, b: torch.Tensor, s: torch.Tensor, power_need: dict[str, torch.Tensor]
) -> torch.Tensor:
    """``p_min`` (eq. 9) of every row at the final ``b, s (N, K)``, before the ``actf`` mask.

    The power loop computed it on every row before its passes; the rows it did not touch
    (the rows that skipped the loops among them) still have those inputs, and an element's
    ``expm1`` does not depend on where it sits, so they keep it bit for bit. Only the loop's
    busy rows are computed here.
    """
    p_min, busy = power_need["p_min"], power_need["busy"]
    if busy.numel() == 0:
        return p_min
    t = prob.rate_min
    fresh = _need(b[busy], (t - s[busy]) * prob.actf[busy], prob.a[busy])[0]
    return p_min.index_copy(0, busy, fresh)


def _slack_passes_numpy(
    sr: np.ndarray,
    br: np.ndarray,
    ar: np.ndarray,
    chi: np.ndarray,
    p_min: np.ndarray,
    p_sum: np.ndarray,
    rh_sum: np.ndarray,
    prob: Problem,
    ds: float,
    kind: str,
    max_passes: int,
    stats: dict[str, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_slack_loop`'s passes on its (few) busy rows ``(M, K)`` / ``(M, 1)``, in numpy,
    bit for bit: the same operations in the same order (``log2`` and ``expm1`` torch's), the
    smallest ``chi`` by first index and the second smallest by value (as ``topk``), rows
    dropped once they stop growing. Returns the rows' slack ``(M, K)`` and ``stuck (M,)``.

    A pass costs its ~70 numpy calls on a handful of rows (at the main job's config 63
    passes a call, ~7 rows each), so it is written for few calls: per-row values are 1-D, the
    second smallest ``chi`` is the row minimum with the chosen entry masked (the pass writes
    that entry anew anyway) rather than ``np.partition``'s copy, and the fronthaul sums are
    carried only by the fronthaul loop. ``stats`` (tests) receives the ``passes`` run and
    ``row_passes``, their live rows summed over the passes."""
    smax, t, cap = prob.slack_max, prob.rate_min, prob.cap
    m, width = sr.shape
    out, stuck = sr.copy(), np.zeros(m, dtype=bool)
    sr, live = out, np.arange(m)
    chi, p_min = chi.copy(), p_min.copy()
    p_sum = p_sum[:, 0].copy()
    rh_sum = rh_sum[:, 0].copy() if kind == "fronthaul" else rh_sum[:, 0]
    base = np.arange(m) * width
    fronthaul = kind == "fronthaul"
    busy_above = cap * (1.0 + 1e-12) if fronthaul else 1.0 + 1e-12
    at_max = smax * (1.0 - 1e-12)
    n_live, passes, row_passes = m, 0, 0
    for _ in range(max_passes):
        passes += 1
        row_passes += n_live
        busy = (rh_sum if fronthaul else p_sum) > busy_above
        k = chi.argmin(1)
        fk = k + base  # flat indices of the chosen entries: take / put, not 2-D fancy indexing
        if width > 1:
            chi.put(fk, _INF)  # the second smallest by value: the smallest of the others
            chi2 = chi.min(1)
        else:
            chi2 = np.full(n_live, _INF)
        cur, bk, ak, pk = sr.take(fk), br.take(fk), ar.take(fk), p_min.take(fk)
        blocked = cur >= at_max
        blocked &= busy
        pass_arg = 1.0 + ak / np.maximum(chi2, TINY)
        if fronthaul:
            s_met = cur + (rh_sum - cap)
            s_pass = t - bk * _torch_fn(torch.log2, pass_arg)
        else:
            room = 1.0 - (p_sum - pk)
            met_arg = 1.0 + ak * np.maximum(room, 0.0) / np.maximum(bk, TINY)
            # one log2 call for both (an element's log2 does not depend on where it sits)
            logs = _torch_fn(torch.log2, np.concatenate((met_arg, pass_arg)))
            s_met = t - bk * logs[:n_live]
            s_pass = t - bk * logs[n_live:]
            s_met = np.where(room > 0, s_met, _INF)
        n_met = np.ceil((s_met - cur) / ds - 1e-9)
        n_pass = np.floor((s_pass - cur) / ds + 1e-9) + 1.0
        grow = busy & ~blocked
        # clip as max then min (the same values; np.clip costs several times more)
        n = np.minimum(np.maximum(np.minimum(n_met, n_pass), 1.0), 1e12) * grow
        new = np.minimum(cur + n * ds, smax)
        p_new, chi_new = _need_numpy(bk, t - new, ak)
        sr.put(fk, new)  # in place, flat indices
        chi.put(fk, chi_new)
        p_min.put(fk, p_new)
        p_sum = p_sum + (p_new - pk)
        if fronthaul:
            rh_sum = rh_sum - (new - cur)
        if not grow.all():
            out[live] = sr
            stuck[live[blocked]] = True
            live = live[grow]
            sr, br, ar, chi, p_min, p_sum = (x[grow] for x in (sr, br, ar, chi, p_min, p_sum))
            if fronthaul:
                rh_sum = rh_sum[grow]
            n_live = live.size
            if n_live == 0:
                break
            base = np.arange(n_live) * width
    out[live] = sr
    if stats is not None:
        stats["passes"], stats["row_passes"] = passes, row_passes
    return out, stuck


#: The transfer tail and the slack passes run in C (:mod:`aeronet.native.alg1`) where that
#: reproduces the numpy loops bit for bit (checked on first use); tests set this to False to
#: run numpy's.
_NATIVE = True


def _slack_passes(*args: object) -> tuple[np.ndarray, np.ndarray]:
    """The slack loops' passes on their busy rows: :func:`aeronet.native.alg1.slack_passes`
    where it is available, else :func:`_slack_passes_numpy` (the same bits either way)."""
    if _NATIVE and native_alg1.kernel() is not None:
        return native_alg1.slack_passes(*args)  # type: ignore[arg-type]
    return _slack_passes_numpy(*args)  # type: ignore[arg-type]


def _tail(*args: object) -> torch.Tensor:
    """The bandwidth loop's tail, :func:`_transfer_tail`'s arguments:
    :func:`aeronet.native.alg1.transfer_tail` where it is available, else
    :func:`_transfer_tail` (the same bits either way)."""
    if _NATIVE and native_alg1.tail_kernel() is not None:
        return native_alg1.transfer_tail(*args)  # type: ignore[arg-type]
    return _transfer_tail(*args)  # type: ignore[arg-type]


def _transfer_tail(
    br: torch.Tensor,
    rl: torch.Tensor,
    inv_a: torch.Tensor,
    inact: torch.Tensor,
    pen: torch.Tensor,
    db: float,
    iters: int,
    stats: dict[str, int] | None = None,
) -> torch.Tensor:
    """``iters`` more transfer iterations of :meth:`QoSHeuristic._bandwidth_loop` on CPU rows
    ``(M, K)``, with the loop's arithmetic: the elementwise steps are numpy's (IEEE, in the
    loop's order), ``exp2`` and the row sums stay torch's kernels, argmax / argmin return the
    first index as torch's do, and a row that fits stops changing, so dropping it is exact.

    A transfer changes two entries of a row (and rescales the row only where the ``1e-12``
    floor binds), so ``w = 1/chi`` and ``p = b w`` are updated at those entries, not
    recomputed: an iteration is three passes over the rows (row sum, argmax, argmin).

    **Rows in a cycle jump to the end.** An iteration is a function of the row's ``b`` alone
    (``w`` is a function of ``b`` elementwise, see :func:`_weights`, and a row sum does not
    depend on the other rows), so a row whose ``b`` equals, bit for bit, its ``b`` of two
    iterations before repeats those two states until ``I_max``: it takes the one of the two
    that the last iteration would leave, and leaves the loop. Most rows that never fit settle
    into such a ping-pong within ~10-60 iterations (measured: ~80 % of the tail's rows at
    K = 50), and before this they ran all ``I_max`` transfers. ``stats`` (tests, benchmarks)
    receives ``iterations`` run and rows ``frozen`` in a cycle.
    """
    rl_n, inv_n, inact_n, pen_n = (t.numpy() for t in (rl, inv_a, inact, pen))
    out = br.numpy().copy()
    exp2 = _Exp2()
    # The row state b, w, wp = w + pen, p = b w in one (4, M, K) block and the four per-entry
    # constants in one (M, K, 4) block: dropping rows copies two blocks, not eight arrays, and
    # the constants of the changed entries are one gather of contiguous rows.
    st = np.empty((4, *out.shape))
    st[0] = out
    b, w, wp, p = st
    w[...] = _weights(b, rl_n, inact_n, inv_n, exp2)
    np.add(w, pen_n, out=wp)
    np.multiply(b, w, out=p)
    cst = np.stack((rl_n, inact_n, inv_n, pen_n), -1)
    live = np.arange(b.shape[0])
    done = np.zeros(live.size, dtype=bool)  # rows that fit or cycle: final, written to ``out``
    width = b.shape[1]
    prev2 = None  # b at the last even iteration (the cycle test runs on even ones)
    wait = None  # rows found cycling with an odd count of transfers to come: frozen next
    frozen = ran = 0

    def views() -> tuple:
        """Per working set, not per iteration: the state's rows, their flat views, the
        constants as flat entries, torch's view of ``p`` and a row-sum buffer (with its
        numpy view)."""
        flat = tuple(st.reshape(4, -1))
        row_sum = torch.empty(live.size, dtype=torch.float64)
        sums = (torch.from_numpy(st[3]), row_sum, row_sum.numpy())
        return *st, np.arange(live.size) * width, *flat, cst.reshape(-1, 4), *sums

    b, w, wp, p, base, bf, wf, wpf, pf, consts, p_t, row_sum, row_sum_n = views()
    n_open = live.size
    for it in range(iters):
        if n_open <= _ONE_ROW and it >= _ONE_ROW_FROM:
            # The last few open rows (~40 % of the tail's iterations at K = 22 have one):
            # rows are independent, so each runs its remaining iterations alone, without the
            # vector passes' per-call overhead.
            for j in np.flatnonzero(~done).tolist():
                row_wait = wait is not None and bool(wait[j])
                row_prev2 = None if prev2 is None else prev2[j]
                out[live[j]], ran_row, froze = _one_row_tail(
                    st[:, j].copy(), cst[j], row_prev2, row_wait, db, it, iters, exp2
                )
                ran, frozen = max(ran, ran_row), frozen + froze
            break
        ran = it + 1
        torch.sum(p_t, 1, out=row_sum)  # torch's row sum, as the torch loop's
        open_ = ~done
        short = row_sum_n > 1.0
        short &= open_
        final = open_ & ~short  # fits now
        if wait is not None:  # one transfer later their count to come is even: freeze as is
            cyc = short & wait
            short &= ~cyc
            final |= cyc
            frozen += int(cyc.sum())
            wait = None
        if it % 2 == 0:
            if prev2 is not None:
                cyc = short & (b == prev2).all(1)
                # The states repeat with period 2: the transfers it .. iters-1 to come end on
                # this state for an even count; for an odd one the row makes one more transfer
                # and is frozen then (a test on even iterations only halves its cost; a cycle
                # is found at most one iteration later, which changes nothing).
                if (iters - it) % 2:
                    wait = cyc if cyc.any() else None
                else:
                    short &= ~cyc  # a finished row takes zero steps: b stays as it is
                    final |= cyc
                    frozen += int(cyc.sum())
            prev2 = b.copy()
        if final.any():
            out[live[final]] = b[final]
            done |= final
            left = int(live.size - done.sum())
            n_open = left
            if left == 0:
                break
            if left <= 0.75 * live.size:  # copy the rest only when a quarter has left
                keep = ~done
                live, short, prev2, cst = (x[keep] for x in (live, short, prev2, cst))
                # np.compress is C-contiguous (st[:, keep] is not): the flat views are views
                st = np.compress(keep, st, axis=1)
                wait = None if wait is None else wait[keep]
                done = np.zeros(live.size, dtype=bool)
                b, w, wp, p, base, bf, wf, wpf, pf, consts, p_t, row_sum, row_sum_n = views()
        # A finished row takes a zero step, which leaves it as it is (the torch loop's rule).
        step = np.where(short, db, 0.0)
        # flat indices of the two entries a transfer changes (take / put on flat views are
        # several times cheaper than 2-D fancy indexing)
        f1 = w.argmax(1)
        f1 += base
        f2 = wp.argmin(1)
        f2 += base
        bf[f1] += step
        g2 = bf.take(f2)
        new2 = g2 - step
        np.maximum(new2, 1e-12, out=new2)
        bf.put(f2, new2)
        denom = (1.0 + step) - (g2 - new2)
        scaled = denom != 1.0  # x / 1.0 is x: only these rows change beyond two entries
        if scaled.any():  # integer rows: cheaper than a boolean mask, the same entries
            rows = np.flatnonzero(scaled)
            bs = b.take(rows, 0) / denom.take(rows)[:, None]
            b[rows] = bs
            rl_s, inact_s, inv_s, pen_s = np.moveaxis(cst.take(rows, 0), -1, 0)
            ws = _weights(bs, rl_s, inact_s, inv_s, exp2)
            w[rows], wp[rows], p[rows] = ws, ws + pen_s, bs * ws
        f = np.concatenate((f1, f2))
        bk = bf.take(f)
        rl_k, inact_k, inv_k, pen_k = consts.take(f, 0).T  # one contiguous gather of the four
        wk = _weights(bk, rl_k, inact_k, inv_k, exp2)
        wf.put(f, wk)
        wpf.put(f, wk + pen_k)
        pf.put(f, bk * wk)
    else:
        out[live] = b
    if stats is not None:
        stats["iterations"] = ran
        stats["frozen"] = frozen
    return torch.from_numpy(out)


#: :func:`_transfer_tail` hands its open rows to :func:`_one_row_tail`, one by one, once at
#: most this many are left (0: never), from iteration ``_ONE_ROW_FROM`` on (tests hand rows
#: over at every iteration, with every state a row can be in).
_ONE_ROW = 3
_ONE_ROW_FROM = 0


def _one_row_tail(
    row: np.ndarray,
    cst: np.ndarray,
    prev2: np.ndarray | None,
    wait: bool,
    db: float,
    it0: int,
    iters: int,
    exp2: _Exp2,
) -> tuple[np.ndarray, int, int]:
    """:func:`_transfer_tail`'s iterations ``it0 .. iters - 1`` on one open row, operation for
    operation: ``row (4, K)`` its ``b, w, wp, p``, ``cst (K, 4)`` its constants, ``prev2`` its
    ``b`` at the last even iteration (None before the first), ``wait`` its pending cycle
    freeze. Returns the row's final ``b``, the iterations run and 1 if it froze in a cycle.

    The same arithmetic on the same values: the row sum is torch's on a ``(1, K)`` row (a row
    sum does not depend on the other rows), ``exp2`` the padded one (it does not depend on
    where an entry sits), argmax / argmin numpy's first index, and the scalar steps IEEE
    doubles in the vector loop's order."""
    b, w, wp, p = row
    rl, inact, inv_a, pen = np.ascontiguousarray(cst.T)
    p_t = torch.from_numpy(p[None])
    row_sum = torch.empty(1, dtype=torch.float64)
    row_sum_n = row_sum.numpy()
    for it in range(it0, iters):
        torch.sum(p_t, 1, out=row_sum)
        short = bool(row_sum_n[0] > 1.0)
        final = not short
        if wait:  # found cycling one transfer ago with an odd count to come: frozen now
            wait = False
            if short:
                return b, it + 1, 1
        if it % 2 == 0:
            if prev2 is not None and short and bool((b == prev2).all()):
                if (iters - it) % 2:
                    wait = True
                else:
                    return b, it + 1, 1
            prev2 = b.copy()
        if final:
            return b, it + 1, 0
        f1 = int(w.argmax())
        f2 = int(wp.argmin())
        b[f1] += db
        g2 = float(b[f2])
        new2 = max(g2 - db, 1e-12)
        b[f2] = new2
        denom = (1.0 + db) - (g2 - new2)
        if denom != 1.0:
            b /= denom
            ws = _weights(b, rl, inact, inv_a, exp2)
            w[...] = ws
            np.add(ws, pen, out=wp)
            np.multiply(b, ws, out=p)
        f = np.array((f1, f2))
        bk = b[f]
        wk = _weights(bk, rl[f], inact[f], inv_a[f], exp2)
        w[f] = wk
        wp[f] = wk + pen[f]
        p[f] = bk * wk
    return b, iters, 0


#: ``exp2`` inputs of the numpy tail are padded to a multiple of this many elements.
_EXP2_BLOCK = 16


class _Exp2:
    """torch's ``exp2`` on numpy arrays padded to whole ``_EXP2_BLOCK`` blocks, in buffers kept
    from call to call (the tail calls it twice per iteration on a few hundred entries)."""

    def __init__(self) -> None:
        self.inp, self.res = np.zeros(0), np.zeros(0)
        self.views: dict[int, tuple[np.ndarray, np.ndarray, torch.Tensor, torch.Tensor]] = {}

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``2 ** x`` (any shape), a view into the buffer: valid until the next call."""
        n = x.size
        m = -(-n // _EXP2_BLOCK) * _EXP2_BLOCK
        if m > self.inp.size:  # grow (padding entries are zero at first, then any finite value)
            size = max(m, 2 * self.inp.size)
            self.inp, self.res = np.zeros(size), np.empty(size)
            self.views = {}
        if m not in self.views:  # slicing a tensor costs as much as the exp2 of a few hundred
            inp, res = self.inp[:m], self.res[:m]
            self.views[m] = (inp, res, torch.from_numpy(inp), torch.from_numpy(res))
        inp, res, inp_t, res_t = self.views[m]
        inp[:n] = x.reshape(-1)
        torch.exp2(inp_t, out=res_t)
        return res[:n].reshape(x.shape)


def _weights(
    b: np.ndarray,
    rl: np.ndarray,
    inact: np.ndarray,
    inv_a: np.ndarray,
    exp2: _Exp2 | None = None,
) -> np.ndarray:
    """``w = (2^{r/b} - 1) / a`` as the bandwidth loop computes it (torch's ``exp2``).

    torch evaluates ``exp2`` in vector blocks and the last partial block with its scalar
    loop, and the two can differ by 1 ulp: an element's value would depend on where it sits in
    the array. Padded to a whole number of blocks (:class:`_Exp2`), every element takes the
    vector path, so ``w`` is a function of its inputs alone (the cycle test of
    :func:`_transfer_tail` needs that). The torch loop is not padded: its ``w`` differs at
    most by that ulp, which feeds only comparisons (tests/test_allocation_tail.py compares
    the two loops' bandwidths).
    """
    e = (exp2 or _Exp2())(rl / (b + inact))
    return (e - 1.0) * inv_a


class QoSHeuristic:
    """Algorithm 1 of the paper, batched over rows; see the module docstring."""

    class Params(PluginParams):
        delta_b_hz: float = Field(0.2e6, gt=0, le=1e12, description="bandwidth step [Hz]")
        delta_s_bps: float = Field(1e4, gt=0, le=1e12, description="slack step [bit/s]")
        max_iters: int = Field(200, ge=0, le=1_000_000, description="I_max")
        bandwidth_update: Literal["transfer", "inverse_chi"] = "transfer"
        waterfill_iters: int = Field(12, ge=1, le=200, description="Newton steps on mu (fronthaul)")

    def __init__(
        self, params: QoSHeuristic.Params | None = None, ctx: BuildContext | None = None
    ) -> None:
        self.params = params or self.Params()

    def allocate(
        self, gain_hz_per_w: torch.Tensor, active: torch.Tensor, budget: Budget
    ) -> Allocation:
        """``gain_hz_per_w (N,K)`` [Hz/W], ``active (N,K)`` bool -> :class:`Allocation` (SI units)."""
        prob = normalize(gain_hz_per_w, active, budget)
        if prob.a.shape[1] == 0:  # no users at all
            z = prob.a
            return finish(prob, z, z, z, z, torch.ones(z.shape[0], dtype=torch.bool))
        prm = self.params
        bw = max(float(budget.bandwidth_hz), 1e-30)
        db, ds = prm.delta_b_hz / bw, prm.delta_s_bps / bw
        a, act, actf = prob.a, prob.act, prob.actf
        k = a.shape[1]
        max_passes = k * math.ceil(prob.slack_max / ds - 1e-9) + 1 if prob.slack_max > 0 else 1
        b = actf / prob.n_act.clamp_min(1.0).unsqueeze(1)
        s = torch.zeros_like(b)
        # No split can serve a row whose wideband power floor for 0.9 R_min (a bit costs at
        # least ln2 / a_k of power) exceeds P_max: it skips the loops, all slack at R_min/10.
        floor = ((prob.rate_min - prob.slack_max) * LN2 * actf / a.clamp_min(TINY)).sum(1)
        skipped = (floor > 1.0) & (prob.rate_min > prob.slack_max)
        # The loops run on every row and leave the skipped ones alone (``skip``), instead of
        # on copies of the others: at ~4,000 rows of a look-ahead map each full-size copy
        # costs what its arithmetic would, and there are a few skipped rows in most maps.
        skip = skipped if bool(skipped.any()) else None
        if skip is not None:
            s[skip] = prob.slack_max * actf[skip]
        r_hat = (prob.rate_min - s) * actf  # R_hat = R_min - s, unchanged by the bandwidth loop
        front: dict[str, torch.Tensor] = {}
        stuck = _slack_loop(s, b, prob, ds, "fronthaul", max_passes, front, skip, r_hat)
        if front["busy"].numel():  # the fronthaul loop added slack
            r_hat = (prob.rate_min - s) * actf
        # (the loop writes b in place only on the rows it works on: never a skipped one)
        b_loop = self._bandwidth_loop(b, prob, r_hat, db, skip)
        if skip is not None:  # a skipped row keeps the equal split (not renormalised)
            b_loop = torch.where(skip.unsqueeze(1), b, b_loop)
        b = b_loop
        power_need: dict[str, torch.Tensor] = {}
        stuck |= _slack_loop(s, b, prob, ds, "power", max_passes, power_need, skip, r_hat)
        stuck |= skipped
        p_min = _final_p_min(prob, b, s, power_need) * actf
        dp, r_full, over = waterfill_paper(
            b,
            a,
            p_min,
            1.0 - p_min.sum(1),
            prob.cap,
            act & ~stuck.unsqueeze(1),
            prm.waterfill_iters,
            with_rates=True,
        )
        p = p_min + dp
        redo = stuck.clone()  # rows whose power differs from the one r_full was computed at
        if over is not None:
            redo[over] = True
        if bool(stuck.any()):  # (p and r_full are this call's own tensors: written in place)
            p.index_copy_(0, stuck.nonzero().squeeze(1), self._least_violating(p_min[stuck]))
        if bool(redo.any()):
            rows = redo.nonzero().squeeze(1)
            r_rows = rate(b.index_select(0, rows), p.index_select(0, rows), a.index_select(0, rows))
            r_full.index_copy_(0, rows, r_rows)
        r = cap_rates(r_full * actf, prob.cap)
        slack, feasible = slack_and_feasible(r, prob)
        return finish(prob, b, p, slack, r, feasible)

    def _bandwidth_loop(
        self,
        b: torch.Tensor,
        prob: Problem,
        r_hat: torch.Tensor,
        db: float,
        skip: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Alg. 1 lines 2-13 on the rows still short of power (a shrinking working set).

        A row stops moving bandwidth as soon as its ``p_min`` fits (masked step); finished
        rows are dropped from the working set every few iterations, and the rows flagged in
        ``skip (N,)`` at the first. Works in ``b`` (N, K) in place.
        """
        rows = torch.arange(b.shape[0], device=b.device)
        # br is replaced, never written in place: it starts as b itself (no copy)
        br, inv_a = b, (1.0 / prob.a.clamp_min(TINY)).clamp(max=1e300) * prob.actf
        rl = r_hat
        inact = 1.0 - prob.actf  # keeps 0/0 out of r_hat / b for inactive users
        pen = None  # +inf on inactive users: made for the rows left after the first iteration
        transfer = self.params.bandwidth_update == "transfer"
        for it in range(self.params.max_iters):
            # w = 1/chi = p_min / b; exp2 - 1 (not expm1) is twice as fast and exact enough
            # to pick rows and users. Active users keep b >= 1e-12 (w stays finite or inf).
            w = (torch.exp2(rl / (br + inact)) - 1.0) * inv_a
            short = (br * w).sum(1, keepdim=True) > 1.0
            if it == 0 and skip is not None:
                short &= ~skip.unsqueeze(1)
            if it % 4 == 0:
                if not bool(short.all()):
                    if it > 0:  # (at the first iteration br is still b)
                        b.index_copy_(0, rows, br)
                    keep = short.squeeze(1).nonzero().squeeze(1)
                    rows, br, inv_a, rl, inact, w, short = (
                        t.index_select(0, keep) for t in (rows, br, inv_a, rl, inact, w, short)
                    )
                    pen = None if pen is None else pen.index_select(0, keep)
                if rows.numel() == 0:
                    break
                if pen is None:
                    act = prob.act if rows.numel() == b.shape[0] else prob.act.index_select(0, rows)
                    pen = torch.where(act, 0.0, _INF)
                if transfer and _numpy_tail(br, rows, it):
                    # The long tail (rows that never fit run all I_max transfers): the same
                    # arithmetic in numpy, whose per-operation cost is a third of torch's.
                    br = _tail(br, rl, inv_a, inact, pen, db, self.params.max_iters - it)
                    break
            if transfer:
                step = db * short.to(br.dtype)  # (M, 1): zero once a row's p_min fits
                k1 = w.max(1, keepdim=True).indices  # argmin chi
                k2 = (w + pen).min(1, keepdim=True).indices  # argmax chi over active users
                br = br.scatter_add(1, k1, step)
                g2 = br.gather(1, k2)
                new2 = (g2 - step).clamp_min(1e-12)
                br = br.scatter(1, k2, new2)
                # the row summed to 1 before the move: renormalise without another reduction
                br = br / (1.0 + step - (g2 - new2))
            else:
                br_new = w.clamp(max=1e250)
                br_new = br_new / br_new.sum(1, keepdim=True).clamp_min(TINY)
                br = torch.where(short, br_new, br)
        if br is not b:
            b.index_copy_(0, rows, br)
        return b / b.sum(1, keepdim=True).clamp_min(1.0)

    @staticmethod
    def _least_violating(p_min: torch.Tensor) -> torch.Tensor:
        """Power of rows whose QoS targets need more than ``P_max`` (normalised, ``(M, K)``)."""
        srt, order = p_min.sort(1)
        served = srt.cumsum(1) <= 1.0
        left = (1.0 - (srt * served).sum(1, keepdim=True)).clamp_min(0.0)
        need = (srt * ~served).sum(1, keepdim=True)
        frac = (left / need.clamp_min(TINY)).clamp(max=1.0)
        out = torch.where(served, srt, srt * frac)
        return torch.empty_like(out).scatter_(1, order, out)
