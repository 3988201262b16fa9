/* CPython-compatible random numbers; see tc_pyrandom.h.
 *
 * MT19937 as in CPython's Modules/_randommodule.c (itself from Matsumoto and Nishimura's
 * mt19937ar.c): init_genrand, init_by_array, genrand_uint32 and random_random; uniform()
 * and gauss() as in Lib/random.py.  No fused multiply-add: uniform() and gauss() would
 * round differently.
 */
#if defined(__FAST_MATH__)
#error "build without -ffast-math: the results must match the Python block bit for bit"
#endif
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
/* as in tc_plant.c: GCC 12 ignores -ffp-contract=off in the SLP vectorizer */
#pragma GCC optimize("fp-contract=off", "no-tree-slp-vectorize")
#endif

#include "tc_pyrandom.h"

#include <math.h>
#include <stddef.h>

#define TC_MT_M 397
#define TC_MATRIX_A 0x9908b0dfU
#define TC_UPPER_MASK 0x80000000U
#define TC_LOWER_MASK 0x7fffffffU

/* Lib/random.py: TWOPI = 2.0 * pi */
static const double TC_TWOPI = 2.0 * 3.14159265358979323846264338327950288;

static void init_genrand(tc_pyrandom *r, uint32_t s)
{
    uint32_t *mt = r->mt;
    int mti;
    mt[0] = s;
    for (mti = 1; mti < TC_MT_N; mti++) {
        mt[mti] = (1812433253U * (mt[mti - 1] ^ (mt[mti - 1] >> 30)) + (uint32_t)mti);
    }
    r->index = mti;
}

static void init_by_array(tc_pyrandom *r, const uint32_t init_key[], size_t key_length)
{
    uint32_t *mt = r->mt;
    size_t i, j, k;
    init_genrand(r, 19650218U);
    i = 1;
    j = 0;
    k = (TC_MT_N > key_length ? TC_MT_N : key_length);
    for (; k; k--) {
        mt[i] = (mt[i] ^ ((mt[i - 1] ^ (mt[i - 1] >> 30)) * 1664525U)) + init_key[j]
                + (uint32_t)j; /* non linear */
        i++;
        j++;
        if (i >= TC_MT_N) {
            mt[0] = mt[TC_MT_N - 1];
            i = 1;
        }
        if (j >= key_length) {
            j = 0;
        }
    }
    for (k = TC_MT_N - 1; k; k--) {
        mt[i] = (mt[i] ^ ((mt[i - 1] ^ (mt[i - 1] >> 30)) * 1566083941U))
                - (uint32_t)i; /* non linear */
        i++;
        if (i >= TC_MT_N) {
            mt[0] = mt[TC_MT_N - 1];
            i = 1;
        }
    }
    mt[0] = 0x80000000U; /* MSB is 1; assuring non-zero initial array */
}

void tc_pyrandom_seed(tc_pyrandom *r, uint64_t seed)
{
    /* CPython: the key is abs(seed) as little-endian 32-bit words, at least one word. */
    uint32_t key[2];
    size_t length = 1;
    key[0] = (uint32_t)(seed & 0xffffffffU);
    key[1] = (uint32_t)(seed >> 32);
    if (key[1] != 0) {
        length = 2;
    }
    init_by_array(r, key, length);
    r->has_gauss_next = 0; /* random.Random.seed() sets gauss_next = None */
    r->gauss_next = 0.0;
}

uint32_t tc_pyrandom_genrand(tc_pyrandom *r)
{
    static const uint32_t mag01[2] = {0x0U, TC_MATRIX_A};
    uint32_t *mt = r->mt;
    uint32_t y;
    if (r->index >= TC_MT_N) { /* generate N words at one time */
        int kk;
        for (kk = 0; kk < TC_MT_N - TC_MT_M; kk++) {
            y = (mt[kk] & TC_UPPER_MASK) | (mt[kk + 1] & TC_LOWER_MASK);
            mt[kk] = mt[kk + TC_MT_M] ^ (y >> 1) ^ mag01[y & 0x1U];
        }
        for (; kk < TC_MT_N - 1; kk++) {
            y = (mt[kk] & TC_UPPER_MASK) | (mt[kk + 1] & TC_LOWER_MASK);
            mt[kk] = mt[kk + (TC_MT_M - TC_MT_N)] ^ (y >> 1) ^ mag01[y & 0x1U];
        }
        y = (mt[TC_MT_N - 1] & TC_UPPER_MASK) | (mt[0] & TC_LOWER_MASK);
        mt[TC_MT_N - 1] = mt[TC_MT_M - 1] ^ (y >> 1) ^ mag01[y & 0x1U];
        r->index = 0;
    }
    y = mt[r->index++];
    y ^= (y >> 11);
    y ^= (y << 7) & 0x9d2c5680U;
    y ^= (y << 15) & 0xefc60000U;
    y ^= (y >> 18);
    return y;
}

double tc_pyrandom_random(tc_pyrandom *r)
{
    uint32_t a = tc_pyrandom_genrand(r) >> 5;
    uint32_t b = tc_pyrandom_genrand(r) >> 6;
    return (a * 67108864.0 + b) * (1.0 / 9007199254740992.0);
}

double tc_pyrandom_uniform(tc_pyrandom *r, double a, double b)
{
    return a + (b - a) * tc_pyrandom_random(r);
}

double tc_pyrandom_gauss(tc_pyrandom *r, double mu, double sigma)
{
    double z;
    if (r->has_gauss_next) {
        z = r->gauss_next;
        r->has_gauss_next = 0;
        r->gauss_next = 0.0;
    } else {
        double x2pi = tc_pyrandom_random(r) * TC_TWOPI;
        double g2rad = sqrt(-2.0 * log(1.0 - tc_pyrandom_random(r)));
        z = cos(x2pi) * g2rad;
        r->gauss_next = sin(x2pi) * g2rad;
        r->has_gauss_next = 1;
    }
    return mu + z * sigma;
}

unsigned long tc_pyrandom_sizeof(void)
{
    return (unsigned long)sizeof(tc_pyrandom);
}
