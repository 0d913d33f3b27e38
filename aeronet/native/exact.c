/* The `exact` allocator's solve (aeronet/allocation/exact.py: solve and everything it calls),
 * row by row, bit for bit as the torch reference.
 *
 * Why row by row is the same: every step of the reference is elementwise or a reduction
 * within a row; its batch-wide branches (`if need.any()`, the bracket loop's early break, the
 * fronthaul trim) only skip work that leaves a row unchanged, so each row here runs exactly
 * the reference's operations on its own values.
 *
 * Bits: every elementwise step is one IEEE double operation in the reference's order (built
 * with -ffp-contract=off, never -ffast-math), with torch's conventions: `scalar / tensor` is
 * torch's `reciprocal(t) * scalar`, `addcmul` is one fused multiply-add, clamps and
 * minimum / maximum propagate NaN. The transcendentals are the very kernels torch calls on
 * its AVX2 CPU wheels, handed in by the loader: MKL's vdExp / vdLn / vdLog2 (exported in their
 * Fortran form) and Sleef's log1pd4_u10avx2 / expm1d4_u10avx2; asinh is glibc's, as torch's.
 * Row sums replay torch's CPU sum kernel (torch_replay.c). The loader checks all of this against
 * torch before it uses the kernel.
 */
#include <immintrin.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "omp_rows.h"
#include "torch_replay.h"

typedef void (*vml_fn)(const int *, const double *, double *);
typedef aeronet_vec4_fn vec4_fn;

#define rsum aeronet_torch_row_sum
#define vec4_n aeronet_vec4_apply
static vml_fn v_exp = 0, v_ln = 0, v_log2 = 0;
static vec4_fn v_log1p = 0, v_expm1 = 0;

void aeronet_exact_set(void *exp_fn, void *ln_fn, void *log2_fn, void *log1p_fn,
                       void *expm1_fn) {
  v_exp = (vml_fn)exp_fn;
  v_ln = (vml_fn)ln_fn;
  v_log2 = (vml_fn)log2_fn;
  v_log1p = (vec4_fn)log1p_fn;
  v_expm1 = (vec4_fn)expm1_fn;
}

static const double LN2 = 0.6931471805599453;
static const double TINY = 1e-300;
static const double BIG = 1e250;
static const double V0 = -700.0;

/* ---- torch's elementwise conventions ---------------------------------------------------- */
static inline double cmin(double x, double lo) { return x < lo ? lo : x; } /* clamp_min */
static inline double cmax(double x, double hi) { return x > hi ? hi : x; } /* clamp(max=) */
static inline double clamp2(double x, double lo, double hi) { return cmax(cmin(x, lo), hi); }
/* clamp with tensor bounds: NaN in a bound gives NaN */
static inline double clampt(double x, double lo, double hi) {
  if (lo != lo || hi != hi) return NAN;
  return cmax(cmin(x, lo), hi);
}
static inline double tmax(double a, double b) { return (a != a || b != b) ? NAN : (a > b ? a : b); }
static inline double tmin(double a, double b) { return (a != a || b != b) ? NAN : (a < b ? a : b); }
static inline double rdiv(double s, double t) { return (1.0 / t) * s; } /* scalar / tensor */

/* The same conventions on 4 lanes: MAXPD / MINPD return their second operand when either is
 * NaN or both are equal, which is what cmin / cmax return. */
static inline __m256d vcmin(__m256d x, double lo) { return _mm256_max_pd(_mm256_set1_pd(lo), x); }
static inline __m256d vcmax(__m256d x, double hi) { return _mm256_min_pd(_mm256_set1_pd(hi), x); }
static inline __m256d vset(double x) { return _mm256_set1_pd(x); }

/* The costs table's lerp on 4 lanes at i = floor(pos) (a NaN lane reads record 0 and gives
 * NaN): one 32-byte record per lane, transposed, then the two fmas. */
static inline void vlerp_costs(const double *tab, __m256d pos, __m256d *bw, __m256d *pa) {
  __m256d i = _mm256_floor_pd(pos);
  __m256d w = _mm256_sub_pd(pos, i);
  __m256d nan = _mm256_cmp_pd(pos, pos, _CMP_UNORD_Q);
  int32_t idx[4];
  _mm_storeu_si128((__m128i *)idx, _mm256_cvttpd_epi32(_mm256_andnot_pd(nan, i)));
  __m256d r0 = _mm256_loadu_pd(tab + 4 * (int64_t)idx[0]);
  __m256d r1 = _mm256_loadu_pd(tab + 4 * (int64_t)idx[1]);
  __m256d r2 = _mm256_loadu_pd(tab + 4 * (int64_t)idx[2]);
  __m256d r3 = _mm256_loadu_pd(tab + 4 * (int64_t)idx[3]);
  __m256d t0 = _mm256_unpacklo_pd(r0, r1), t1 = _mm256_unpackhi_pd(r0, r1);
  __m256d t2 = _mm256_unpacklo_pd(r2, r3), t3 = _mm256_unpackhi_pd(r2, r3);
  *bw = _mm256_fmadd_pd(_mm256_permute2f128_pd(t1, t3, 0x20), w,
                        _mm256_permute2f128_pd(t0, t2, 0x20));
  *pa = _mm256_fmadd_pd(_mm256_permute2f128_pd(t1, t3, 0x31), w,
                        _mm256_permute2f128_pd(t0, t2, 0x31));
}

/* ---- transcendentals: torch's own kernels ------------------------------------------------ */
static void exp_n(const double *x, double *out, int64_t n) { int m = (int)n; v_exp(&m, x, out); }
static double exp1(double x) { double r; int m = 1; v_exp(&m, &x, &r); return r; }
static double ln1(double x) { double r; int m = 1; v_ln(&m, &x, &r); return r; }
static void ln_n(const double *x, double *out, int64_t n) { int m = (int)n; v_ln(&m, x, out); }
static void log2_n(const double *x, double *out, int64_t n) { int m = (int)n; v_log2(&m, x, out); }
static double log1p1(double x) { double r; vec4_n(v_log1p, &x, &r, 1); return r; }

/* ---- the problem of one row, in gain-sorted coordinates ---------------------------------- */
typedef struct {
  int64_t K;
  double t, smax, cap, ln_h3;
  int newton_iters, search_iters;
  /* The tables, one record per entry so that a lookup touches one cache line (the costs
   * table is 5 MB): (ln hinv(e^v), its forward difference) and (bandwidth per bit, its
   * difference, a * power per bit, its difference). */
  const double *g_tab;
  double g_step, g_top;
  const double *c_tab;
  double c_step, c_top;
} Ctx;

typedef struct {
  const Ctx *cx;
  int64_t K;
  double n;
  double *a, *lna, *inv_a, *actf, *pos;
  const double *mask; /* price_costs' mask (actf or reach) */
  /* scratch, K each */
  double *v, *t1, *t2, *t3, *t4, *t5;
  /* stage data */
  const double *served, *unserved;
  double low, n_r;
} Row;

/* _lerp: f[i] + df[i] w (one fma), at pos = clamp((v - V0) / step, 0, top); f and df are the
 * first two entries of record i (stride doubles each). */
static inline double lerp(const double *tab, int64_t stride, double step, double top, double v,
                          int64_t *idx, double *wout) {
  double pos = clamp2((v - V0) / step, 0.0, top);
  if (pos != pos) { /* torch would fail on the index; give NaN, never read out of range */
    *idx = 0;
    *wout = pos;
    return pos;
  }
  double i = floor(pos);
  double w = pos - i;
  int64_t j = (int64_t)i;
  *idx = j;
  *wout = w;
  return fma(tab[j * stride + 1], w, tab[j * stride]);
}

static inline double h_from_log(double g, double lg) {
  double direct = (1.0 + g) * lg - g;
  double gs = cmax(g, 1e-3);
  double series = (gs * gs) * ((0.5 - gs / 6.0) + (gs * gs) / 12.0);
  double small = g < 1e-3 ? 1.0 : 0.0;
  return cmin(direct + small * (series - direct), 0.0);
}

/* costs_log over K entries: bw, pw from v (and y when accurate). */
static void costs_log(Row *r, const double *v, const double *y, int accurate, double *bw,
                      double *pw) {
  const Ctx *cx = r->cx;
  const int64_t K = r->K;
  if (!accurate) {
    int64_t k = 0;
    for (; k + 4 <= K; k += 4) {
      __m256d pos = _mm256_div_pd(_mm256_sub_pd(_mm256_loadu_pd(v + k), vset(V0)), vset(cx->c_step));
      pos = vcmax(vcmin(pos, 0.0), cx->c_top);
      __m256d bwv, pa;
      vlerp_costs(cx->c_tab, pos, &bwv, &pa);
      _mm256_storeu_pd(bw + k, bwv);
      _mm256_storeu_pd(pw + k, vcmax(_mm256_mul_pd(pa, _mm256_loadu_pd(r->inv_a + k)), 1e250));
    }
    for (; k < K; ++k) {
      int64_t j;
      double w;
      bw[k] = lerp(cx->c_tab, 4, cx->c_step, cx->c_top, v[k], &j, &w);
      double pa = fma(cx->c_tab[4 * j + 3], w, cx->c_tab[4 * j + 2]);
      pw[k] = cmax(pa * r->inv_a[k], 1e250);
    }
    return;
  }
  /* hinv_log: table guess of ln g, one Halley step on h(g) = y */
  double *g = r->t3, *lg = r->t4, *tmp = r->t5;
  for (int64_t k = 0; k < K; ++k) {
    int64_t j;
    double w;
    tmp[k] = lerp(cx->g_tab, 2, cx->g_step, cx->g_top, v[k], &j, &w);
  }
  exp_n(tmp, g, K);
  vec4_n(v_log1p, g, lg, K);
  for (int64_t k = 0; k < K; ++k) {
    double l = cmin(lg[k], TINY), gk = g[k];
    double f = h_from_log(gk, l) - y[k];
    double den = (2.0 * (1.0 + gk)) * cmin(l * l, TINY);
    double halley = clamp2(1.0 - f / den, 0.5, 2.0);
    g[k] = tmax(gk - f / (l * halley), 0.125 * gk);
  }
  vec4_n(v_log1p, g, lg, K);
  for (int64_t k = 0; k < K; ++k) {
    double l = cmin(lg[k], TINY);
    double b = cmax(rdiv(LN2, l), 1e250);
    bw[k] = b;
    pw[k] = cmax((b * g[k]) * r->inv_a[k], 1e250);
  }
}

/* price_costs: c[0..K) bandwidth per bit, c[K..2K) power per bit, times the mask */
static void price_costs(Row *r, double u, int accurate, double *c) {
  const int64_t K = r->K;
  double *v = r->v, *y = r->t1;
  for (int64_t k = 0; k < K; ++k) v[k] = r->lna[k] + u;
  if (accurate) {
    double e = exp1(cmax(u, 575.0));
    for (int64_t k = 0; k < K; ++k) y[k] = r->a[k] * e;
  }
  costs_log(r, v, y, accurate, c, c + K);
  for (int64_t k = 0; k < K; ++k) {
    c[k] = c[k] * r->mask[k];
    c[K + k] = c[K + k] * r->mask[k];
  }
}

static inline double rate1(double b, double p, double a) {
  double q = (a * p) / cmin(b, 1e-300);
  return (b * cmax(log1p1(q), 1e4)) / LN2;
}

static void rate_n(Row *r, const double *b, const double *p, const double *a, double *out) {
  const int64_t K = r->K;
  double *q = r->t5;
  for (int64_t k = 0; k < K; ++k) q[k] = (a[k] * p[k]) / cmin(b[k], 1e-300);
  vec4_n(v_log1p, q, out, K);
  for (int64_t k = 0; k < K; ++k) out[k] = (b[k] * cmax(out[k], 1e4)) / LN2;
}

static void chain_slack(const Row *r, double total, double *out) {
  for (int64_t k = 0; k < r->K; ++k) {
    double rank = cmin((r->n - 1.0) - r->pos[k], 0.0);
    out[k] = clamp2(total - r->cx->smax * rank, 0.0, r->cx->smax) * r->actf[k];
  }
}

/* _invert_weak_chain for one resource's costs c (K) */
static double invert_weak(Row *r, const double *c) {
  const Ctx *cx = r->cx;
  const int64_t K = r->K;
  double *suffix = r->t2;
  double total = rsum(c, K);
  double need = cx->t * total - 1.0;
  double cum = 0.0;
  for (int64_t k = K - 1; k >= 0; --k) {
    cum += c[k];
    suffix[k] = cx->smax * cum;
  }
  int64_t count = 0;
  for (int64_t k = 0; k < K; ++k) count += (suffix[k] >= need) && (r->actf[k] > 0);
  int64_t is = count - 1 < 0 ? 0 : count - 1;
  double after = is + 1 < K ? suffix[is + 1] : 0.0;
  double ci = cmin(c[is], TINY);
  double inside = cx->smax * ((r->n - 1.0) - (double)is) + (need - after) / ci;
  double slope = r->n / cmin(total, TINY);
  double sigma = need <= 0 ? need * slope : inside;
  return count == 0 ? cx->smax * r->n + (need - suffix[0]) * slope : sigma;
}

static double weak_usage(Row *r, const double *c, double sigma) {
  const Ctx *cx = r->cx;
  const int64_t K = r->K;
  double *sk = r->t2, *prod = r->t1;
  double inside = clampt(sigma, 0.0, cx->smax * r->n);
  chain_slack(r, inside, sk);
  double extra = (sigma - inside) / cmin(r->n, 1.0);
  for (int64_t k = 0; k < K; ++k) prod[k] = (cx->t - sk[k]) * c[k];
  return rsum(prod, K) - extra * rsum(c, K);
}

static double invert_strong(Row *r, const double *c, double level, double n_r) {
  const int64_t K = r->K;
  double *prefix = r->t2;
  double cum = 0.0;
  for (int64_t k = 0; k < K; ++k) {
    cum += c[k];
    prefix[k] = level * cum;
  }
  int64_t m = 0;
  for (int64_t k = 0; k < K; ++k) m += (prefix[k] <= 1.0) && (c[k] > 0);
  int64_t mi = m > K - 1 ? K - 1 : m;
  double before = mi == 0 ? 0.0 : prefix[mi - 1];
  double cm = cmin(c[mi], TINY);
  double tau = (double)m + (1.0 - before) / (level * cm);
  double total = cmin(prefix[K - 1], TINY);
  return (double)m >= n_r ? n_r + ((1.0 - total) * n_r) / total : tau;
}

static double strong_usage(Row *r, const double *c, double tau, double level, double n_r) {
  const int64_t K = r->K;
  double *prod = r->t1;
  double inside = clampt(tau, 0.0, n_r);
  for (int64_t k = 0; k < K; ++k) prod[k] = clamp2(inside - r->pos[k], 0.0, 1.0) * c[k];
  double use = level * rsum(prod, K);
  return use + ((level * rsum(c, K)) * (tau - inside)) / cmin(n_r, 1.0);
}

/* (1 - low sum(served c)) / max(sum(unserved c), TINY) */
static double levels(Row *r, const double *c) {
  const int64_t K = r->K;
  double *p1 = r->t1, *p2 = r->t2;
  for (int64_t k = 0; k < K; ++k) {
    p1[k] = r->served[k] * c[k];
    p2[k] = r->unserved[k] * c[k];
  }
  return (1.0 - r->low * rsum(p1, K)) / cmin(rsum(p2, K), TINY);
}

enum { F_SLACK = 0, F_TAU = 1, F_LAM = 2 };

/* The three root functions; c (2K) receives the per-bit costs. */
static double fn_eval(Row *r, int which, double u, int accurate, double *c) {
  const int64_t K = r->K;
  price_costs(r, u, accurate, c);
  if (which == F_SLACK) {
    double sig_b = invert_weak(r, c);
    return asinh(weak_usage(r, c + K, sig_b) - 1.0);
  }
  if (which == F_TAU) {
    double tau_b = invert_strong(r, c, r->low, r->n_r);
    return asinh(strong_usage(r, c + K, tau_b, r->low, r->n_r) - 1.0);
  }
  double lam_b = levels(r, c);
  double *p1 = r->t1, *p2 = r->t2;
  for (int64_t k = 0; k < K; ++k) {
    p1[k] = r->served[k] * c[K + k];
    p2[k] = r->unserved[k] * c[K + k];
  }
  double use = r->low * rsum(p1, K) + lam_b * rsum(p2, K);
  return asinh(use - 1.0);
}

/* root_search: returns u, the costs at it in c_out (2K); cw (2K) is scratch */
static double root_search(Row *r, int which, double u0, double width, int iters, double *c_out,
                          double *cw) {
  double lo = u0 - width, hi = u0 + width;
  double f_lo = fn_eval(r, which, lo, 0, cw), f_hi = fn_eval(r, which, hi, 0, cw);
  double w = width;
  for (int it = 0; it < 6; ++it) {
    int up = f_hi < 0, down = f_lo > 0;
    if (!(up || down)) break;
    w *= 4.0;
    double nw = up ? hi + w : lo - w;
    double f_new = fn_eval(r, which, nw, 0, cw);
    double lo2 = up ? hi : (down ? nw : lo);
    double flo2 = up ? f_hi : (down ? f_new : f_lo);
    double hi2 = up ? nw : (down ? lo : hi);
    double fhi2 = up ? f_new : (down ? f_lo : f_hi);
    lo = lo2, f_lo = flo2, hi = hi2, f_hi = fhi2;
  }
  double side = 0.0;
#define SECANT(out)                                                   \
  do {                                                                \
    double s_ = (lo * f_hi - hi * f_lo) / (f_hi - f_lo);              \
    int bad_ = !isfinite(s_) || (s_ <= lo) || (s_ >= hi);             \
    (out) = bad_ ? 0.5 * (lo + hi) : s_;                              \
  } while (0)
  for (int it = 0; it < iters; ++it) {
    double u;
    SECANT(u);
    double f = fn_eval(r, which, u, 0, cw);
    int to_lo = f < 0;
    if (to_lo && side < 0) f_hi = 0.5 * f_hi;
    if (!to_lo && side > 0) f_lo = 0.5 * f_lo;
    if (to_lo) {
      lo = u;
      f_lo = f;
    } else {
      hi = u;
      f_hi = f;
    }
    side = to_lo ? -1.0 : 1.0;
  }
  double u1;
  SECANT(u1);
#undef SECANT
  const double d = 1e-6;
  const int64_t K2 = 2 * r->K;
  double f1 = fn_eval(r, which, u1, 1, c_out);
  double f2 = fn_eval(r, which, u1 + d, 1, cw);
  double step = ((-f1) * d) / (f2 - f1);
  int ok = isfinite(step) && (f2 > f1) && (fabs(step) < 1e-3);
  double u3 = ok ? u1 + step : u1;
  double f3 = fn_eval(r, which, u3, 1, cw);
  if (fabs(f3) < fabs(f1)) {
    memcpy(c_out, cw, (size_t)K2 * sizeof(double));
    return u3;
  }
  return u1;
}

/* max_rate_stage: b, p (K) in sorted coordinates; returns ok, *u_out the last price */
static int max_rate_stage(Row *r, const double *targets, double *b, double *p, double *u_out,
                          double *tq, double *bw, double *pw) {
  const Ctx *cx = r->cx;
  const int64_t K = r->K;
  double *v = r->v, *y = r->t1, *tmp = r->t2;
  double a0 = cmin(r->a[0], TINY);
  double *others = r->t4; /* actf with user 0 left out; costs_log's accurate pass reuses t4 */
  for (int64_t k = 0; k < K; ++k) others[k] = k == 0 ? 0.0 : r->actf[k];
  for (int64_t k = 0; k < K; ++k) tq[k] = targets[k] * others[k];
  double x = ln1(a0);
  double lo = -BIG, hi = BIG, u = 0.0, b_rem = 0.0, p_rem = 0.0;
  for (int it = 0; it <= cx->newton_iters; ++it) {
    const int last = it == cx->newton_iters;
    double g0 = exp1(x);
    double l0 = log1p1(g0);
    double h0 = cmin(h_from_log(g0, l0), TINY);
    u = ln1(h0) - r->lna[0];
    for (int64_t k = 0; k < K; ++k) v[k] = r->lna[k] + u;
    if (last) {
      double ratio0 = h0 / a0;
      for (int64_t k = 0; k < K; ++k) y[k] = r->a[k] * ratio0;
    }
    costs_log(r, v, y, last, bw, pw);
    for (int64_t k = 0; k < K; ++k) {
      b[k] = tq[k] * bw[k];
      p[k] = tq[k] * pw[k];
    }
    b_rem = 1.0 - rsum(b, K);
    p_rem = 1.0 - rsum(p, K);
    if (last) break;
    const double coef = (g0 * l0) / h0;
    double *restrict db_t = tmp, *restrict dp_t = r->t3;
    const double *restrict bw_ = bw, *restrict pw_ = pw, *restrict a_ = r->a, *restrict b_ = b,
                           *restrict oth = others;
    int64_t k = 0;
    const __m256d one = vset(1.0), vcoef = vset(coef);
    for (; k + 4 <= K; k += 4) {
      const __m256d bwv = _mm256_loadu_pd(bw_ + k), av = _mm256_loadu_pd(a_ + k),
                    bv = _mm256_loadu_pd(b_ + k);
      const __m256d lg = vcmin(_mm256_mul_pd(_mm256_div_pd(one, bwv), vset(LN2)), TINY);
      const __m256d gamma = _mm256_div_pd(_mm256_mul_pd(_mm256_loadu_pd(pw_ + k), av), bwv);
      const __m256d g1 = _mm256_add_pd(one, gamma);
      const __m256d dgamma = _mm256_mul_pd(
          _mm256_mul_pd(vcoef, _mm256_sub_pd(g1, _mm256_div_pd(gamma, lg))),
          _mm256_loadu_pd(oth + k));
      const __m256d lg1 = _mm256_mul_pd(lg, g1);
      _mm256_storeu_pd(db_t + k, _mm256_mul_pd(_mm256_div_pd(bv, lg1), dgamma));
      _mm256_storeu_pd(
          dp_t + k,
          _mm256_mul_pd(_mm256_mul_pd(_mm256_div_pd(bv, vcmin(av, TINY)),
                                      _mm256_sub_pd(one, _mm256_div_pd(gamma, lg1))),
                        dgamma));
    }
    for (; k < K; ++k) {
      const double lg = cmin((1.0 / bw_[k]) * LN2, TINY); /* (LN2 / bw): reciprocal * LN2 */
      const double gamma = (pw_[k] * a_[k]) / bw_[k];
      const double dgamma = (coef * ((1.0 + gamma) - gamma / lg)) * oth[k];
      db_t[k] = (b_[k] / (lg * (1.0 + gamma))) * dgamma;
      dp_t[k] = ((b_[k] / cmin(a_[k], TINY)) * (1.0 - gamma / (lg * (1.0 + gamma)))) * dgamma;
    }
    double db = -rsum(db_t, K);
    double dp = rsum(dp_t, K);
    double ratio = g0 / a0;
    double psi = p_rem - b_rem * ratio;
    double dpsi = cmax((-dp) - ratio * (b_rem - db), -1e-300);
    int up = (psi > 0) || (b_rem <= 0);
    double lo2 = up ? x : lo;
    double hi2 = (up || psi == 0) ? hi : x;
    lo = lo2, hi = hi2;
    double newton = b_rem > 0 ? x - psi / dpsi : x + 4.0;
    double cand = clampt(newton, x - 4.0, x + 4.0);
    int outside = (cand < lo) || (cand > hi);
    x = (outside && (lo > -BIG) && (hi < BIG)) ? 0.5 * (lo + hi) : cand;
  }
  double b0 = cmin(b_rem, 0.0), p0 = cmin(p_rem, 0.0);
  int ok = (b_rem > 0) && (p_rem >= 0) && (rate1(b0, p0, a0) >= targets[0] * (1.0 - 1e-12));
  b[0] = b0;
  p[0] = p0;
  for (int64_t k = 0; k < K; ++k) {
    b[k] = b[k] * r->actf[k];
    p[k] = p[k] * r->actf[k];
  }
  *u_out = u;
  return ok || (r->n == 0);
}

/* _with_remainder: users 1.. at targets with costs c, user 0 the rest */
static void with_remainder(Row *r, const double *tg, const double *c, double *b, double *p) {
  const int64_t K = r->K;
  for (int j = 0; j < 2; ++j) {
    double *out = j == 0 ? b : p;
    for (int64_t k = 0; k < K; ++k) out[k] = tg[k] * c[j * K + k];
    double rest = cmin(1.0 - rsum(out + 1, K - 1), 0.0);
    out[0] = rest;
    for (int64_t k = 0; k < K; ++k) out[k] = out[k] * r->actf[k];
  }
}

/* cap_rates on one row (in place) */
static void cap_rates(Row *r, double *rt) {
  const int64_t K = r->K;
  const double cap = r->cx->cap;
  if (!(rsum(rt, K) > cap)) return;
  double *vv = r->t1, *tail = r->t2;
  for (int64_t k = 0; k < K; ++k) { /* values sorted descending (insertion sort) */
    double x = rt[k];
    int64_t j = k;
    while (j > 0 && vv[j - 1] < x) {
      vv[j] = vv[j - 1];
      --j;
    }
    vv[j] = x;
  }
  double cum = 0.0;
  for (int64_t k = K - 1; k >= 0; --k) {
    cum += vv[k];
    tail[k] = cum - vv[k];
  }
  double level = 0.0;
  for (int64_t k = 0; k < K; ++k) {
    double l = (cap - tail[k]) / (double)(k + 1);
    level = k == 0 ? l : tmax(level, l);
  }
  level = cmin(level, 0.0);
  for (int64_t k = 0; k < K; ++k) rt[k] = tmin(rt[k], level);
}

/* One row of solve(): writes b, p, slack, rate (sorted coordinates) and returns the level. */
static int solve_row(Row *r, double *b, double *p, double *slack, double *rt, double *ws) {
  const Ctx *cx = r->cx;
  const int64_t K = r->K;
  const double t = cx->t, smax = cx->smax, cap = cx->cap, n = r->n;
  double *targets = ws, *reach = ws + K, *c = ws + 2 * K, *cw = ws + 4 * K, *tq = ws + 6 * K,
         *bw = ws + 7 * K, *pw = ws + 8 * K, *tmp = ws + 9 * K, *served = ws + 10 * K,
         *unserved = ws + 11 * K, *phys = ws + 12 * K;
  double sigma_f = cmin(n * t - cap, 0.0);
  for (int64_t k = 0; k < K; ++k) tmp[k] = 1.0 + r->a[k];
  log2_n(tmp, tmp, K);
  int any_hopeless = 0;
  const double c0 = (t - smax) * LN2;
  for (int64_t k = 0; k < K; ++k) {
    int hopeless = (r->actf[k] > 0) && (tmp[k] < 1e-6 * t);
    any_hopeless |= hopeless;
    reach[k] = r->actf[k] * (hopeless ? 0.0 : 1.0);
    tmp[k] = (c0 * r->actf[k]) / cmin(r->a[k], TINY);
  }
  double floor_p = rsum(tmp, K);
  int doomed = any_hopeless || (sigma_f > (smax * n) * (1.0 + 1e-12)) || (floor_p > 1.0);
  chain_slack(r, sigma_f, slack);
  for (int64_t k = 0; k < K; ++k) targets[k] = (t - slack[k]) * r->actf[k];
  double u = 0.0;
  /* A row doomed from the start gets the max-min stage, which overwrites stage 2's b, p and
   * starts from its own price: the reference's stage 2 there is discarded, so skip it. */
  int ok = doomed ? 0 : max_rate_stage(r, targets, b, p, &u, tq, bw, pw);
  ok = ok && !doomed;
  int level = 0;
  const int need = !ok && !doomed;
  if (need) {
    r->mask = r->actf;
    double u_c = root_search(r, F_SLACK, u, 1.5, cx->search_iters, c, cw);
    double sigma = tmax(invert_weak(r, c), invert_weak(r, c + K));
    sigma = tmax(sigma, sigma_f);
    int fits = sigma <= (smax * n) * (1.0 + 1e-12);
    chain_slack(r, sigma, slack);
    for (int64_t k = 0; k < K; ++k) targets[k] = (t - slack[k]) * r->actf[k];
    with_remainder(r, targets, c, b, p);
    level = fits ? 1 : 2;
    doomed = !fits;
    u = u_c;
  }
  if (doomed) {
    for (int64_t k = 0; k < K; ++k) tmp[k] = r->lna[k] * reach[k];
    double med = rsum(tmp, K) / cmin(rsum(reach, K), 1.0);
    double u0 = need ? u : cx->ln_h3 - med;
    /* least_violating_stage */
    const double low = t - smax;
    r->mask = reach;
    r->low = low;
    r->n_r = rsum(reach, K);
    double uu = root_search(r, F_TAU, u0, 1.5, cx->search_iters, c, cw);
    double tau = tmin(invert_strong(r, c, low, r->n_r), invert_strong(r, c + K, low, r->n_r));
    tau = tmin(tau, cap / (low > TINY ? low : TINY));
    double m = clampt(floor(tau * (1.0 + 1e-12)), 0.0, r->n_r);
    for (int64_t k = 0; k < K; ++k) {
      served[k] = (r->pos[k] < m ? 1.0 : 0.0) * reach[k];
      unserved[k] = reach[k] - served[k];
    }
    double n_u = rsum(unserved, K);
    r->served = served;
    r->unserved = unserved;
    root_search(r, F_LAM, uu, 1.0, cx->search_iters, c, cw);
    double lam = tmin(tmin(levels(r, c), levels(r, c + K)), (cap - m * low) / cmin(n_u, 1.0));
    lam = clamp2(lam, 0.0, low);
    lam = n_u > 0 ? lam : 0.0;
    for (int64_t k = 0; k < K; ++k) targets[k] = low * served[k] + lam * unserved[k];
    with_remainder(r, targets, c, b, p);
    for (int64_t k = 0; k < K; ++k) slack[k] = smax * r->actf[k];
    level = 2;
  }
  /* rounding safety, the physical rates, the fronthaul trim */
  double sb = cmin(rsum(b, K), 1.0), sp = cmin(rsum(p, K), 1.0);
  for (int64_t k = 0; k < K; ++k) {
    b[k] = b[k] / sb;
    p[k] = p[k] / sp;
  }
  rate_n(r, b, p, r->a, phys);
  memcpy(rt, phys, (size_t)K * sizeof(double));
  cap_rates(r, rt);
  int trimmed = 0;
  for (int64_t k = 0; k < K; ++k) trimmed |= rt[k] < phys[k];
  if (trimmed) {
    for (int64_t k = 0; k < K; ++k) tmp[k] = cmax(rt[k] / cmin(b[k], TINY), 1000.0) * LN2;
    vec4_n(v_expm1, tmp, tmp, K);
    for (int64_t k = 0; k < K; ++k) {
      double pf = (b[k] * tmp[k]) / cmin(r->a[k], TINY);
      if (rt[k] < phys[k]) p[k] = pf;
    }
    rate_n(r, b, p, r->a, phys);
    for (int64_t k = 0; k < K; ++k) rt[k] = tmin(rt[k], phys[k]);
  }
  return level;
}

/* solve() for m rows of k users (normalised float64, original user order): b, p, slack, the
 * delivered rate and the QoS targets in the original order, and each row's level (0 QoS met,
 * 1 resource slack, 2 infeasible); aeronet_exact_solve runs it over `parts` chunks of rows. Tables, one record per entry: gamma (ln g, diff; n_g records, step
 * g_step) and costs (bw, dbw, pa, dpa; n_c records, step c_step). Returns 0, or 1 if scratch
 * could not be had. */
static int solve_rows(const Ctx *cxp, int64_t m, const double *a_in, const double *actf_in,
                      const double *n_in, double *b_out, double *p_out, double *s_out,
                      double *r_out, double *t_out, int64_t *level_out) {
  Ctx cx = *cxp;
  const int64_t k = cx.K;
  const int64_t nbuf = 6 + 4 + 6 + 13;
  double *buf = (double *)malloc((size_t)(nbuf * k + 4) * sizeof(double));
  int64_t *order = (int64_t *)malloc((size_t)(k + 1) * sizeof(int64_t));
  if (!buf || !order) {
    free(buf);
    free(order);
    return 1;
  }
  double *a = buf, *lna = a + k, *inv_a = lna + k, *actf = inv_a + k, *pos = actf + k,
         *key = pos + k, *v = key + k, *t1 = v + k, *t2 = t1 + k, *t3 = t2 + k, *t4 = t3 + k,
         *t5 = t4 + k, *b = t5 + k, *p = b + k, *sl = p + k, *rt = sl + k, *ws = rt + k;
  for (int64_t j = 0; j < k; ++j) pos[j] = (double)j;
  Row r = {&cx, k, 0.0, a, lna, inv_a, actf, pos, actf, v, t1, t2, t3, t4, t5, 0, 0, 0.0, 0.0};
  for (int64_t i = 0; i < m; ++i) {
    const double *ai = a_in + i * k, *fi = actf_in + i * k;
    /* sort_problem: stable descending on where(act, a, -1) */
    for (int64_t j = 0; j < k; ++j) {
      double kv = fi[j] > 0 ? ai[j] : -1.0;
      int64_t q = j;
      while (q > 0 && key[q - 1] < kv) {
        key[q] = key[q - 1];
        order[q] = order[q - 1];
        --q;
      }
      key[q] = kv;
      order[q] = j;
    }
    for (int64_t j = 0; j < k; ++j) {
      a[j] = ai[order[j]];
      actf[j] = fi[order[j]];
      t1[j] = cmin(a[j], 1e-300);
    }
    ln_n(t1, lna, k);
    for (int64_t j = 0; j < k; ++j) {
      lna[j] = cmin(lna[j], -1e3);
      inv_a[j] = cmax(1.0 / t1[j], 1e300);
    }
    r.n = n_in[i];
    r.mask = actf;
    level_out[i] = solve_row(&r, b, p, sl, rt, ws);
    double *bo = b_out + i * k, *po = p_out + i * k, *so = s_out + i * k, *ro = r_out + i * k,
           *to = t_out + i * k;
    for (int64_t j = 0; j < k; ++j) {
      bo[order[j]] = b[j];
      po[order[j]] = p[j];
      so[order[j]] = sl[j];
      ro[order[j]] = rt[j];
      to[order[j]] = ws[j]; /* solve_row leaves the targets at the start of its scratch */
    }
  }
  free(buf);
  free(order);
  return 0;
}

typedef struct {
  Ctx cx;
  const double *a, *actf, *n;
  double *b, *p, *s, *r, *t;
  int64_t *level;
} SolveJob;

static int solve_chunk(const void *job, int64_t i0, int64_t i1) {
  const SolveJob *j = (const SolveJob *)job;
  const int64_t o = i0 * j->cx.K;
  return solve_rows(&j->cx, i1 - i0, j->a + o, j->actf + o, j->n + i0, j->b + o, j->p + o,
                    j->s + o, j->r + o, j->t + o, j->level + i0);
}

int aeronet_exact_solve(int64_t parts, int64_t m, int64_t k, const double *a_in,
                        const double *actf_in, const double *n_in, double t, double smax,
                        double cap, double ln_h3, int newton_iters, int search_iters,
                        const double *g_tab, int64_t n_g, double g_step, const double *c_tab,
                        int64_t n_c, double c_step, double *b_out, double *p_out,
                        double *s_out, double *r_out, double *t_out, int64_t *level_out) {
  const SolveJob j = {{k, t, smax, cap, ln_h3, newton_iters, search_iters, g_tab, g_step,
                       (double)(n_g - 2), c_tab, c_step, (double)(n_c - 2)},
                      a_in, actf_in, n_in, b_out, p_out, s_out, r_out, t_out, level_out};
  /* every cell is solved on its own (its scratch is the chunk's): chunks side by side */
  return aeronet_run_rows(solve_chunk, &j, m, parts);
}

/* For the loader's check: the transcendentals as the kernel calls them. which: 0 exp, 1 ln,
 * 2 log2, 3 log1p, 4 expm1, 5 asinh. */
void aeronet_exact_probe(int which, int64_t n, const double *x, double *out) {
  if (which == 0) exp_n(x, out, n);
  else if (which == 1) ln_n(x, out, n);
  else if (which == 2) log2_n(x, out, n);
  else if (which == 3) vec4_n(v_log1p, x, out, n);
  else if (which == 4) vec4_n(v_expm1, x, out, n);
  else
    for (int64_t i = 0; i < n; ++i) out[i] = asinh(x[i]);
}
