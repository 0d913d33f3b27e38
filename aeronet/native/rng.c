/* The counter-based RNG's hashes and uniforms in C: aeronet.core.rng.BatchedRNG's numpy path
 * (_bits_numpy, uniform), bit for bit, in one pass instead of a dozen numpy passes.
 *
 * Integer arithmetic on uint64 wraps as numpy's does, so the hashes are the same by
 * construction. A uniform is (float)(h >> (64 - bits)) + 0.5 in the draw's own precision
 * (rounded to nearest even there, as numpy's float32 / float64 add is), times 2^-bits.
 */
#include <stdint.h>

#include "omp_rows.h"

#define GOLDEN 0x9E3779B97F4A7C15ULL
#define M1 0xBF58476D1CE4E5B9ULL
#define M2 0x94D049BB133111EBULL
#define STREAM_MULT 0x100000001B3ULL

static inline uint64_t mix(uint64_t z) {
  z ^= z >> 30;
  z *= M1;
  z ^= z >> 27;
  z *= M2;
  z ^= z >> 31;
  return z;
}

/* Environment e's base hash of draw sid at its counter (_bits_numpy's base). */
static inline uint64_t base_of(uint64_t key, uint64_t counter, uint64_t sid) {
  uint64_t b = mix(counter * STREAM_MULT + sid + GOLDEN);
  b ^= key;
  return mix(b + GOLDEN);
}

/* out (e, n): the raw hashes. */
static void rng_bits(int64_t e, int64_t n, const uint64_t *key, const uint64_t *counter,
                    uint64_t sid, uint64_t *out) {
  for (int64_t i = 0; i < e; ++i) {
    const uint64_t b = base_of(key[i], counter[i], sid);
    uint64_t *o = out + i * n;
    for (int64_t j = 0; j < n; ++j) o[j] = mix(b + ((uint64_t)j * GOLDEN + GOLDEN));
  }
}

/* out (e, n) float32 uniforms in (0, 1) from the top 24 bits. */
static void rng_uniform_f32(int64_t e, int64_t n, const uint64_t *key, const uint64_t *counter,
                             uint64_t sid, float *out) {
  const float scale = 1.0f / 16777216.0f; /* 2^-24 */
  for (int64_t i = 0; i < e; ++i) {
    const uint64_t b = base_of(key[i], counter[i], sid);
    float *o = out + i * n;
    for (int64_t j = 0; j < n; ++j) {
      const uint64_t h = mix(b + ((uint64_t)j * GOLDEN + GOLDEN)) >> 40;
      o[j] = ((float)h + 0.5f) * scale;
    }
  }
}

/* out (e, n) float64 uniforms in (0, 1) from the top 53 bits. */
static void rng_uniform_f64(int64_t e, int64_t n, const uint64_t *key, const uint64_t *counter,
                             uint64_t sid, double *out) {
  const double scale = 1.0 / 9007199254740992.0; /* 2^-53 */
  for (int64_t i = 0; i < e; ++i) {
    const uint64_t b = base_of(key[i], counter[i], sid);
    double *o = out + i * n;
    for (int64_t j = 0; j < n; ++j) {
      const uint64_t h = mix(b + ((uint64_t)j * GOLDEN + GOLDEN)) >> 11;
      o[j] = ((double)h + 0.5) * scale;
    }
  }
}

/* out1, out2 (e, n) float32 uniforms from one hash's two disjoint 24-bit fields (bits 40-63
 * and 16-39), as the fading draw takes them. */
static void rng_fields24(int64_t e, int64_t n, const uint64_t *key, const uint64_t *counter,
                          uint64_t sid, float *out1, float *out2) {
  const float scale = 1.0f / 16777216.0f;
  for (int64_t i = 0; i < e; ++i) {
    const uint64_t b = base_of(key[i], counter[i], sid);
    float *o1 = out1 + i * n, *o2 = out2 + i * n;
    for (int64_t j = 0; j < n; ++j) {
      const uint64_t h = mix(b + ((uint64_t)j * GOLDEN + GOLDEN));
      o1[j] = ((float)(h >> 40) + 0.5f) * scale;
      o2[j] = ((float)((h >> 16) & 0xFFFFFFu) + 0.5f) * scale;
    }
  }
}

typedef struct {
  int kind; /* 0 bits, 1 uniform_f32, 2 uniform_f64, 3 fields24 */
  int64_t n;
  const uint64_t *key, *counter;
  uint64_t sid;
  void *out1, *out2;
} draw_ctx;

static int draw_rows(const void *c, int64_t e0, int64_t e1) {
  const draw_ctx *x = (const draw_ctx *)c;
  const int64_t e = e1 - e0, n = x->n, at = e0 * n;
  const uint64_t *key = x->key + e0, *counter = x->counter + e0;
  switch (x->kind) {
    case 0: rng_bits(e, n, key, counter, x->sid, (uint64_t *)x->out1 + at); break;
    case 1: rng_uniform_f32(e, n, key, counter, x->sid, (float *)x->out1 + at); break;
    case 2: rng_uniform_f64(e, n, key, counter, x->sid, (double *)x->out1 + at); break;
    default: rng_fields24(e, n, key, counter, x->sid, (float *)x->out1 + at, (float *)x->out2 + at);
  }
  return 0;
}

/* Draw `kind` (e, n) for environments in `parts` chunks side by side: a draw is a hash of its
 * environment's key and counter and its index, so any split gives the same bits. out2: the
 * second field of fields24 (else unused). */
void aeronet_rng_draw(int64_t parts, int kind, int64_t e, int64_t n, const uint64_t *key,
                      const uint64_t *counter, uint64_t sid, void *out1, void *out2) {
  const draw_ctx x = {kind, n, key, counter, sid, out1, out2};
  aeronet_run_rows(draw_rows, &x, e, parts);
}
