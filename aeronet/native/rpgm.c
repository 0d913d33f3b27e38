/* The hybrid RPGM mobility's elementwise steps in C: HybridRpgm.step's values, bit for bit,
 * around the calls it leaves to torch (cos, sin and sqrt, which are MKL's on torch's CPU
 * wheels and not correctly rounded; the motion rule's move) (aeronet/mobility/hybrid.py,
 * membership.py). Four passes over (E, K) users, each one loop:
 *   a1: the slot's steps (length * cos, length * sin), the RPs' unobstructed aims (clamp,
 *       fold), the members' proposed offsets, the leave rule; hands dist2 to torch's sqrt;
 *   a2: the pull back onto the d_g circle, the members' target steps; hands len2 to sqrt;
 *   a3: the cap of the members' steps; writes the movers' positions and steps;
 *   b:  after the move, the join rule (the nearest RP, the first on ties) and deviations.
 * Every step is torch's in its order in float (-ffp-contract=off); a Python scalar enters as
 * torch casts it, (float)value; x / sqrt(y) with x a Python scalar is torch's
 * reciprocal(sqrt(y)) * x. Group -1 is an individual; its RP lookups use group 0, as
 * torch's clamp(min=0) gather does (the values are never used).
 */
#include <stdint.h>

#include "omp_rows.h"

typedef struct {
  int64_t e, k, g;     /* environments, users, groups (>= 1) */
  int64_t nu;          /* rows of the slot's uniforms per environment (movers [+ users]) */
  float lx, ly;        /* area [m] */
  float step_max;      /* (float)(v dt) */
  float radius, r2;    /* (float)d_g, (float)(d_g * d_g) */
  float p_leave, p_join;
  float cap, cap2;     /* (float)member_step_max, (float)(its square) */
  int rule;            /* 0 distance_probabilistic, 1 fixed with radius, 2 fixed without */
} rpgm_t;

static inline float clampf(float x, float lo, float hi) {
  x = x < lo ? lo : x;
  return x > hi ? hi : x;
}

static inline float foldf(float u, float l) {
  const float au = u < 0.0f ? -u : u;
  return au > l ? 2.0f * l - au : au;
}

static inline int64_t grp0(int64_t g) { return g < 0 ? 0 : g; }

/* a1. u (e, nu, 3) uniforms; cs, sn (e, m) cos / sin of the movers' headings (m = g + k);
 * off_rs (e, k, 2) the resampled deviations or NULL (random walk); coin (e, k) or NULL.
 * Writes steps (e, m, 2), aim (e, g, 2), off (e, k, 2), grp (e, k), left, pull (e, k),
 * d2 (e, k) and d2c (e, k) = max(d2, 1e-30). */
static void pass_a1(int64_t e0, int64_t e1, const rpgm_t *p, const float *xy,
                    const int64_t *group, const float *rp, const float *u, const float *cs,
                    const float *sn, const float *off_rs, const float *coin, float *steps,
                    float *aim, float *off, int64_t *grp, uint8_t *left, uint8_t *pull,
                    float *d2c) {
  const int64_t k = p->k, g = p->g, m = g + k;
  const float tiny = (float)1e-30;
  for (int64_t e = e0; e < e1; ++e) {
    const float *ue = u + e * p->nu * 3;
    float *st = steps + e * m * 2;
    for (int64_t j = 0; j < m; ++j) {
      const float len = p->step_max * ue[3 * j];
      st[2 * j] = len * cs[e * m + j];
      st[2 * j + 1] = len * sn[e * m + j];
    }
    const float *rpe = rp + e * g * 2;
    float *ae = aim + e * g * 2;
    for (int64_t j = 0; j < g; ++j) {
      const float ux = clampf(rpe[2 * j] + st[2 * j], -p->lx, 2.0f * p->lx);
      const float uy = clampf(rpe[2 * j + 1] + st[2 * j + 1], -p->ly, 2.0f * p->ly);
      ae[2 * j] = foldf(ux, p->lx);
      ae[2 * j + 1] = foldf(uy, p->ly);
    }
    for (int64_t i = 0; i < k; ++i) {
      const int64_t t = e * k + i, gi = group[t];
      float ox, oy;
      if (off_rs) {
        ox = off_rs[2 * t], oy = off_rs[2 * t + 1];
      } else { /* (xy - rp[group]) + walk */
        const float *r = rpe + 2 * grp0(gi);
        ox = (xy[2 * t] - r[0]) + st[2 * (g + i)];
        oy = (xy[2 * t + 1] - r[1]) + st[2 * (g + i) + 1];
      }
      off[2 * t] = ox, off[2 * t + 1] = oy;
      const float dist2 = ox * ox + oy * oy;
      const int beyond = p->rule != 2 && gi >= 0 && dist2 > p->r2;
      const int leaves = p->rule == 0 && beyond && coin[t] < p->p_leave;
      grp[t] = leaves ? -1 : gi;
      left[t] = (uint8_t)leaves;
      pull[t] = (uint8_t)(beyond && !leaves);
      d2c[t] = dist2 < tiny ? tiny : dist2;
    }
  }
}

/* a2. sq (e, k) = torch.sqrt(d2c). Pulls the offsets back, then the members' target steps
 * ((aim[group] + off) - xy) and their squared lengths: len2, len2c = max(len2, 1e-30). */
static void pass_a2(int64_t e0, int64_t e1, const rpgm_t *p, const float *xy, const float *aim,
                    const int64_t *grp, const uint8_t *pull, const float *sq, float *off,
                    float *target, float *len2, float *len2c) {
  const int64_t k = p->k, g = p->g;
  const float tiny = (float)1e-30;
  for (int64_t e = e0; e < e1; ++e) {
    for (int64_t i = 0; i < k; ++i) {
      const int64_t t = e * k + i;
      if (pull[t]) {
        const float scale = (1.0f / sq[t]) * p->radius;
        off[2 * t] = off[2 * t] * scale;
        off[2 * t + 1] = off[2 * t + 1] * scale;
      }
      const float *a = aim + e * g * 2 + 2 * grp0(grp[t]);
      const float tx = (a[0] + off[2 * t]) - xy[2 * t];
      const float ty = (a[1] + off[2 * t + 1]) - xy[2 * t + 1];
      target[2 * t] = tx, target[2 * t + 1] = ty;
      const float l2 = tx * tx + ty * ty;
      len2[t] = l2;
      len2c[t] = l2 < tiny ? tiny : l2;
    }
  }
}

/* a3. sq (e, k) = torch.sqrt(len2c). Members that stay take their (capped) target step,
 * the others keep their walk; writes the movers' positions pos (e, m, 2) = (rp, xy). */
static void pass_a3(int64_t e0, int64_t e1, const rpgm_t *p, const float *xy, const float *rp,
                    const int64_t *grp, const float *target, const float *len2, const float *sq,
                    float *steps, float *pos) {
  const int64_t k = p->k, g = p->g, m = g + k;
  for (int64_t e = e0; e < e1; ++e) {
    float *st = steps + e * m * 2, *po = pos + e * m * 2;
    for (int64_t j = 0; j < 2 * g; ++j) po[j] = rp[e * g * 2 + j];
    for (int64_t i = 0; i < k; ++i) {
      const int64_t t = e * k + i;
      po[2 * (g + i)] = xy[2 * t], po[2 * (g + i) + 1] = xy[2 * t + 1];
      if (grp[t] < 0) continue;
      const float scale = len2[t] > p->cap2 ? (1.0f / sq[t]) * p->cap : 1.0f;
      st[2 * (g + i)] = target[2 * t] * scale;
      st[2 * (g + i) + 1] = target[2 * t + 1] * scale;
    }
  }
}

/* b. moved (e, m, 2) the movers after the move; member (e, k): in a group at the slot's
 * start (not eligible to join); coin (e, k) or NULL (no join rule). Writes the users'
 * positions xy_out (e, k, 2), RPs rp_out (e, g, 2), groups grp (in place), joined (e, k)
 * and deviations dev (e, k, 2) (0 for individuals). */
static void pass_b(int64_t e0, int64_t e1, const rpgm_t *p, const float *moved,
                   const int64_t *group0, const float *coin, int64_t *grp, float *xy_out,
                   float *rp_out, uint8_t *joined, float *dev) {
  const int64_t k = p->k, g = p->g, m = g + k;
  for (int64_t e = e0; e < e1; ++e) {
    const float *mv = moved + e * m * 2, *rpn = mv;
    for (int64_t j = 0; j < 2 * g; ++j) rp_out[e * g * 2 + j] = mv[j];
    for (int64_t i = 0; i < k; ++i) {
      const int64_t t = e * k + i;
      const float x = mv[2 * (g + i)], y = mv[2 * (g + i) + 1];
      xy_out[2 * t] = x, xy_out[2 * t + 1] = y;
      int join = 0;
      if (p->rule == 0 && group0[t] < 0 && grp[t] < 0) {
        float best = 0.0f;
        int64_t arg = 0;
        for (int64_t j = 0; j < g; ++j) { /* torch's min over groups: the first minimum */
          const float dx = x - rpn[2 * j], dy = y - rpn[2 * j + 1];
          const float d2 = dx * dx + dy * dy;
          if (j == 0 || d2 < best) best = d2, arg = j;
        }
        join = best <= p->r2 && coin[t] < p->p_join;
        if (join) grp[t] = arg;
      }
      joined[t] = (uint8_t)join;
      if (grp[t] >= 0) {
        dev[2 * t] = x - rpn[2 * grp[t]];
        dev[2 * t + 1] = y - rpn[2 * grp[t] + 1];
      } else {
        dev[2 * t] = 0.0f, dev[2 * t + 1] = 0.0f;
      }
    }
  }
}

/* Each pass over environments in `parts` chunks side by side (an environment's users and RPs
 * are its own). */
typedef struct {
  const rpgm_t *p;
  const float *xy;
  const int64_t *group;
  const float *rp;
  const float *u;
  const float *cs;
  const float *sn;
  const float *off_rs;
  const float *coin;
  float *steps;
  float *aim;
  float *off;
  int64_t *grp;
  uint8_t *left;
  uint8_t *pull;
  float *d2c;
} a1_job;

static int a1_rows(const void *job, int64_t e0, int64_t e1) {
  const a1_job *j = (const a1_job *)job;
  pass_a1(e0, e1, j->p, j->xy, j->group, j->rp, j->u, j->cs, j->sn, j->off_rs, j->coin, j->steps,
          j->aim, j->off, j->grp, j->left, j->pull, j->d2c);
  return 0;
}

void aeronet_rpgm_a1(int64_t parts, const rpgm_t *p, const float *xy, const int64_t *group,
                     const float *rp, const float *u, const float *cs, const float *sn,
                     const float *off_rs, const float *coin, float *steps, float *aim, float *off,
                     int64_t *grp, uint8_t *left, uint8_t *pull, float *d2c) {
  const a1_job j = {p,     xy,  group, rp,  u,   cs,   sn,  off_rs,
                    coin,  steps, aim, off, grp, left, pull, d2c};
  aeronet_run_rows(a1_rows, &j, p->e, parts);
}

typedef struct {
  const rpgm_t *p;
  const float *xy;
  const float *aim;
  const int64_t *grp;
  const uint8_t *pull;
  const float *sq;
  float *off;
  float *target;
  float *len2;
  float *len2c;
} a2_job;

static int a2_rows(const void *job, int64_t e0, int64_t e1) {
  const a2_job *j = (const a2_job *)job;
  pass_a2(e0, e1, j->p, j->xy, j->aim, j->grp, j->pull, j->sq, j->off, j->target, j->len2,
          j->len2c);
  return 0;
}

void aeronet_rpgm_a2(int64_t parts, const rpgm_t *p, const float *xy, const float *aim,
                     const int64_t *grp, const uint8_t *pull, const float *sq, float *off,
                     float *target, float *len2, float *len2c) {
  const a2_job j = {p, xy, aim, grp, pull, sq, off, target, len2, len2c};
  aeronet_run_rows(a2_rows, &j, p->e, parts);
}

typedef struct {
  const rpgm_t *p;
  const float *xy;
  const float *rp;
  const int64_t *grp;
  const float *target;
  const float *len2;
  const float *sq;
  float *steps;
  float *pos;
} a3_job;

static int a3_rows(const void *job, int64_t e0, int64_t e1) {
  const a3_job *j = (const a3_job *)job;
  pass_a3(e0, e1, j->p, j->xy, j->rp, j->grp, j->target, j->len2, j->sq, j->steps, j->pos);
  return 0;
}

void aeronet_rpgm_a3(int64_t parts, const rpgm_t *p, const float *xy, const float *rp,
                     const int64_t *grp, const float *target, const float *len2, const float *sq,
                     float *steps, float *pos) {
  const a3_job j = {p, xy, rp, grp, target, len2, sq, steps, pos};
  aeronet_run_rows(a3_rows, &j, p->e, parts);
}

typedef struct {
  const rpgm_t *p;
  const float *moved;
  const int64_t *group0;
  const float *coin;
  int64_t *grp;
  float *xy_out;
  float *rp_out;
  uint8_t *joined;
  float *dev;
} b_job;

static int b_rows(const void *job, int64_t e0, int64_t e1) {
  const b_job *j = (const b_job *)job;
  pass_b(e0, e1, j->p, j->moved, j->group0, j->coin, j->grp, j->xy_out, j->rp_out, j->joined,
         j->dev);
  return 0;
}

void aeronet_rpgm_b(int64_t parts, const rpgm_t *p, const float *moved, const int64_t *group0,
                    const float *coin, int64_t *grp, float *xy_out, float *rp_out,
                    uint8_t *joined, float *dev) {
  const b_job j = {p, moved, group0, coin, grp, xy_out, rp_out, joined, dev};
  aeronet_run_rows(b_rows, &j, p->e, parts);
}
