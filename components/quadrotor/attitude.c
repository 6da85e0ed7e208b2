/* The attitude error of the quadrotor fleet, all instances in one call: the
 * compiled twin of components.quadrotor.attitude.ErrorKernel.
 * Each entry point reads the fields of its struct (attitude_error_args.h, generated from the
 * declaration beside the block); the block's numpy path is the reference and the
 * fallback (tests/components/test_kernels.py checks that both agree). */
#include <math.h>
#include <stdint.h>

#include "attitude_error_args.h"
#include "kernel_math.h"

#define PI 3.141592653589793238462643383279502884

/* components.quadrotor.attitude.AttitudeError.output: xi = [e, e'], the yaw error
 * wrapped to [-pi, pi), e' by a backward difference of the reference; prev_ref then
 * holds this reference. */
int k_attitude_error(const struct k_attitude_error_args *arg) {
    for (int i = 0; i < arg->N; i++) {
        const double *x = arg->state + 12 * i, *r = arg->ref + 3 * i;
        double *pr = arg->prev_ref + 3 * i, *o = arg->xi + 6 * i;
        for (int j = 0; j < 3; j++) o[j] = x[6 + j] - r[j];
        o[2] = py_mod(o[2] + PI, 2 * PI) - PI;
        for (int j = 0; j < 3; j++) {
            o[3 + j] = arg->started ? x[9 + j] - (r[j] - pr[j]) / arg->dt : x[9 + j];
            pr[j] = r[j];  /* the reference of this sample, for the next difference */
        }
    }
    return 0;
}

