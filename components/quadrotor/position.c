/* The position layer of the quadrotor fleet, all instances in one call: the
 * compiled twin of components.quadrotor.position.PositionKernel.
 * Each entry point reads the fields of its struct (position_args.h, generated from the
 * declaration beside the block); the block's numpy path is the reference and the
 * fallback (tests/components/test_kernels.py checks that both agree). */
#include <math.h>
#include <stdint.h>

#include "position_args.h"
#include "kernel_math.h"
#include "trig_lanes.h"

/* components.quadrotor.position.PositionLayer.output: desired acceleration ->
 * thrust and desired attitude (limits, then the exact inversion).
 * p = [m, g, f_lo, f_hi, tan(max_tilt), psi_ref]. */
CLONES int k_position_output(const struct k_position_output_args *arg) {
    const double mass = arg->p[0], g = arg->p[1], f_lo = arg->p[2], f_hi = arg->p[3], tan_tilt = arg->p[4];
    for (int i0 = 0; i0 < arg->N; i0 += LANES) {
        const int nl = arg->N - i0 < LANES ? arg->N - i0 : LANES;
        /* the yaws' sines and cosines, LANES at a time (lanes past the end: 0) */
        double psi[1][LANES] = {{0.0}}, sp[1][LANES], cp[1][LANES];
        for (int l = 0; l < nl; l++) psi[0][l] = arg->state[12 * (i0 + l) + 8];
        sincos_lanes(1, (const double (*)[LANES])psi, sp, cp);
        for (int l = 0; l < nl; l++) {
            const int i = i0 + l;
            const double a0 = arg->accel[3 * i] - arg->d_hat[3 * i], a1i = arg->accel[3 * i + 1] - arg->d_hat[3 * i + 1];
            const double a2i = arg->accel[3 * i + 2] - arg->d_hat[3 * i + 2];
            double a3 = nmax(a2i + g, f_lo / mass);
            const double horiz = hypot(a0, a1i), hmax = a3 * tan_tilt;
            const double scale = horiz > hmax ? hmax / (horiz > 0 ? horiz : 1.0) : 1.0;
            const double ax = a0 * scale, ay = a1i * scale, az = a3 - g;
            a3 = az + g;
            const double c = cp[0][l], s = sp[0][l];
            const double b1 = ax * c + ay * s, b2 = ax * s - ay * c;
            const double theta = atan2(b1, a3), phi = atan2(b2, hypot(b1, a3));
            const double f = mass * a3 / (cos(phi) * cos(theta));
            arg->f_t[i] = nmin(nmax(f, f_lo), f_hi);
            arg->att[3 * i] = phi;
            arg->att[3 * i + 1] = theta;
            arg->att[3 * i + 2] = arg->p[5];
            arg->cmd[3 * i] = ax;
            arg->cmd[3 * i + 1] = ay;
            arg->cmd[3 * i + 2] = az;
        }
    }
    return 0;
}

/* components.quadrotor.position.PositionLayer.do_step: the disturbance observer.
 * With has_prev, d_out = d_hat + alpha ((v - v_prev)/h - a_pred - d_hat), else
 * d_out = d_hat; always v_out = v and a_out = the acceleration the thrust f_t and
 * the attitude of ``state`` give. p = [m, g, alpha, h]. */
CLONES int k_position_observer(const struct k_position_observer_args *arg) {
    const double mass = arg->p[0], g = arg->p[1], alpha = arg->p[2], h = arg->p[3];
    for (int i = 0; i < arg->N; i++) {
        const double *x = arg->state + 12 * i;
        for (int j = 0; j < 3; j++) {
            const double v = x[3 + j];
            arg->d_out[3 * i + j] = arg->has_prev ? arg->d_hat[3 * i + j] +
                alpha * ((v - arg->v_prev[3 * i + j]) / h - arg->a_pred[3 * i + j] - arg->d_hat[3 * i + j])
                : arg->d_hat[3 * i + j];
            arg->v_out[3 * i + j] = v;
        }
    }
    /* the acceleration of the attitude: the angles' sines and cosines LANES at a time */
    for (int i0 = 0; i0 < arg->N; i0 += LANES) {
        const int nl = arg->N - i0 < LANES ? arg->N - i0 : LANES;
        double ang[3][LANES] = {{0.0}}, s[3][LANES], c[3][LANES];
        for (int l = 0; l < nl; l++)
            for (int j = 0; j < 3; j++) ang[j][l] = arg->state[12 * (i0 + l) + 6 + j];
        sincos_lanes(3, (const double (*)[LANES])ang, s, c);
        for (int l = 0; l < nl; l++) {
            const int i = i0 + l;
            const double cph = c[0][l], cth = c[1][l], cps = c[2][l];
            const double sph = s[0][l], sth = s[1][l], sps = s[2][l];
            const double a = arg->f_t[i] / mass, sth_cph = sth * cph;
            arg->a_out[3 * i] = (cps * sth_cph + sps * sph) * a;
            arg->a_out[3 * i + 1] = (sps * sth_cph - cps * sph) * a;
            arg->a_out[3 * i + 2] = cth * cph * a - g;
        }
    }
    return 0;
}
