/* The quadrotor plant with a fault on purpose, for testing how hycosim survives
 * an FMU that kills its process: once a doStep passes crash_time (>= 0) it does
 * what crash_mode says: 1 segfault (a write through NULL), 2 abort(), 3 hang
 * (wait for a signal forever), 4 exit(3), 5 SIGKILL itself, 6 overflow its
 * stack. Before that it is the quadrotor (fmus/models/quadrotor/model.c). */
#include <signal.h>
#include <stdlib.h>
#include <unistd.h>

#define model_step quadrotor_model_step
#include "../quadrotor/model.c"
#undef model_step

static int deep(volatile int n) {
    volatile char pad[4096];
    pad[0] = (char)n;
    return deep(n + 1) + pad[0];
}

int model_step(Store *s, double h) {
    double at = s->r[R_crash_time];
    if (at >= 0 && s->t + h > at + 1e-12) {
        switch ((int)s->r[R_crash_mode]) {
        case 1: *(volatile int *)0 = 1; break;
        case 2: abort();
        case 3: for (;;) pause();
        case 4: exit(3);
        case 5: kill(getpid(), SIGKILL); break;
        case 6: return deep(0);
        default: break;
        }
    }
    return quadrotor_model_step(s, h);
}
