/* The motion rule's move in C: aeronet.core.motion.move's answers, bit for bit, for float32
 * movers in a city of rectangles (aeronet/core/motion.py; the exact segment test is
 * city_slab.c's indexed query, linked into the same library).
 *
 * One call per phase, each over every mover of the batch:
 *   1. aeronet_move_first: the velocity update, the reflection (clamp to [-L, 2L], fold), the
 *      clearance raster's skip test and the exact test of the first try, legs of a reflected
 *      path included. Movers whose first try is blocked are listed (pend).
 *   2. aeronet_move_retry: the listed movers' retries (their headings and lengths from
 *      aeronet_move_headings, cos and sin from torch, whose are MKL's), culled by the raster,
 *      the rest tested exactly; the first free try wins, else the mover stays put.
 * The elementwise steps are torch's in its order, in float (-ffp-contract=off): clamp, |u|,
 * 2L - |u|, the cell index by truncation of x * (float)(1 / cell), the path length as libm's
 * hypotf (torch's, checked on first use), + (float)margin, (wall - a) / denom, a + t * d.
 * Inputs are finite (the caller checks); non-finite ones stay with torch.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

#include "omp_rows.h"

int aeronet_slab_indexed(int64_t n, int kind, const float *at, const float *dt, float ox,
                          float oy, float inv_cell, int64_t nx, int64_t ny, int64_t sectors,
                          float z_ref, float sector_scale, int64_t cols, const float *table,
                          int64_t num_p, const float *pieces, uint8_t *out);

/* The area, the clearance raster and the segment table of one city and min_height. */
typedef struct {
  float lx, ly;           /* area [m] as float32 */
  const float *clearance; /* (cny * cnx,) lower bounds [m] */
  int64_t cnx, cny;
  float cell_inv, margin; /* (float)(1 / cell), (float)margin */
  float ox, oy, tinv;     /* the segment index: origin, 1 / cell */
  int64_t tnx, tny, cols;
  const float *table;
  int64_t num_p;
  const float *pieces;
} world_t;

/* hypot of finite floats as libm's hypotf computes it (glibc >= 2.35: the double square
 * root of the exact double sum of squares, one rounding each) and torch's hypot of strided
 * columns gives it (checked by the loader); inline, ~10x cheaper than the libm call. */
static inline float hypot_f(float x, float y) {
  const double xd = x, yd = y;
  return (float)sqrt(xd * xd + yd * yd);
}

/* For the loader's check: hypot_f over n pairs. */
void aeronet_hypot(int64_t n, const float *xy, float *out) {
  for (int64_t i = 0; i < n; ++i) out[i] = hypot_f(xy[2 * i], xy[2 * i + 1]);
}

static inline float clampf(float x, float lo, float hi) {
  x = x < lo ? lo : x; /* torch's clamp for finite x: max with lo, then min with hi */
  return x > hi ? hi : x;
}

/* _Box.fold of one coordinate in [-L, 2L]. */
static inline float foldf(float u, float l, float two_l) {
  const float au = fabsf(u);
  return au > l ? two_l - au : au;
}

/* Obstacles.clearance_at of a point inside the area. */
static inline float clearance_at(const world_t *w, float x, float y) {
  int64_t cx = (int64_t)(x * w->cell_inv), cy = (int64_t)(y * w->cell_inv);
  cx = cx < 0 ? 0 : (cx > w->cnx - 1 ? w->cnx - 1 : cx);
  cy = cy < 0 ? 0 : (cy > w->cny - 1 ? w->cny - 1 : cy);
  return w->clearance[cy * w->cnx + cx];
}

/* The segments of the path a -> end with unfolded end u (_blocked_paths): one leg, or three
 * for a reflected path (a -> b -> c -> end, b and c the wall hits). Appended component-major
 * to seg (at_x, at_y, dt_x, dt_y, each of capacity cap), owner[s] = tag. Returns the count. */
static inline int64_t path_legs(const world_t *w, float ax, float ay, float ux, float uy,
                                float ex, float ey, float *seg, int64_t cap, int64_t n,
                                int64_t *owner, int64_t tag) {
  float *atx = seg, *aty = seg + cap, *dtx = seg + 2 * cap, *dty = seg + 3 * cap;
  const int ox = ux < 0.0f || ux > w->lx, oy = uy < 0.0f || uy > w->ly;
  if (!ox && !oy) {
    atx[n] = ax, aty[n] = ay, dtx[n] = ex - ax, dty[n] = ey - ay, owner[n] = tag;
    return n + 1;
  }
  const float dx = ux - ax, dy = uy - ay;
  const float denx = dx == 0.0f ? 1.0f : dx, deny = dy == 0.0f ? 1.0f : dy;
  const float wx = ux < 0.0f ? 0.0f : w->lx, wy = uy < 0.0f ? 0.0f : w->ly;
  const float tx = ox ? (wx - ax) / denx : 1.0f, ty = oy ? (wy - ay) / deny : 1.0f;
  const float t1 = tx < ty ? tx : ty, t2 = tx > ty ? tx : ty;
  const float two_lx = 2.0f * w->lx, two_ly = 2.0f * w->ly;
  const float bx = foldf(ax + t1 * dx, w->lx, two_lx), by = foldf(ay + t1 * dy, w->ly, two_ly);
  const float cx = foldf(ax + t2 * dx, w->lx, two_lx), cy = foldf(ay + t2 * dy, w->ly, two_ly);
  const float px[4] = {ax, bx, cx, ex}, py[4] = {ay, by, cy, ey};
  for (int l = 0; l < 3; ++l, ++n) {
    atx[n] = px[l], aty[n] = py[l], dtx[n] = px[l + 1] - px[l], dty[n] = py[l + 1] - py[l];
    owner[n] = tag;
  }
  return n;
}

/* The exact test of nseg segments; hit[owner] |= the segment's answer. 0, or 1 where the
 * slab query refuses (a non-finite coordinate). */
static int test_segments(const world_t *w, int64_t nseg, float *seg, int64_t cap,
                         const int64_t *owner, uint8_t *hit) {
  if (nseg == 0) return 0;
  uint8_t *out = malloc((size_t)nseg);
  if (!out) return 2;
  /* the slab query reads (2, nseg) rows: pack at_x, at_y then dt_x, dt_y contiguously */
  float *at = seg, *dt = seg + 2 * cap;
  if (nseg != cap) {
    /* forward copies: no write reaches a value not yet read */
    for (int64_t i = 0; i < nseg; ++i) at[nseg + i] = seg[cap + i];
    for (int64_t i = 0; i < nseg; ++i) dt[nseg + i] = seg[3 * cap + i];
  }
  const int rc = aeronet_slab_indexed(nseg, 1, at, dt, w->ox, w->oy, w->tinv, w->tnx, w->tny, 1,
                                      0.0f, 0.0f, w->cols, w->table, w->num_p, w->pieces, out);
  if (rc == 0)
    for (int64_t i = 0; i < nseg; ++i) hit[owner[i]] |= out[i];
  free(out);
  return rc;
}

/* Phase 1 for movers i0..i1-1 of a, s: (n, 2) positions and (masked) displacements; active:
 * (n,) or NULL. Writes their new (pend movers: their position) and blocked (= 0), and pend
 * (n_pend,) the flat indices of those whose first try is blocked, in order. Returns 0, else
 * nonzero (the caller runs torch's move). */
static int move_first(const world_t *w, int64_t i0, int64_t i1, const float *a, const float *s,
                      const uint8_t *active, float *new_xy, uint8_t *blocked, int64_t *pend,
                      int64_t *n_pend) {
  const float lx = w->lx, ly = w->ly, two_lx = 2.0f * lx, two_ly = 2.0f * ly;
  const int64_t n = i1 - i0;
  int64_t *near = malloc(sizeof(int64_t) * (size_t)(n > 0 ? n : 1));
  if (!near) return 2;
  int64_t nn = 0;
  for (int64_t i = i0; i < i1; ++i) {
    const float ax = a[2 * i], ay = a[2 * i + 1];
    if (!(isfinite(ax) && isfinite(ay) && isfinite(s[2 * i]) && isfinite(s[2 * i + 1]))) {
      free(near);
      return 3; /* torch's rule, its NaN rules */
    }
    const float ux = clampf(ax + s[2 * i], -lx, two_lx), uy = clampf(ay + s[2 * i + 1], -ly, two_ly);
    new_xy[2 * i] = foldf(ux, lx, two_lx);
    new_xy[2 * i + 1] = foldf(uy, ly, two_ly);
    blocked[i] = 0;
    const float reach = hypot_f(ux - ax, uy - ay) + w->margin;
    if (clearance_at(w, ax, ay) <= reach && (!active || active[i])) near[nn++] = i;
  }
  *n_pend = 0;
  int rc = 0;
  if (nn) {
    const int64_t cap = 3 * nn;
    float *seg = malloc(sizeof(float) * 4 * (size_t)cap);
    int64_t *owner = malloc(sizeof(int64_t) * (size_t)cap);
    uint8_t *hit = calloc((size_t)nn, 1);
    if (!seg || !owner || !hit) rc = 2;
    if (!rc) {
      int64_t ns = 0;
      for (int64_t j = 0; j < nn; ++j) {
        const int64_t i = near[j];
        const float ax = a[2 * i], ay = a[2 * i + 1];
        const float ux = clampf(ax + s[2 * i], -lx, two_lx), uy = clampf(ay + s[2 * i + 1], -ly, two_ly);
        ns = path_legs(w, ax, ay, ux, uy, new_xy[2 * i], new_xy[2 * i + 1], seg, cap, ns, owner, j);
      }
      rc = test_segments(w, ns, seg, cap, owner, hit);
    }
    if (!rc) {
      for (int64_t j = 0; j < nn; ++j) {
        if (!hit[j]) continue;
        const int64_t i = near[j];
        new_xy[2 * i] = a[2 * i], new_xy[2 * i + 1] = a[2 * i + 1];
        blocked[i] = 1;
        pend[(*n_pend)++] = i;
      }
    }
    free(seg), free(owner), free(hit);
  }
  free(near);
  return rc;
}

/* Between the phases: the retry headings and lengths of the pend (m,) movers, as
 * motion.move's retry_steps computes them: theta (m, tries) = (float)(2 pi) * frac(draw +
 * r * (float)phi) with r = 0, 1, ... as float; length (m, tries) = hypot(s) * factor[r]
 * (factor: torch's shrink ** (r + 1)). draw: the movers' uniforms at u[e * su0 + j * su1]
 * for flat mover i = e * movers + j (a strided view of the caller's draw). torch then takes
 * cos and sin of theta. */
typedef struct {
  const world_t *w;
  const float *a, *s;
  const uint8_t *active;
  float *new_xy;
  uint8_t *blocked;
  int64_t *pend, *counts; /* counts[start]: the pend movers of the chunk from start */
} first_job;

static int first_chunk(const void *job, int64_t i0, int64_t i1) {
  const first_job *j = (const first_job *)job;
  return move_first(j->w, i0, i1, j->a, j->s, j->active, j->new_xy, j->blocked, j->pend + i0,
                    j->counts + i0);
}

/* Phase 1 over all n movers, in `parts` chunks side by side (a mover's answer is its own: the
 * batched segment test answers each segment alone); pend is then the chunks' lists in order,
 * the same as one call's. */
int aeronet_move_first(int64_t parts, const world_t *w, int64_t n, const float *a,
                       const float *s, const uint8_t *active, float *new_xy, uint8_t *blocked,
                       int64_t *pend, int64_t *n_pend) {
  parts = aeronet_row_parts(n, parts);
  if (parts == 1) return move_first(w, 0, n, a, s, active, new_xy, blocked, pend, n_pend);
  int64_t *counts = malloc(sizeof(int64_t) * (size_t)n);
  if (!counts) return 2;
  const first_job j = {w, a, s, active, new_xy, blocked, pend, counts};
  const int rc = aeronet_run_rows(first_chunk, &j, n, parts);
  int64_t total = 0;
  for (int64_t t = 0; !rc && t < parts; ++t) { /* forward moves: each list lies at or after its place */
    int64_t start, stop;
    aeronet_chunk(n, parts, t, &start, &stop);
    for (int64_t q = 0; q < counts[start]; ++q) pend[total + q] = pend[start + q];
    total += counts[start];
  }
  *n_pend = total;
  free(counts);
  return rc;
}

void aeronet_move_headings(int64_t m, int64_t tries, const int64_t *pend, const float *s,
                           const float *u, int64_t movers, int64_t su0, int64_t su1,
                           float phi, float two_pi, const float *factor, float *theta,
                           float *length) {
  for (int64_t j = 0; j < m; ++j) {
    const int64_t i = pend[j];
    const float draw = u[(i / movers) * su0 + (i % movers) * su1];
    const float len = hypot_f(s[2 * i], s[2 * i + 1]);
    for (int64_t r = 0; r < tries; ++r) {
      const float x = draw + (float)r * phi;
      theta[j * tries + r] = two_pi * (x - truncf(x));
      length[j * tries + r] = len * factor[r];
    }
  }
}

/* Phase 2. pend (m,) movers with their retry steps: length * cos, length * sin (m, tries)
 * (steps = NULL), or steps (m, tries, 2) given. Updates new and blocked of those movers: the
 * first free try's end, else they stay (blocked = 1). */
static int move_retry(const world_t *w, int64_t m, int64_t tries, const int64_t *pend,
                      const float *steps, const float *length, const float *cs,
                      const float *sn, const float *a, float *new_xy, uint8_t *blocked) {
  if (m == 0 || tries == 0) return 0;
  const float lx = w->lx, ly = w->ly, two_lx = 2.0f * lx, two_ly = 2.0f * ly;
  const int64_t total = m * tries, cap = 3 * total;
  float *ends = malloc(sizeof(float) * 2 * (size_t)total);
  uint8_t *fail = calloc((size_t)total, 1);
  float *seg = malloc(sizeof(float) * 4 * (size_t)cap);
  int64_t *owner = malloc(sizeof(int64_t) * (size_t)cap);
  int rc = (!ends || !fail || !seg || !owner) ? 2 : 0;
  if (!rc) {
    int64_t ns = 0;
    for (int64_t j = 0; j < m; ++j) {
      const int64_t i = pend[j];
      const float ax = a[2 * i], ay = a[2 * i + 1];
      const float cl = clearance_at(w, ax, ay);
      for (int64_t r = 0; r < tries; ++r) {
        const int64_t t = j * tries + r;
        const float sx = steps ? steps[2 * t] : length[t] * cs[t];
        const float sy = steps ? steps[2 * t + 1] : length[t] * sn[t];
        const float ux = clampf(ax + sx, -lx, two_lx), uy = clampf(ay + sy, -ly, two_ly);
        const float ex = foldf(ux, lx, two_lx), ey = foldf(uy, ly, two_ly);
        ends[2 * t] = ex, ends[2 * t + 1] = ey;
        if (cl <= hypot_f(ux - ax, uy - ay) + w->margin) /* not proven free: the exact test */
          ns = path_legs(w, ax, ay, ux, uy, ex, ey, seg, cap, ns, owner, t);
      }
    }
    rc = test_segments(w, ns, seg, cap, owner, fail);
  }
  if (!rc) {
    for (int64_t j = 0; j < m; ++j) {
      const int64_t i = pend[j];
      for (int64_t r = 0; r < tries; ++r) {
        const int64_t t = j * tries + r;
        if (fail[t]) continue;
        new_xy[2 * i] = ends[2 * t], new_xy[2 * i + 1] = ends[2 * t + 1];
        blocked[i] = 0;
        break;
      }
    }
  }
  free(ends), free(fail), free(seg), free(owner);
  return rc;
}

typedef struct {
  const world_t *w;
  int64_t tries;
  const int64_t *pend;
  const float *steps, *length, *cs, *sn, *a;
  float *new_xy;
  uint8_t *blocked;
} retry_job;

static int retry_chunk(const void *job, int64_t j0, int64_t j1) {
  const retry_job *j = (const retry_job *)job;
  const int64_t o = j0 * j->tries;
  return move_retry(j->w, j1 - j0, j->tries, j->pend + j0, j->steps ? j->steps + 2 * o : 0,
                    j->length ? j->length + o : 0, j->cs ? j->cs + o : 0, j->sn ? j->sn + o : 0,
                    j->a, j->new_xy, j->blocked);
}

/* Phase 2 over the m pend movers in `parts` chunks side by side (each writes its own movers'
 * new and blocked). */
int aeronet_move_retry(int64_t parts, const world_t *w, int64_t m, int64_t tries,
                       const int64_t *pend, const float *steps, const float *length,
                       const float *cs, const float *sn, const float *a, float *new_xy,
                       uint8_t *blocked) {
  const retry_job j = {w, tries, pend, steps, length, cs, sn, a, new_xy, blocked};
  return aeronet_run_rows(retry_chunk, &j, m, parts);
}
