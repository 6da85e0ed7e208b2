/* numpy's semantics for the few scalar functions the components' kernels share.
 * Included by the kernels beside their blocks (components/<room>/*.c); static inline,
 * so each library has its own copy and no symbol is shared. */
#ifndef HYCOSIM_KERNEL_MATH_H
#define HYCOSIM_KERNEL_MATH_H
#include <math.h>

/* numpy's maximum and minimum: a NaN in either argument gives NaN (C's fmax/fmin
 * would drop it and turn a NaN input into a finite output). */
static inline double nmax(double a, double b) { return (a != a || a > b) ? a : b; }
static inline double nmin(double a, double b) { return (a != a || a < b) ? a : b; }

/* numpy's float remainder (the sign of the divisor, Python semantics). */
static inline double py_mod(double a, double b) {
    double r = fmod(a, b);
    if (r != 0.0) {
        if ((b < 0.0) != (r < 0.0)) r += b;
    } else {
        r = copysign(0.0, b);
    }
    return r;
}


#endif
