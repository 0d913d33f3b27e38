/* omp_rows.c: a kernel's independent rows in chunks side by side in torch's OpenMP team. */
#ifndef AERONET_OMP_ROWS_H
#define AERONET_OMP_ROWS_H
#include <stdint.h>

typedef int (*aeronet_rows_fn)(const void *ctx, int64_t start, int64_t stop);
/* body(ctx, start, stop) over n rows in aeronet_row_parts(n, parts) chunks side by side. */
int aeronet_run_rows(aeronet_rows_fn body, const void *ctx, int64_t n, int64_t parts);
/* how many chunks aeronet_run_rows uses; chunk t's rows (aeronet_chunk) */
int64_t aeronet_row_parts(int64_t n, int64_t parts);
void aeronet_chunk(int64_t n, int64_t parts, int64_t t, int64_t *start, int64_t *stop);

#endif
