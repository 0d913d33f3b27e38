/* Row-parallel runs of a kernel in torch's own OpenMP team.
 *
 * A kernel whose rows are independent (a row's outputs depend on its inputs alone) gives the
 * same bits over all rows at once or over contiguous chunks of them. aeronet_run_rows cuts n
 * rows into `parts` chunks and runs them in one parallel region of the OpenMP runtime torch
 * itself runs on (libgomp's GOMP_parallel and omp_get_thread_num, by address: the loader
 * finds them in the library torch loaded). Torch's team is then the one that works: its
 * threads spin between torch's own parallel regions, and a second pool of threads would
 * compete with them for the cores (measured: a Python thread pool made the LoS kernel slower
 * in the world step on 2 cores). Without the runtime's functions the rows run in one call.
 */
#include "omp_rows.h"

typedef void (*gomp_parallel_fn)(void (*)(void *), void *, unsigned, unsigned);
typedef int (*omp_int_fn)(void);

static gomp_parallel_fn gomp_parallel = 0;
static omp_int_fn omp_thread_num = 0, omp_num_threads = 0;

/* The runtime's GOMP_parallel, omp_get_thread_num and omp_get_num_threads, or NULLs (rows
 * then run in one call). */
void aeronet_set_omp(void *parallel, void *thread_num, void *num_threads) {
  gomp_parallel = (gomp_parallel_fn)parallel;
  omp_thread_num = (omp_int_fn)thread_num;
  omp_num_threads = (omp_int_fn)num_threads;
}

typedef struct {
  aeronet_rows_fn body;
  const void *ctx;
  int64_t n;
  int64_t parts;
  int rc;
} job_t;

/* chunk t of n rows in `parts`: the first n % parts chunks one row longer */
void aeronet_chunk(int64_t n, int64_t parts, int64_t t, int64_t *start, int64_t *stop) {
  const int64_t base = n / parts, extra = n % parts;
  *start = t * base + (t < extra ? t : extra);
  *stop = *start + base + (t < extra ? 1 : 0);
}

static void run_part(void *p) {
  job_t *j = (job_t *)p;
  const int64_t team = omp_num_threads();
  /* a team smaller than asked for (a nested region runs in one thread) takes every chunk */
  for (int64_t t = omp_thread_num(); t < j->parts; t += team) {
    int64_t start, stop;
    aeronet_chunk(j->n, j->parts, t, &start, &stop);
    const int rc = j->body(j->ctx, start, stop);
    if (rc) __atomic_store_n(&j->rc, rc, __ATOMIC_RELAXED);
  }
}

/* Into how many chunks aeronet_run_rows cuts n rows when asked for `parts` (chunk t is
 * aeronet_chunk's): fewer where there are fewer rows, 1 without the runtime. */
int64_t aeronet_row_parts(int64_t n, int64_t parts) {
  if (parts > n) parts = n;
  if (parts <= 1 || !gomp_parallel || !omp_thread_num || !omp_num_threads) return 1;
  return parts;
}

/* body(ctx, start, stop) over n rows in aeronet_row_parts(n, parts) chunks side by side;
 * 0, or one chunk's nonzero return. */
int aeronet_run_rows(aeronet_rows_fn body, const void *ctx, int64_t n, int64_t parts) {
  parts = aeronet_row_parts(n, parts);
  if (parts == 1) return body(ctx, 0, n);
  job_t j = {body, ctx, n, parts, 0};
  gomp_parallel(run_part, &j, (unsigned)parts, 0);
  return j.rc;
}

static int note_thread(const void *ctx, int64_t start, int64_t stop) {
  int64_t *who = (int64_t *)ctx;
  for (int64_t i = start; i < stop; ++i) who[i] = omp_thread_num ? omp_thread_num() : 0;
  return 0;
}

/* For the tests: `parts` one-row chunks; who[i] = the team thread that ran chunk i. */
void aeronet_rows_who(int64_t parts, int64_t *who) {
  aeronet_run_rows(note_thread, who, parts, parts);
}
