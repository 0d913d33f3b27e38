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
#include <string.h>

typedef __m256d (*vec4_fn)(__m256d);
static vec4_fn exp2_v4 = 0;

void aeronet_set_exp2(void *fn) { exp2_v4 = (vec4_fn)fn; }

/* out[i] = 2^x[i], through the vector kernel for every entry (the last block padded). */
static void exp2_n(const double *x, double *out, int64_t n) {
  int64_t i = 0;
  for (; i + 4 <= n; i += 4) _mm256_storeu_pd(out + i, exp2_v4(_mm256_loadu_pd(x + i)));
  if (i < n) {
    double in[4] = {0.0, 0.0, 0.0, 0.0}, res[4];
    for (int64_t j = i; j < n; ++j) in[j - i] = x[j];
    _mm256_storeu_pd(res, exp2_v4(_mm256_loadu_pd(in)));
    for (int64_t j = i; j < n; ++j) out[j] = res[j - i];
  }
}

static int64_t ceil_log2(int64_t x) {
  int64_t r = 0;
  while (((int64_t)1 << r) < x) ++r;
  return r;
}

/* torch.sum of a contiguous double row of n entries (n >= 1), as torch's CPU kernel adds. */
static double torch_row_sum(const double *x, int64_t n) {
  if (n < 4) { /* scalar_inner_sum / scalar_outer_sum: row_sum with 4 scalar partials */
    double p0 = 0.0;
    for (int64_t i = 0; i < n; ++i) p0 += x[i];
    p0 += 0.0; p0 += 0.0; p0 += 0.0;
    return 0.0 + p0;
  }
  const int64_t vec_size = n / 4, size_ilp = vec_size / 4;
  int64_t level_power = ceil_log2(size_ilp) / 4;
  if (level_power < 4) level_power = 4;
  const int64_t level_step = (int64_t)1 << level_power, level_mask = level_step - 1;
  double acc[4][4][4];  /* [level][row of the ilp][lane] */
  memset(acc, 0, sizeof(acc));
  int64_t i = 0;
  for (; i + level_step <= size_ilp;) {
    for (int64_t j = 0; j < level_step; ++j, ++i)
      for (int k = 0; k < 4; ++k)
        for (int l = 0; l < 4; ++l) acc[0][k][l] += x[(i * 4 + k) * 4 + l];
    for (int j = 1; j < 4; ++j) {
      for (int k = 0; k < 4; ++k)
        for (int l = 0; l < 4; ++l) {
          acc[j][k][l] += acc[j - 1][k][l];
          acc[j - 1][k][l] = 0.0;
        }
      if ((i & (level_mask << (j * level_power))) != 0) break;
    }
  }
  for (; i < size_ilp; ++i)
    for (int k = 0; k < 4; ++k)
      for (int l = 0; l < 4; ++l) acc[0][k][l] += x[(i * 4 + k) * 4 + l];
  for (int j = 1; j < 4; ++j)
    for (int k = 0; k < 4; ++k)
      for (int l = 0; l < 4; ++l) acc[0][k][l] += acc[j][k][l];
  double *part = acc[0][0];
  for (int64_t v = size_ilp * 4; v < vec_size; ++v)
    for (int l = 0; l < 4; ++l) part[l] += x[v * 4 + l];
  for (int k = 1; k < 4; ++k)
    for (int l = 0; l < 4; ++l) part[l] += acc[0][k][l];
  double final_acc = 0.0;
  for (int64_t k = vec_size * 4; k < n; ++k) final_acc += x[k];
  for (int l = 0; l < 4; ++l) final_acc += part[l];
  return 0.0 + final_acc;
}

/* For the loader's check: torch_row_sum of each of m rows of n entries. */
void aeronet_row_sums(int64_t m, int64_t n, const double *x, double *out) {
  for (int64_t r = 0; r < m; ++r) out[r] = torch_row_sum(x + r * n, n);
}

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
int aeronet_transfer_tail(int64_t m, int64_t k, double *b_all, const double *rl_all,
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
