/* Algorithm 1's transfer tail, row by row, bit for bit as the numpy reference
 * (aeronet/allocation/qos_heuristic.py: _transfer_tail and _one_row_tail).
 *
 * Bits: every elementwise step is one IEEE double operation in the reference's order (built
 * with -ffp-contract=off, never -ffast-math); exp2 is torch's own vector kernel (Sleef's
 * exp2d4_u10, handed in by the loader), whose lanes are independent, so an entry's value does
 * not depend on where it sits; the row sum replays torch's CPU sum kernel (SumKernel.cpp,
 * cascade_sum on a contiguous double row, 4-lane vectors: vectorized_inner_sum, row_sum,
 * multi_row_sum) addition for addition; argmax / argmin take the first index (a NaN wins),
 * as numpy's do. The loader checks all of this against the reference before it uses it.
 */
#include <immintrin.h>
#include <stdint.h>
#include <stdlib.h>
#include <math.h>
#include <string.h>

#include "omp_rows.h"
#include "torch_replay.h"

typedef aeronet_vec4_fn vec4_fn;
static vec4_fn exp2_v4 = 0;

void aeronet_set_exp2(void *fn) { exp2_v4 = (vec4_fn)fn; }

#define torch_row_sum aeronet_torch_row_sum

/* out[i] = 2^x[i], through the vector kernel for every entry (the last block padded). */
static void exp2_n(const double *x, double *out, int64_t n) { aeronet_vec4_apply(exp2_v4, x, out, n); }

/* For the loader's check: exp2_n over n entries. */
void aeronet_exp2(int64_t n, const double *x, double *out) { exp2_n(x, out, n); }

static int64_t argmax_first(const double *x, int64_t n) {
  int64_t best = 0;
  double v = x[0];
  if (v != v) return 0;
  for (int64_t i = 1; i < n; ++i) {
    if (x[i] != x[i]) return i;
    if (x[i] > v) { v = x[i]; best = i; }
  }
  return best;
}

static int64_t argmin_first(const double *x, int64_t n) {
  int64_t best = 0;
  double v = x[0];
  if (v != v) return 0;
  for (int64_t i = 1; i < n; ++i) {
    if (x[i] != x[i]) return i;
    if (x[i] < v) { v = x[i]; best = i; }
  }
  return best;
}

/* w = (2^(rl / (b + inact)) - 1) * inv_a over n entries (tmp: n doubles of scratch). */
static void weights(const double *b, const double *rl, const double *inact, const double *inv_a,
                    double *w, double *tmp, int64_t n) {
  for (int64_t i = 0; i < n; ++i) tmp[i] = rl[i] / (b[i] + inact[i]);
  exp2_n(tmp, w, n);
  for (int64_t i = 0; i < n; ++i) w[i] = (w[i] - 1.0) * inv_a[i];
}

/* _one_row_tail from iteration 0 on every row of b (m, k), in place. stats[0]: the most
 * iterations a row ran, stats[1]: rows frozen in a 2-cycle. Returns 0, or -1 (no memory). */
static int transfer_tail(int64_t m, int64_t k, double *b_all, const double *rl_all,
                         const double *inv_all, const double *inact_all, const double *pen_all,
                         double db, int64_t iters, int64_t *stats) {
  double *buf = (double *)malloc(sizeof(double) * 5 * (size_t)k);
  if (!buf) return -1;
  double *w = buf, *wp = buf + k, *p = buf + 2 * k, *prev2 = buf + 3 * k, *tmp = buf + 4 * k;
  int64_t ran = 0, frozen = 0;
  for (int64_t r = 0; r < m; ++r) {
    double *b = b_all + r * k;
    const double *rl = rl_all + r * k, *inv_a = inv_all + r * k, *inact = inact_all + r * k,
                 *pen = pen_all + r * k;
    weights(b, rl, inact, inv_a, w, tmp, k);
    for (int64_t i = 0; i < k; ++i) { wp[i] = w[i] + pen[i]; p[i] = b[i] * w[i]; }
    int have_prev2 = 0, wait = 0, froze = 0;
    int64_t ran_row = iters;
    for (int64_t it = 0; it < iters; ++it) {
      const int is_short = torch_row_sum(p, k) > 1.0;
      if (wait) { /* found cycling one transfer ago with an odd count to come */
        wait = 0;
        if (is_short) { ran_row = it + 1; froze = 1; break; }
      }
      if (it % 2 == 0) {
        if (have_prev2 && is_short) {
          int same = 1;
          for (int64_t i = 0; i < k; ++i)
            if (!(b[i] == prev2[i])) { same = 0; break; }
          if (same) {
            if ((iters - it) % 2) wait = 1;
            else { ran_row = it + 1; froze = 1; break; }
          }
        }
        memcpy(prev2, b, sizeof(double) * (size_t)k);
        have_prev2 = 1;
      }
      if (!is_short) { ran_row = it + 1; break; }
      const int64_t f1 = argmax_first(w, k), f2 = argmin_first(wp, k);
      b[f1] += db;
      const double g2 = b[f2];
      const double d2 = g2 - db;
      const double new2 = (1e-12 > d2) ? 1e-12 : d2; /* max(g2 - db, 1e-12), NaN kept */
      b[f2] = new2;
      const double denom = (1.0 + db) - (g2 - new2);
      if (denom != 1.0) {
        for (int64_t i = 0; i < k; ++i) b[i] /= denom;
        weights(b, rl, inact, inv_a, w, tmp, k);
        for (int64_t i = 0; i < k; ++i) { wp[i] = w[i] + pen[i]; p[i] = b[i] * w[i]; }
      }
      const int64_t f[2] = {f1, f2};
      double x[2], e[2];
      for (int j = 0; j < 2; ++j) x[j] = rl[f[j]] / (b[f[j]] + inact[f[j]]);
      exp2_n(x, e, 2);
      for (int j = 0; j < 2; ++j) {
        const double wk = (e[j] - 1.0) * inv_a[f[j]];
        w[f[j]] = wk;
        wp[f[j]] = wk + pen[f[j]];
        p[f[j]] = b[f[j]] * wk;
      }
    }
    if (ran_row > ran) ran = ran_row;
    frozen += froze;
  }
  free(buf);
  stats[0] = ran;
  stats[1] = frozen;
  return 0;
}

typedef struct {
  int64_t k, iters;
  double *b;
  const double *rl, *inv_a, *inact, *pen;
  double db;
  int64_t *stats; /* (m, 2): a chunk's stats at its first row */
} tail_job;

static int tail_chunk(const void *job, int64_t r0, int64_t r1) {
  const tail_job *j = (const tail_job *)job;
  const int64_t o = r0 * j->k;
  return transfer_tail(r1 - r0, j->k, j->b + o, j->rl + o, j->inv_a + o, j->inact + o,
                       j->pen + o, j->db, j->iters, j->stats + 2 * r0);
}

/* transfer_tail over m rows in `parts` chunks side by side (a row's tail is its own); the
 * stats are the chunks' most iterations and summed frozen rows. */
int aeronet_transfer_tail(int64_t parts, int64_t m, int64_t k, double *b_all,
                          const double *rl_all, const double *inv_all, const double *inact_all,
                          const double *pen_all, double db, int64_t iters, int64_t *stats) {
  parts = aeronet_row_parts(m, parts);
  if (parts == 1)
    return transfer_tail(m, k, b_all, rl_all, inv_all, inact_all, pen_all, db, iters, stats);
  int64_t *by_row = (int64_t *)malloc(sizeof(int64_t) * 2 * (size_t)m);
  if (!by_row) return -1;
  const tail_job j = {k, iters, b_all, rl_all, inv_all, inact_all, pen_all, db, by_row};
  const int rc = aeronet_run_rows(tail_chunk, &j, m, parts);
  stats[0] = stats[1] = 0;
  for (int64_t t = 0; t < parts; ++t) {
    int64_t start, stop;
    aeronet_chunk(m, parts, t, &start, &stop);
    if (by_row[2 * start] > stats[0]) stats[0] = by_row[2 * start];
    stats[1] += by_row[2 * start + 1];
  }
  free(by_row);
  return rc;
}

/* numpy's maximum / minimum: NaN if either is NaN. */
static double np_max(double a, double b) { return (a != a || b != b) ? a + b : (a >= b ? a : b); }
static double np_min(double a, double b) { return (a != a || b != b) ? a + b : (a <= b ? a : b); }

/* Applies torch's log2 (which = 0) or expm1 (which = 1) in place to the first n entries of
 * the buffer the caller handed in (a Python callback: torch.log2 is not the exported Sleef
 * kernel on torch's CPU wheels, so only torch gives its bits). */
typedef void (*torch_fn_cb)(int which, int64_t n);

/* _slack_passes_numpy: the passes of Algorithm 1's fronthaul (fronthaul = 1) or power slack
 * loop over the rows of sr (m, k), in place, all rows in lockstep (one log2 and one expm1
 * call per pass, as the numpy passes make them). chi and p_min (m, k) are the rows' working
 * copies (overwritten); p_sum, rh_sum (m,); stuck (m,) receives 1 for the rows whose
 * argmin-chi user sat at the slack cap when more was needed; buf: 2m doubles the callback
 * works on. stats[0]: passes run, stats[1]: live rows summed over the passes.
 * Returns 0, or -1 (no memory). */
int aeronet_slack_passes(int64_t m, int64_t k, double *sr_all, const double *br_all,
                         const double *ar_all, double *chi_all, double *p_min_all,
                         const double *p_sum_in, const double *rh_sum_in, double smax, double t,
                         double cap, double ds, int fronthaul, int64_t max_passes, double ln2,
                         double tiny, uint8_t *stuck, int64_t *stats, double *buf,
                         torch_fn_cb torch_fn) {
  const double inf = __builtin_inf();
  const double busy_above = fronthaul ? cap * (1.0 + 1e-12) : 1.0 + 1e-12;
  const double at_max = smax * (1.0 - 1e-12);
  int64_t *live = (int64_t *)malloc(sizeof(int64_t) * (size_t)(m > 0 ? m : 1));
  int64_t *kk = (int64_t *)malloc(sizeof(int64_t) * (size_t)(m > 0 ? m : 1));
  double *scr = (double *)malloc(sizeof(double) * 8 * (size_t)(m > 0 ? m : 1));
  if (!live || !kk || !scr) { free(live); free(kk); free(scr); return -1; }
  double *p_sum = scr, *rh_sum = scr + m, *cur = scr + 2 * m, *pk = scr + 3 * m,
         *room = scr + 4 * m, *nw = scr + 5 * m, *grow = scr + 6 * m, *blocked = scr + 7 * m;
  int64_t n_live = m, passes = 0, row_passes = 0;
  for (int64_t i = 0; i < m; ++i) {
    live[i] = i;
    p_sum[i] = p_sum_in[i];
    rh_sum[i] = rh_sum_in[i];
    stuck[i] = 0;
  }
  for (int64_t pass = 0; pass < max_passes && n_live > 0; ++pass) {
    ++passes;
    row_passes += n_live;
    for (int64_t j = 0; j < n_live; ++j) { /* up to the log2 arguments */
      const int64_t r = live[j];
      double *chi = chi_all + r * k;
      const int busy = (fronthaul ? rh_sum[j] : p_sum[j]) > busy_above;
      const int64_t c = argmin_first(chi, k);
      double chi2 = inf;
      if (k > 1) { /* the smallest of the others (the chosen entry is written anew below) */
        chi[c] = inf;
        chi2 = chi[0];
        for (int64_t i = 1; i < k; ++i) chi2 = np_min(chi2, chi[i]);
      }
      kk[j] = c;
      cur[j] = sr_all[r * k + c];
      pk[j] = p_min_all[r * k + c];
      const double bk = br_all[r * k + c], ak = ar_all[r * k + c];
      blocked[j] = (cur[j] >= at_max) && busy;
      grow[j] = busy && !(cur[j] >= at_max);
      const double pass_arg = 1.0 + ak / np_max(chi2, tiny);
      if (fronthaul) {
        buf[j] = pass_arg;
      } else {
        room[j] = 1.0 - (p_sum[j] - pk[j]);
        buf[j] = 1.0 + ak * np_max(room[j], 0.0) / np_max(bk, tiny);
        buf[n_live + j] = pass_arg;
      }
    }
    torch_fn(0, fronthaul ? n_live : 2 * n_live);
    for (int64_t j = 0; j < n_live; ++j) { /* up to the expm1 arguments */
      const int64_t r = live[j];
      const double bk = br_all[r * k + kk[j]];
      double s_met, s_pass;
      if (fronthaul) {
        s_met = cur[j] + (rh_sum[j] - cap);
        s_pass = t - bk * buf[j];
      } else {
        s_met = t - bk * buf[j];
        s_pass = t - bk * buf[n_live + j];
        s_met = (room[j] > 0) ? s_met : inf;
      }
      const double n_met = ceil((s_met - cur[j]) / ds - 1e-9);
      const double n_pass = floor((s_pass - cur[j]) / ds + 1e-9) + 1.0;
      const double n = np_min(np_max(np_min(n_met, n_pass), 1.0), 1e12) * grow[j];
      nw[j] = np_min(cur[j] + n * ds, smax);
      buf[j] = np_min((t - nw[j]) / np_max(bk, 1e-12), 700.0) * ln2;
    }
    torch_fn(1, n_live);
    int64_t kept = 0;
    for (int64_t j = 0; j < n_live; ++j) { /* _need_numpy's rest, the updates, the drops */
      const int64_t r = live[j], at = r * k + kk[j];
      const double bk = br_all[at], ak = ar_all[at], e = buf[j];
      const double p_new = np_min(bk * e / np_max(ak, tiny), 1e250);
      sr_all[at] = nw[j];
      chi_all[at] = ak / np_max(e, tiny);
      p_min_all[at] = p_new;
      const double ps = p_sum[j] + (p_new - pk[j]);
      const double rs = fronthaul ? rh_sum[j] - (nw[j] - cur[j]) : rh_sum[j];
      if (grow[j] != 0.0) { /* compacted in place: kept <= j */
        live[kept] = r;
        p_sum[kept] = ps;
        rh_sum[kept] = rs;
        ++kept;
      } else if (blocked[j] != 0.0) {
        stuck[r] = 1;
      }
    }
    n_live = kept;
  }
  stats[0] = passes;
  stats[1] = row_passes;
  free(live);
  free(kk);
  free(scr);
  return 0;
}
