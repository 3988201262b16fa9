/* CPython-compatible random numbers: random.Random(seed).random(), .uniform(), .gauss().
 *
 * Bit-for-bit the same sequence as CPython 3.x's _random module (MT19937 seeded with
 * init_by_array from the 32-bit words of abs(seed)) and Lib/random.py's uniform() and
 * gauss() (Box-Muller with the gauss_next cache), given the same C library (libm) for
 * log, sqrt, sin and cos.  Plain data: the whole generator state can be copied with
 * memcpy (the FMU state includes it).
 */
#ifndef TC_PYRANDOM_H
#define TC_PYRANDOM_H

#include <stdint.h>

#define TC_MT_N 624

typedef struct {
    uint32_t mt[TC_MT_N];
    int32_t index;          /* next word of mt to temper; TC_MT_N: regenerate first */
    int32_t has_gauss_next; /* random.Random.gauss_next is not None */
    double gauss_next;
} tc_pyrandom;

/* random.Random(seed) for an integer seed >= 0 (CPython takes abs() of negative seeds). */
void tc_pyrandom_seed(tc_pyrandom *r, uint64_t seed);
/* One 32-bit MT19937 output (CPython's genrand_uint32). */
uint32_t tc_pyrandom_genrand(tc_pyrandom *r);
/* random.Random.random(): 53-bit float in [0, 1). */
double tc_pyrandom_random(tc_pyrandom *r);
/* random.Random.uniform(a, b) = a + (b - a) * random(). */
double tc_pyrandom_uniform(tc_pyrandom *r, double a, double b);
/* random.Random.gauss(mu, sigma). */
double tc_pyrandom_gauss(tc_pyrandom *r, double mu, double sigma);
/* sizeof(tc_pyrandom), for foreign callers (tests) that allocate the state. */
unsigned long tc_pyrandom_sizeof(void);

#endif
