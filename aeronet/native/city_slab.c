/* The city's indexed slab query in C: CityGeometry._blocked_indexed_cm's answers, bit for bit,
 * for piece sets of rectangles (aeronet/city/geometry.py, los_index.py, segment_index.py).
 *
 * A link (with_top: from its lower end w along d = q - w, blocked below a roof) or a segment
 * (2-D, from a along d) is blocked iff one rectangle's slab margin is >= 0. The torch query
 * computes that margin for the candidates its index gathers and for every piece where the
 * index cannot answer; the candidates it leaves out provably miss (boxes inflated by
 * millimetres, thresholds by 1e-4). This loop walks the same tables per link: candidate j is
 * tested while the link's threshold value (kappa for links, the length for segments) is not
 * below the entry's threshold j, and a link the table cannot answer tests every piece. A
 * margin is the torch query's arithmetic in its order, in float: the reciprocal step clamped
 * to +-1e20, c = -(a * inv), the slab bounds fmaf(box, inv, c) (torch's addcmul is one fused
 * multiply-add on AVX2: checked by the loader), min / max and clamps (no NaN can arise from
 * finite coordinates; queries with others are left to torch).
 * Rounding of a link's cell, sector or threshold value only adds candidates, as in torch.
 */
#include <immintrin.h>
#include <math.h>
#include <stdint.h>

#include "omp_rows.h"

/* min / max without a NaN case: with finite ends and steps no margin is NaN (the reciprocal
 * is clamped finite, a padded roof gives -inf, never inf - inf), so these are torch.minimum /
 * maximum there; links with a non-finite coordinate take the full query's slow path below. The
 * sign of a zero may differ from torch's, which no comparison with 0 can see. */
static inline float f_min(float a, float b) { return a < b ? a : b; }
static inline float f_max(float a, float b) { return a > b ? a : b; }

/* The slab margin >= 0 of one rectangle; r: cx, cy, [cz,] ix, iy, [iz] (finite). */
static inline int slab_hit(const float *r, int with_top, float x_lo, float x_hi, float y_lo,
                           float y_hi, float h) {
  const int k = with_top ? 3 : 2;
  const float cx = r[0], cy = r[1], ix = r[k], iy = r[k + 1];
  float b0 = fmaf(x_lo, ix, cx);
  float b1 = fmaf(x_hi, ix, cx);
  float b2 = f_min(b0, b1);
  b0 = f_max(b0, b1);
  b1 = fmaf(y_lo, iy, cy);
  float b3 = fmaf(y_hi, iy, cy);
  const float b4 = f_min(b1, b3);
  b1 = f_max(b1, b3);
  b2 = f_max(f_max(b2, b4), 0.0f); /* clamp(min=0) */
  b0 = f_min(b0, b1);
  if (with_top) {
    b3 = fmaf(h, r[5], r[2]);
    b0 = f_min(b0, b3);
  }
  const float m = f_min(b0, 1.0f) - b2; /* clamp(max=1) */
  return m >= 0.0f;
}

/* For the loader's check: fmaf(b, c, a) over n entries (torch.addcmul(a, b, c)). */
void aeronet_fma(int64_t n, const float *a, const float *b, const float *c, float *out) {
  for (int64_t i = 0; i < n; ++i) out[i] = fmaf(b[i], c[i], a[i]);
}

/* Candidates of one table entry: 1 if one of them blocks; *answered = 0 when the link's
 * threshold value reaches past the entry's last candidate (the table cannot answer it).
 * table: (entries, cols + 1, 8) floats, entry-major (a link's candidates share cache lines):
 * [threshold j, x_lo, x_hi, y_lo, y_hi, h, -, -] for candidate j, row cols the last threshold. */
static inline int test_entry(const float *r, int with_top, float value, int64_t entry,
                             int64_t cols, const float *table, int *answered) {
  const float *e = table + entry * (cols + 1) * 8;
  int64_t j = 0;
  for (; j < cols; ++j, e += 8) {
    if (value < e[0]) break; /* later candidates provably miss */
    if (slab_hit(r, with_top, e[1], e[2], e[3], e[4], e[5])) {
      *answered = 1;
      return 1;
    }
  }
  *answered = value < e[0];
  return 0;
}

/* atan2(y, x) within 2e-5 rad (Abramowitz & Stegun 4.4.49 on the octant), 0 at the origin;
 * branch-free so that a block of links vectorizes. */
static inline float atan2_approx(float y, float x) {
  const float ax = fabsf(x), ay = fabsf(y);
  const float hi = ax > ay ? ax : ay, lo = ax > ay ? ay : ax;
  const float t = hi > 0.0f ? lo / hi : 0.0f, t2 = t * t;
  float a = t * (0.9998660f + t2 * (-0.3302995f + t2 * (0.1801410f + t2 * (-0.0851330f + t2 * 0.0208351f))));
  a = ay > ax ? 1.57079632679f - a : a;
  a = x < 0.0f ? 3.14159265359f - a : a;
  return y < 0.0f ? -a : a;
}

enum { BLOCK = 256 };

/* One block of m <= BLOCK links: at[c] + b, dt[c] + b are link b's component c (rows of the
 * caller's arrays, or the block's own); answers to out[0 .. m). 0, or 1 for a non-finite
 * coordinate (the caller answers the whole query with torch). */
static int slab_block(int64_t m, int kind, const float *const *at, const float *const *dt,
                      float ox, float oy, float inv_cell, int64_t nx, int64_t ny,
                      int64_t sectors, float z_ref, float sector_scale, int64_t cols,
                      const float *table, int64_t num_p, const float *pieces, uint8_t *out) {
  const int with_top = kind == 0;
  const int k = with_top ? 3 : 2;
  const float big = (float)1e20;
  const float pi = 3.14159265359f;
  const float edge = 3e-5f * sector_scale; /* 3e-5 rad in sector units */
  const float fnx = (float)nx, fny = (float)ny, fsec = (float)(sectors - 1);
  float rr[6][BLOCK], value[BLOCK], pos[BLOCK], sfl[BLOCK];
  int32_t cellv[BLOCK], inb[BLOCK]; /* inb: bit 0 in the table's grid, bit 1 finite */
  {
    const int64_t i0 = 0;
    /* pass 1, branch-free over the block (vectorized): rows, cells, threshold values, the
     * sector position. Rounding here only adds candidates, as in torch. */
    for (int c = 0; c < k; ++c) {
      const float *ac = at[c], *dc = dt[c];
      float *cc = rr[c], *ic = rr[k + c];
      for (int64_t b = 0; b < m; ++b) { /* torch: reciprocal, clamp_(-1e20, 1e20); -(a*inv) */
        float inv = 1.0f / dc[b];
        inv = inv < -big ? -big : inv;
        inv = inv > big ? big : inv;
        ic[b] = inv;
        cc[b] = -(ac[b] * inv);
      }
    }
    {
      const float *a0 = at[0], *a1 = at[1], *d0 = dt[0], *d1 = dt[1];
      const float *a2 = with_top ? at[2] : a0, *d2 = with_top ? dt[2] : d0;
      int64_t b = 0;
      const __m256 vox = _mm256_set1_ps(ox), voy = _mm256_set1_ps(oy);
      const __m256 vinv = _mm256_set1_ps(inv_cell), vzero = _mm256_setzero_ps();
      const __m256 vnx = _mm256_set1_ps(fnx), vny = _mm256_set1_ps(fny);
      const __m256 vinfl = _mm256_set1_ps(1.0001f), vadd = _mm256_set1_ps(1e-6f);
      const __m256 vzref = _mm256_set1_ps(z_ref), vpi = _mm256_set1_ps(pi);
      const __m256 vhalfpi = _mm256_set1_ps(1.57079632679f), vscale = _mm256_set1_ps(sector_scale);
      const __m256 vsec = _mm256_set1_ps(fsec), vsign = _mm256_set1_ps(-0.0f);
      for (; b + 8 <= m; b += 8) {
        const __m256 x0 = _mm256_loadu_ps(a0 + b), x1 = _mm256_loadu_ps(a1 + b);
        const __m256 e0 = _mm256_loadu_ps(d0 + b), e1 = _mm256_loadu_ps(d1 + b);
        const __m256 gx = _mm256_floor_ps(_mm256_mul_ps(_mm256_sub_ps(x0, vox), vinv));
        const __m256 gy = _mm256_floor_ps(_mm256_mul_ps(_mm256_sub_ps(x1, voy), vinv));
        __m256 in = _mm256_and_ps(_mm256_cmp_ps(gx, vzero, _CMP_GE_OQ), _mm256_cmp_ps(gx, vnx, _CMP_LT_OQ));
        in = _mm256_and_ps(in, _mm256_and_ps(_mm256_cmp_ps(gy, vzero, _CMP_GE_OQ), _mm256_cmp_ps(gy, vny, _CMP_LT_OQ)));
        const __m256 cell = _mm256_and_ps(_mm256_add_ps(_mm256_mul_ps(gy, vnx), gx), in);
        _mm256_storeu_si256((__m256i *)(cellv + b), _mm256_cvttps_epi32(cell));
        const __m256 reach = _mm256_sqrt_ps(_mm256_add_ps(_mm256_mul_ps(e0, e0), _mm256_mul_ps(e1, e1)));
        if (with_top) {
          in = _mm256_and_ps(in, _mm256_cmp_ps(_mm256_loadu_ps(a2 + b), vzref, _CMP_GE_OQ));
          const __m256 val = _mm256_div_ps(reach, _mm256_loadu_ps(d2 + b));
          _mm256_storeu_ps(value + b, _mm256_add_ps(_mm256_mul_ps(val, vinfl), vadd));
          /* atan2_approx, lane-wise */
          const __m256 ax = _mm256_andnot_ps(vsign, e0), ay = _mm256_andnot_ps(vsign, e1);
          const __m256 hi = _mm256_max_ps(ax, ay), lo = _mm256_min_ps(ax, ay);
          const __m256 hi_pos = _mm256_cmp_ps(hi, vzero, _CMP_GT_OQ);
          const __m256 t = _mm256_and_ps(_mm256_div_ps(lo, hi), hi_pos), t2 = _mm256_mul_ps(t, t);
          __m256 poly = _mm256_set1_ps(0.0208351f);
          poly = _mm256_add_ps(_mm256_mul_ps(poly, t2), _mm256_set1_ps(-0.0851330f));
          poly = _mm256_add_ps(_mm256_mul_ps(poly, t2), _mm256_set1_ps(0.1801410f));
          poly = _mm256_add_ps(_mm256_mul_ps(poly, t2), _mm256_set1_ps(-0.3302995f));
          poly = _mm256_add_ps(_mm256_mul_ps(poly, t2), _mm256_set1_ps(0.9998660f));
          __m256 ang = _mm256_mul_ps(t, poly);
          ang = _mm256_blendv_ps(ang, _mm256_sub_ps(vhalfpi, ang), _mm256_cmp_ps(ay, ax, _CMP_GT_OQ));
          ang = _mm256_blendv_ps(ang, _mm256_sub_ps(vpi, ang), _mm256_cmp_ps(e0, vzero, _CMP_LT_OQ));
          ang = _mm256_blendv_ps(ang, _mm256_xor_ps(ang, vsign), _mm256_cmp_ps(e1, vzero, _CMP_LT_OQ));
          const __m256 p = _mm256_mul_ps(_mm256_add_ps(ang, vpi), vscale);
          __m256 sf = _mm256_floor_ps(p);
          sf = _mm256_blendv_ps(sf, vzero, _mm256_cmp_ps(sf, vzero, _CMP_LT_OQ));
          sf = _mm256_blendv_ps(sf, vsec, _mm256_cmp_ps(sf, vsec, _CMP_GT_OQ));
          _mm256_storeu_ps(pos + b, p);
          _mm256_storeu_ps(sfl + b, sf);
        } else {
          _mm256_storeu_ps(value + b, _mm256_add_ps(_mm256_mul_ps(reach, vinfl), vadd));
        }
        const __m256 vinf = _mm256_set1_ps(__builtin_inff());
        __m256 fin = _mm256_and_ps(_mm256_cmp_ps(_mm256_andnot_ps(vsign, x0), vinf, _CMP_LT_OQ),
                                   _mm256_cmp_ps(_mm256_andnot_ps(vsign, x1), vinf, _CMP_LT_OQ));
        fin = _mm256_and_ps(fin, _mm256_cmp_ps(_mm256_andnot_ps(vsign, e0), vinf, _CMP_LT_OQ));
        fin = _mm256_and_ps(fin, _mm256_cmp_ps(_mm256_andnot_ps(vsign, e1), vinf, _CMP_LT_OQ));
        if (with_top) {
          const __m256 x2 = _mm256_loadu_ps(a2 + b), e2 = _mm256_loadu_ps(d2 + b);
          fin = _mm256_and_ps(fin, _mm256_cmp_ps(_mm256_andnot_ps(vsign, x2), vinf, _CMP_LT_OQ));
          fin = _mm256_and_ps(fin, _mm256_cmp_ps(_mm256_andnot_ps(vsign, e2), vinf, _CMP_LT_OQ));
        }
        const int bits = _mm256_movemask_ps(in), fbits = _mm256_movemask_ps(fin);
        for (int l = 0; l < 8; ++l) inb[b + l] = ((bits >> l) & 1) | (((fbits >> l) & 1) << 1);
      }
      for (; b < m; ++b) { /* the block's last links, one by one (the same steps) */
        const float gx = floorf((a0[b] - ox) * inv_cell), gy = floorf((a1[b] - oy) * inv_cell);
        int in = gx >= 0.0f && gx < fnx && gy >= 0.0f && gy < fny;
        cellv[b] = in ? (int32_t)(gy * fnx + gx) : 0;
        const float reach = sqrtf(d0[b] * d0[b] + d1[b] * d1[b]);
        if (with_top) {
          in = in && a2[b] >= z_ref;
          value[b] = reach / d2[b] * 1.0001f + 1e-6f;
          const float p = (atan2_approx(d1[b], d0[b]) + pi) * sector_scale;
          float sf = floorf(p);
          sf = sf < 0.0f ? 0.0f : sf;
          sf = sf > fsec ? fsec : sf;
          pos[b] = p;
          sfl[b] = sf;
        } else {
          value[b] = reach * 1.0001f + 1e-6f;
        }
        int fin = isfinite(a0[b]) && isfinite(a1[b]) && isfinite(d0[b]) && isfinite(d1[b]);
        if (with_top) fin = fin && isfinite(a2[b]) && isfinite(d2[b]);
        inb[b] = in | (fin << 1);
      }
    }
    /* the entries' first candidates fetched ahead: the table is megabytes, and a block's
     * misses overlap instead of queueing (pass 2 then finds them in cache) */
    if (with_top) {
      for (int64_t b = 0; b < m; ++b) {
        const float *e = table + ((int64_t)cellv[b] * sectors + (int64_t)sfl[b]) * (cols + 1) * 8;
        __builtin_prefetch(e);
        __builtin_prefetch(e + 16);
      }
    } else {
      for (int64_t b = 0; b < m; ++b) {
        const float *e = table + (int64_t)cellv[b] * (cols + 1) * 8;
        __builtin_prefetch(e);
        __builtin_prefetch(e + 16);
      }
    }
    /* pass 2: each link's candidates */
    for (int64_t b = 0; b < m; ++b) {
      if (!(inb[b] & 2)) return 1; /* a NaN / inf coordinate: torch's query, its NaN rules */
      float r[6];
      for (int c = 0; c < 2 * k; ++c) r[c] = rr[c][b];
      int hit = 0, answered = 0;
      if (inb[b] & 1) {
        if (with_top) {
          const int64_t cell = (int64_t)cellv[b] * sectors, sec = (int64_t)sfl[b];
          const float p = pos[b], sf = sfl[b];
          int64_t other = -1; /* the neighbouring sector when the angle is near an edge */
          if (p - sf < edge) other = cell + (sec > 0 ? sec - 1 : sectors - 1);
          else if (sf + 1.0f - p < edge) other = cell + (sec < sectors - 1 ? sec + 1 : 0);
          hit = test_entry(r, 1, value[b], cell + sec, cols, table, &answered);
          if (!hit && other >= 0) {
            int answered2 = 0;
            hit = test_entry(r, 1, value[b], other, cols, table, &answered2);
            answered = hit || (answered && answered2);
          }
        } else {
          hit = test_entry(r, 0, value[b], cellv[b], cols, table, &answered);
        }
      }
      if (!hit && !answered) { /* the table cannot answer: every piece */
        for (int64_t p = 0; p < num_p && !hit; ++p)
          hit = slab_hit(r, with_top, pieces[p], pieces[num_p + p], pieces[2 * num_p + p],
                         pieces[3 * num_p + p], with_top ? pieces[4 * num_p + p] : 0.0f);
      }
      out[i0 + b] = (uint8_t)hit;
    }
  }
  return 0;
}

/* The query of n links given component-major (k, n) lower ends at and steps dt. */
int aeronet_slab_indexed(int64_t n, int kind, const float *at, const float *dt, float ox,
                          float oy, float inv_cell, int64_t nx, int64_t ny, int64_t sectors,
                          float z_ref, float sector_scale, int64_t cols, const float *table,
                          int64_t num_p, const float *pieces, uint8_t *out) {
  for (int64_t i0 = 0; i0 < n; i0 += BLOCK) {
    const int64_t m = n - i0 < BLOCK ? n - i0 : BLOCK;
    const int64_t top = kind == 0 ? 2 * n : 0; /* segments have no third row */
    const float *a[3] = {at + i0, at + n + i0, at + top + i0};
    const float *d[3] = {dt + i0, dt + n + i0, dt + top + i0};
    if (slab_block(m, kind, a, d, ox, oy, inv_cell, nx, ny, sectors, z_ref, sector_scale, cols,
                   table, num_p, pieces, out + i0))
      return 1;
  }
  return 0;
}

/* The LoS of every UAV-user pair (CityGeometry.links_blocked): users w (e, k, 3), UAVs
 * q (e, u, 3); link (i, j, l) at (i * u + j) * k + l from w[i, l] along q[i, j] - w[i, l],
 * the rows torch's links_blocked builds, made here block by block. 0, 1 for a non-finite
 * coordinate, 2 where a UAV is below a user (the caller's general path swaps ends). */
static int slab_pairs(int64_t e, int64_t u, int64_t k, const float *w, const float *q,
                      float ox, float oy, float inv_cell, int64_t nx, int64_t ny,
                      int64_t sectors, float z_ref, float sector_scale, int64_t cols,
                      const float *table, int64_t num_p, const float *pieces, uint8_t *out) {
  const int64_t n = e * u * k;
  float a[3][BLOCK], d[3][BLOCK];
  const float *ap[3] = {a[0], a[1], a[2]}, *dp[3] = {d[0], d[1], d[2]};
  int64_t i = 0, j = 0, l = 0; /* the next link's environment, UAV, user */
  for (int64_t i0 = 0; i0 < n; i0 += BLOCK) {
    const int64_t m = n - i0 < BLOCK ? n - i0 : BLOCK;
    for (int64_t b = 0; b < m; ++b) {
      const float *wl = w + (i * k + l) * 3, *qj = q + (i * u + j) * 3;
      if (qj[2] < wl[2]) return 2;
      for (int c = 0; c < 3; ++c) a[c][b] = wl[c], d[c][b] = qj[c] - wl[c];
      if (++l == k) {
        l = 0;
        if (++j == u) j = 0, ++i;
      }
    }
    if (slab_block(m, 0, ap, dp, ox, oy, inv_cell, nx, ny, sectors, z_ref, sector_scale, cols,
                   table, num_p, pieces, out + i0))
      return 1;
  }
  return 0;
}

typedef struct {
  int64_t u, k;
  const float *w, *q;
  float ox, oy, inv_cell;
  int64_t nx, ny, sectors;
  float z_ref, sector_scale;
  int64_t cols;
  const float *table;
  int64_t num_p;
  const float *pieces;
  uint8_t *out;
} pairs_ctx;

static int pairs_rows(const void *c, int64_t e0, int64_t e1) {
  const pairs_ctx *x = (const pairs_ctx *)c;
  return slab_pairs(e1 - e0, x->u, x->k, x->w + e0 * x->k * 3, x->q + e0 * x->u * 3, x->ox,
                    x->oy, x->inv_cell, x->nx, x->ny, x->sectors, x->z_ref, x->sector_scale,
                    x->cols, x->table, x->num_p, x->pieces, x->out + e0 * x->u * x->k);
}

/* slab_pairs over environments in `parts` chunks side by side (a link's answer is its own:
 * the blocks only batch the work). 0, or a chunk's nonzero code (see slab_pairs). */
int aeronet_slab_pairs(int64_t parts, int64_t e, int64_t u, int64_t k, const float *w,
                       const float *q, float ox, float oy, float inv_cell, int64_t nx,
                       int64_t ny, int64_t sectors, float z_ref, float sector_scale,
                       int64_t cols, const float *table, int64_t num_p, const float *pieces,
                       uint8_t *out) {
  const pairs_ctx x = {u, k, w, q, ox, oy, inv_cell, nx, ny, sectors, z_ref, sector_scale,
                       cols, table, num_p, pieces, out};
  return aeronet_run_rows(pairs_rows, &x, e, parts);
}
