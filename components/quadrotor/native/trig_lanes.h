/* The quadrotor kernels' sines and cosines of attitude angles, LANES agents at a time
 * (components/quadrotor/plant.c and position.c; static inline, so each library has its
 * own copy), and the clone attribute of their entry points. */
#ifndef HYCOSIM_QUADROTOR_TRIG_LANES_H
#define HYCOSIM_QUADROTOR_TRIG_LANES_H
#include <math.h>

#define LANES 8

/* An entry point also built for AVX2, chosen when the library loads (GCC's function
 * clones, on x86-64 Linux; the generic build elsewhere). No -march: the build cache is
 * shared by machines. Without fused multiply-adds every clone rounds alike. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define CLONES __attribute__((target_clones("avx2", "default")))
#else
#define CLONES
#endif

/* sin and cos of the lanes' x (|x| <= 1 in every lane, the attitude angles' usual
 * range): their Taylor series to the x^19 and x^18 terms (the next ones are below
 * 1e-19 there), in Horner's form. Within an ulp of libm's. */
static inline void sincos_small(const double *x, double *s, double *c) {
    for (int l = 0; l < LANES; l++) {
        const double x2 = x[l] * x[l];
        double p = -8.22063524662433e-18;
        p = p * x2 + 2.8114572543455206e-15;
        p = p * x2 - 7.647163731819816e-13;
        p = p * x2 + 1.6059043836821613e-10;
        p = p * x2 - 2.505210838544172e-08;
        p = p * x2 + 2.7557319223985893e-06;
        p = p * x2 - 0.0001984126984126984;
        p = p * x2 + 0.008333333333333333;
        p = p * x2 - 0.16666666666666666;
        s[l] = x[l] + x[l] * (x2 * p);
        double q = -1.5619206968586225e-16;
        q = q * x2 + 4.779477332387385e-14;
        q = q * x2 - 1.1470745597729725e-11;
        q = q * x2 + 2.08767569878681e-09;
        q = q * x2 - 2.755731922398589e-07;
        q = q * x2 + 2.48015873015873e-05;
        q = q * x2 - 0.001388888888888889;
        q = q * x2 + 0.041666666666666664;
        c[l] = (1.0 - 0.5 * x2) + (x2 * x2) * q;
    }
}

/* sin and cos of k rows of LANES angles (x[i][l]): the series where all of them lie
 * within [-1, 1] (NaN fails the test), else libm's, one by one. */
static inline void sincos_lanes(int k, const double (*x)[LANES], double (*s)[LANES],
                                double (*c)[LANES]) {
    double in = 0.0;  /* counts the angles within [-1, 1] (NaN: outside) */
    for (int i = 0; i < k; i++)
        for (int l = 0; l < LANES; l++) in += fabs(x[i][l]) <= 1.0 ? 1.0 : 0.0;
    if (in == k * LANES) {
        for (int i = 0; i < k; i++) sincos_small(x[i], s[i], c[i]);
        return;
    }
    for (int i = 0; i < k; i++)
        for (int l = 0; l < LANES; l++) {
            s[i][l] = sin(x[i][l]);
            c[i][l] = cos(x[i][l]);
        }
}

#endif
