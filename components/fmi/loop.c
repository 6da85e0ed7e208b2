/* The master's macro steps for a diagram of FMI 2.0 co-simulation FMUs, in C: the
 * wiring (with linear transformations), the inputs sent when they changed, getReal,
 * doStep, the output check and the recording, in the order of the master's own loop
 * (automaton/master.py, _Run.steps and _Passes), so the FMUs see the same values and
 * the trace is the same.
 *
 * The loop is specialised per diagram: components/fmi/loop.py writes its passes
 * (fmu_loop_shape.h: which block's output feeds which input slot, the order of the
 * calls, the recorded signals, the scheme) as straight-line code, and this file is
 * compiled with them, once per shape (cached; diagrams of one shape share a build).
 * What varies between runs of one shape (the FMUs' components and function pointers,
 * the buffers, the transformations' factors, the trace's arrays) is read from the
 * tables at the start of each call.
 *
 * blk, per block (evaluation order), WORDS words: component, fmi2SetReal, fmi2GetReal,
 * fmi2DoStep, the input value references, the input buffer (what the FMU was last
 * given), the number of inputs, the output value references, the output buffer, the
 * number of outputs, feedthrough, then the wired inputs' value references and buffer
 * and their number: once a block's inputs are sent, an unconnected input keeps its
 * value, and only the wired ones are sent again, in one fmi2SetReal, when one changed.
 * uval, per input slot: its value (the block's u). wlin, per slot: factor and offset of
 * its linear transformation. rec, per recorded signal, 5 words: destination array,
 * width, source block, offset in its output buffer, 1 when float32.
 * info (out): what failed (the return code), step, block, FMI status, samples
 * recorded in this call; and, kept up to date while the call runs for another thread
 * (the hang watcher's snapshot, components/fmi/loop.py): info[5] the samples recorded so
 * far (each whole before it counts), info[6] the block being called (-1: none). */
#include <math.h>
#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

#include "fmu_loop_args.h"

typedef int (*set_real_t)(void *, const unsigned int *, size_t, const double *);
typedef int (*get_real_t)(void *, const unsigned int *, size_t, double *);
typedef int (*do_step_t)(void *, double, double, int);

enum { OK = 0, SET_OUTPUT = 1, GET = 2, NOT_FINITE = 3, SET_STEP = 4, DO_STEP = 5 };
enum { COMP, SET, GETF, STEP, VR_IN, BUF_IN, N_IN, VR_OUT, BUF_OUT, N_OUT, FT, VR_W, BUF_W,
       N_W, WORDS };

#define PTR(type, j, word) ((type)(intptr_t)a->blk[(j) * WORDS + (word)])

/* what another thread may read while the call runs: the block called next (release:
 * every store before it, the sample's row, is visible first) */
#define CALLING(j) (atomic_thread_fence(memory_order_release), live[1] = (j))

static int fail(const struct k_fmu_steps_args *a, int code, int64_t k, int b, int status,
                int64_t recorded) {
    a->info[0] = code;
    a->info[1] = k;
    a->info[2] = b;
    a->info[3] = status;
    a->info[4] = recorded;
    return code;
}

/* The generated passes, macros of the locals below:
 * UNPACK: the blocks' words into locals (c<j> component, s<j>/g<j>/d<j> its functions,
 *   vi<j>/vo<j>/vw<j> value references, i<j>/o<j>/w<j> buffers, R<r> the trace arrays);
 * OUTPUT_PASS, CHECK, RECORDED (whether step k is recorded), RECORD, STEP_PASS;
 * ALL_SENT (every block's inputs are sent) and STEADY_OUTPUT_PASS, STEADY_STEP_PASS:
 * the passes once they are and k > 0 (no test of either). */
#include "fmu_loop_shape.h"

int k_fmu_steps(const struct k_fmu_steps_args *a) {
    int64_t row = a->row, recorded = 0;
    int64_t *sent = a->sent;
    double *uval = a->uval;
    const double *wlin = a->wlin;
    const int64_t k1 = a->k1, n_steps = a->n_steps, every = a->every;
    const double t0 = a->t0, h = a->h;
    volatile int64_t *live = (volatile int64_t *)(a->info + 5);
    int st;
    double x;
    int ch;
    (void)sent, (void)uval, (void)wlin, (void)n_steps, (void)every, (void)x, (void)ch;
    live[0] = 0, live[1] = -1;
    a->info[0] = OK;
    UNPACK
    if (a->step_first) {
        const int64_t k = a->k0 - 1;
        const double t = t0 + (double)k * h;
        STEP_PASS
    }
    int64_t k = a->k0;
    /* until every block's inputs are sent and the first step is made: the passes as
     * the master makes them; then without the tests that can no longer pass */
    for (;; k++) {
        if (k > 0 && ALL_SENT)
            break;
        OUTPUT_PASS
        CHECK
        if (RECORDED) {
            RECORD
            row++;
            recorded++;
            atomic_thread_fence(memory_order_release); /* the row first, then its count */
            live[0] = recorded;
        }
        if (k == k1)
            goto done;
        const double t = t0 + (double)k * h;
        STEP_PASS
    }
    for (;; k++) {
        STEADY_OUTPUT_PASS
        CHECK
        if (RECORDED) {
            RECORD
            row++;
            recorded++;
            atomic_thread_fence(memory_order_release);
            live[0] = recorded;
        }
        if (k == k1)
            break;
        const double t = t0 + (double)k * h;
        STEADY_STEP_PASS
    }
done:
    a->info[4] = recorded;
    live[1] = -1;
    return OK;
}
