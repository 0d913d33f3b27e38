/* What the kernels replay of torch's CPU kernels, shared by alg1_tail and exact:
 * - torch.sum of a contiguous double row, addition for addition (SumKernel.cpp: cascade_sum
 *   on a contiguous double row, 4-lane vectors: vectorized_inner_sum, row_sum,
 *   multi_row_sum), and its loader-check entry;
 * - a 4-lane vector kernel (torch's own Sleef function, by address) applied to every entry,
 *   the last block padded, as torch applies these (an entry's value does not depend on where
 *   it sits).
 * Their loaders check both against torch.
 */
#include <immintrin.h>
#include <stdint.h>
#include <string.h>

#include "torch_replay.h"

static int64_t ceil_log2(int64_t x) {
  int64_t r = 0;
  while (((int64_t)1 << r) < x) ++r;
  return r;
}

/* Rows of 4 <= n < 256 entries (size_ilp < 16 <= level_step): the cascade's level loop never
 * runs and its upper levels stay +0.0. The partials start at +0.0, so none is ever -0.0, and
 * adding those +0.0 levels changes nothing: the same additions as the general path below,
 * lane by lane in vector registers. */
static double small_row_sum(const double *x, int64_t n) {
  const int64_t vec_size = n / 4, size_ilp = vec_size / 4;
  __m256d acc0 = _mm256_setzero_pd(), acc1 = acc0, acc2 = acc0, acc3 = acc0;
  for (int64_t i = 0; i < size_ilp; ++i) {
    const double *b = x + i * 16;
    acc0 = _mm256_add_pd(acc0, _mm256_loadu_pd(b));
    acc1 = _mm256_add_pd(acc1, _mm256_loadu_pd(b + 4));
    acc2 = _mm256_add_pd(acc2, _mm256_loadu_pd(b + 8));
    acc3 = _mm256_add_pd(acc3, _mm256_loadu_pd(b + 12));
  }
  for (int64_t v = size_ilp * 4; v < vec_size; ++v)
    acc0 = _mm256_add_pd(acc0, _mm256_loadu_pd(x + v * 4));
  acc0 = _mm256_add_pd(acc0, acc1);
  acc0 = _mm256_add_pd(acc0, acc2);
  acc0 = _mm256_add_pd(acc0, acc3);
  double part[4], final_acc = 0.0;
  _mm256_storeu_pd(part, acc0);
  for (int64_t k = vec_size * 4; k < n; ++k) final_acc += x[k];
  for (int l = 0; l < 4; ++l) final_acc += part[l];
  return final_acc;
}

/* torch.sum of a contiguous double row of n entries (n >= 0). */
double aeronet_torch_row_sum(const double *x, int64_t n) {
  if (n >= 4 && n < 256) return small_row_sum(x, n);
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


/* For the loaders' checks: aeronet_torch_row_sum of each of m rows of n entries. */
void aeronet_row_sums(int64_t m, int64_t n, const double *x, double *out) {
  for (int64_t r = 0; r < m; ++r) out[r] = aeronet_torch_row_sum(x + r * n, n);
}

/* out[i] = f(x[i]) through the 4-lane kernel f for every entry, the last block padded. */
void aeronet_vec4_apply(aeronet_vec4_fn f, const double *x, double *out, int64_t n) {
  int64_t i = 0;
  for (; i + 4 <= n; i += 4) _mm256_storeu_pd(out + i, f(_mm256_loadu_pd(x + i)));
  if (i < n) {
    double in[4] = {0.0, 0.0, 0.0, 0.0}, res[4];
    for (int64_t j = i; j < n; ++j) in[j - i] = x[j];
    _mm256_storeu_pd(res, f(_mm256_loadu_pd(in)));
    for (int64_t j = i; j < n; ++j) out[j] = res[j - i];
  }
}
