/* torch_replay.c: torch's row sum, its check entry, and a 4-lane kernel applied to every
 * entry, the last block padded. */
#ifndef AERONET_TORCH_REPLAY_H
#define AERONET_TORCH_REPLAY_H
#include <immintrin.h>
#include <stdint.h>

typedef __m256d (*aeronet_vec4_fn)(__m256d);
double aeronet_torch_row_sum(const double *x, int64_t n);
void aeronet_row_sums(int64_t m, int64_t n, const double *x, double *out);
void aeronet_vec4_apply(aeronet_vec4_fn f, const double *x, double *out, int64_t n);

#endif
