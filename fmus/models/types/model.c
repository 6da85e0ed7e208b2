/* Every FMI variable type as input, output and parameter: each output y_T
 * echoes the input u_T (direct feedthrough), each q_T the parameter p_T; for
 * FMI 3 also arrays whose size is the structural parameter n. The echo pairs
 * come from the variable table (copy_of) in fmus/models.py. */
#include "store.h"

void model_calc(Store *s) { store_echo(s); }
void model_z(Store *s, double *z) { (void)s; (void)z; }
double model_next_time(const Store *s) { (void)s; return -1.0; }
void model_event(Store *s) { (void)s; }
int model_step(Store *s, double h) {
    s->t += h;
    return 0;
}
