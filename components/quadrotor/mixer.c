/* The rotor mixer of the quadrotor fleet, all instances in one call: the
 * compiled twin of components.quadrotor.mixer.MixerKernel.
 * Each entry point reads the fields of its struct (mixer_args.h, generated from the
 * declaration beside the block); the block's numpy path is the reference and the
 * fallback (tests/components/test_kernels.py checks that both agree). */
#include <math.h>
#include <stdint.h>

#include "mixer_args.h"
#include "kernel_math.h"

/* components.quadrotor.mixer.Mixer.output: commanded [f_t, tau] -> rotor thrusts
 * (unmixed by UT, 4 x 4 row-major, saturated to [0, t_max]; or the lagged thrusts
 * ``lag`` when not NULL), times the efficiencies ``eta`` (N x 4, or NULL), re-mixed
 * by MT into w = [f_t, tau]. sat[i] counts the rotors that hit a limit. */
int k_mixer_output(const struct k_mixer_output_args *arg) {
    for (int i = 0; i < arg->N; i++) {
        const double c[4] = {arg->f_t[i], arg->tau[3 * i], arg->tau[3 * i + 1], arg->tau[3 * i + 2]};
        double *Ti = arg->T + 4 * i;
        int n = 0;
        for (int j = 0; j < 4; j++) {
            double v;
            if (arg->lag) {
                v = arg->lag[4 * i + j];
            } else {
                double raw = 0.0;
                for (int q = 0; q < 4; q++) raw += c[q] * arg->UT[4 * q + j];
                v = nmin(nmax(raw, 0.0), arg->t_max);
                n += v != raw;
            }
            Ti[j] = arg->eta ? v * arg->eta[4 * i + j] : v;
        }
        for (int j = 0; j < 4; j++) {
            double s = 0.0;
            for (int q = 0; q < 4; q++) s += Ti[q] * arg->MT[4 * q + j];
            arg->w[4 * i + j] = s;
        }
        arg->sat[i] = (double)n;
    }
    return 0;
}

