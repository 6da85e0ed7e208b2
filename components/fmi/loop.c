/* The master's macro steps for a diagram of FMI 2.0 co-simulation FMUs, in C: the
 * wiring (with linear transformations), the inputs sent when they changed, getReal,
 * doStep, the output check and the recording, in the order of the master's own loop
 * (automaton/master.py, _Run.steps and _Passes), so the FMUs see the same calls with
 * the same values and the trace is the same. components/fmi/loop.py builds the tables.
 *
 * blk, per block (evaluation order), 11 words: component, fmi2SetReal, fmi2GetReal,
 * fmi2DoStep, the input value references, the input buffer (what the FMU was last
 * given), the number of inputs, the output value references, the output buffer, the
 * number of outputs, feedthrough.
 * in_at[b] .. in_at[b + 1]: block b's input slots; per slot, wsrc: source block (-1:
 * none, the value held in uval), offset in its output buffer, 1 for a linear
 * transformation (wlin: factor, offset), the slot's place in the input buffer.
 * rec, per recorded signal, 5 words: destination buffer, width, source block, offset
 * in its output buffer, 1 when the destination is float32.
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
enum { COMP, SET, GETF, STEP, VR_IN, BUF_IN, N_IN, VR_OUT, BUF_OUT, N_OUT, FT, WORDS };
#define MAX_BLOCKS 64
#define MAX_RECORDS 512

/* one input slot, unpacked once per call: its source (NULL: the value is held in
 * uval), the linear transformation, where the FMU's value is kept */
typedef struct {
    const double *src;
    double *slot, *held;
    double a, b;
    int lin;
} Slot;

#define MAX_SLOTS 1024

/* one block's words, unpacked once per call */
typedef struct {
    void *comp;
    set_real_t set;
    get_real_t get;
    do_step_t step;
    const unsigned int *vr_in, *vr_out;
    double *in, *out;
    int64_t n_in, n_out, lo, hi;  /* lo .. hi: its input slots */
    int ft;
} Blk;

typedef struct {
    Blk b[MAX_BLOCKS];
    Slot s[MAX_SLOTS];
    int nb, gs;
    int64_t *sent;
    volatile int64_t *live;  /* info + 5: samples so far, the block being called */
} Loop;

/* what another thread may read while the call runs: the block called next (release:
 * every store before it, the sample's row, is visible first) */
static inline void calling(Loop *L, int64_t j) {
    atomic_thread_fence(memory_order_release);
    L->live[1] = j;
}

/* block j's inputs: wired from their sources (``wire``) or as held, and sent when one
 * changed since they were last sent (all of them after a new instance), in one
 * fmi2SetReal of the whole group, as the block's _push_inputs does */
static int push(Loop *L, int j, int wire) {
    const Blk *b = &L->b[j];
    if (b->n_in == 0)
        return 0;
    int same = L->sent[j] != 0;
    /* the slots are in the block's order; once sent, a held value (an unconnected input)
     * equals what the FMU has until the next new instance: only the wired ones are
     * compared then */
    for (int64_t i = b->lo; i < b->hi; i++) {
        Slot *s = &L->s[i];
        if (same && !s->src)
            continue;
        double x;
        if (wire && s->src) {
            x = *s->src;
            if (s->lin)
                x = x * s->a + s->b;
            *s->held = x;
        } else {
            x = *s->held;
        }
        if (x != *s->slot) {
            *s->slot = x;
            same = 0;
        }
    }
    if (same)
        return 0;
    calling(L, j);
    int status = b->set(b->comp, b->vr_in, (size_t)b->n_in, b->in);
    if (status <= 1)
        L->sent[j] = 1;
    return status;
}

static int fail(const struct k_fmu_steps_args *a, int code, int64_t k, int b, int status,
                int64_t recorded) {
    a->info[0] = code;
    a->info[1] = k;
    a->info[2] = b;
    a->info[3] = status;
    a->info[4] = recorded;
    return code;
}

/* the step pass of step k: each block's inputs wired and sent, and the step. Under
 * Gauss-Seidel a feedthrough block's were wired and sent in the output pass and have
 * not changed since (the master's second push finds them sent). */
static int step_pass(Loop *L, double t, double h, int *block, int *status) {
    for (int j = 0; j < L->nb; j++) {
        const Blk *b = &L->b[j];
        if (!(L->gs && b->ft)) {
            int s = push(L, j, 1);
            if (s > 1) {
                *block = j, *status = s;
                return SET_STEP;
            }
        }
        calling(L, j);
        int s = b->step(b->comp, t, h, 1);
        if (s > 1) {
            *block = j, *status = s;
            return DO_STEP;
        }
    }
    return OK;
}

int k_fmu_steps(const struct k_fmu_steps_args *a) {
    int64_t row = a->row, recorded = 0;
    int block = 0, status = 0, code;
    Loop L;  /* on the stack: each call (and thread) its own */
    int64_t nslots = a->nb > 0 ? a->in_at[a->nb] : 0;
    if (a->nb > MAX_BLOCKS || a->nb < 0 || nslots > MAX_SLOTS || a->nrec > MAX_RECORDS)
        return -1;
    L.nb = a->nb, L.gs = a->gs, L.sent = a->sent;
    L.live = (volatile int64_t *)(a->info + 5);
    L.live[0] = 0, L.live[1] = -1;
    for (int j = 0; j < a->nb; j++) {
        const int64_t *w = a->blk + j * WORDS;
        Blk *b = &L.b[j];
        b->comp = (void *)(intptr_t)w[COMP];
        b->set = (set_real_t)(intptr_t)w[SET];
        b->get = (get_real_t)(intptr_t)w[GETF];
        b->step = (do_step_t)(intptr_t)w[STEP];
        b->vr_in = (const unsigned int *)(intptr_t)w[VR_IN];
        b->in = (double *)(intptr_t)w[BUF_IN];
        b->n_in = w[N_IN];
        b->vr_out = (const unsigned int *)(intptr_t)w[VR_OUT];
        b->out = (double *)(intptr_t)w[BUF_OUT];
        b->n_out = w[N_OUT];
        b->ft = (int)w[FT];
        b->lo = a->in_at[j];
        b->hi = a->in_at[j + 1];
    }
    for (int j = 0; j < a->nb; j++) {
        for (int64_t i = L.b[j].lo; i < L.b[j].hi; i++) {
            const int64_t *w = a->wsrc + 4 * i;
            Slot *s = &L.s[i];
            s->src = w[0] < 0 ? NULL : L.b[w[0]].out + w[1];
            s->lin = (int)w[2] > 0;
            s->a = a->wlin[2 * i];
            s->b = a->wlin[2 * i + 1];
            s->slot = L.b[j].in + w[3];
            s->held = a->uval + i;
        }
    }
    /* the recorded signals unpacked: where each comes from, where it goes; the scalar
     * float64 ones (most) apart, one load and one store each */
    struct { const double *src; char *dst; int64_t w, f32; } rec[MAX_RECORDS];
    const double *one_src[MAX_RECORDS];
    double *one_dst[MAX_RECORDS];
    const int64_t every = a->every, n_steps = a->n_steps;
    int64_t nrec = 0, none = 0;
    for (int64_t r = 0; r < a->nrec; r++) {
        const int64_t *e = a->rec + 5 * r;
        const double *src = L.b[e[2]].out + e[3];
        if (e[1] == 1 && !e[4]) {
            one_src[none] = src;
            one_dst[none++] = (double *)(intptr_t)e[0];
            continue;
        }
        rec[nrec].src = src;
        rec[nrec].dst = (char *)(intptr_t)e[0];
        rec[nrec].w = e[1];
        rec[nrec++].f32 = e[4];
    }
    const double t0 = a->t0, h = a->h;
    a->info[0] = OK;
    if (a->step_first) {
        code = step_pass(&L, t0 + (double)(a->k0 - 1) * h, h, &block, &status);
        if (code)
            return fail(a, code, a->k0 - 1, block, status, 0);
    }
    for (int64_t k = a->k0; k <= a->k1; k++) {
        for (int j = 0; j < L.nb; j++) {  /* the output pass */
            const Blk *b = &L.b[j];
            /* a feedthrough block's inputs: wired now (Gauss-Seidel) or as the step pass
             * left them (Jacobi: already sent, but before the first step) */
            if (b->ft && (L.gs || k == 0)) {
                int s = push(&L, j, L.gs);
                if (s > 1)
                    return fail(a, SET_OUTPUT, k, j, s, recorded);
            }
            if (b->n_out) {
                calling(&L, j);
                int s = b->get(b->comp, b->vr_out, (size_t)b->n_out, b->out);
                if (s > 1)
                    return fail(a, GET, k, j, s, recorded);
            }
        }
        if (a->check) {  /* 0 * x is 0 for every finite x, NaN for inf and NaN */
            double zero = 0.0;
            for (int j = 0; j < L.nb; j++) {
                const double *y = L.b[j].out;
                for (int64_t i = 0; i < L.b[j].n_out; i++)
                    zero += 0.0 * y[i];
            }
            if (zero != 0.0) {
                for (int j = 0; j < L.nb; j++)
                    for (int64_t i = 0; i < L.b[j].n_out; i++)
                        if (!isfinite(L.b[j].out[i]))
                            return fail(a, NOT_FINITE, k, j, 0, recorded);
            }
        }
        if (every == 1 || k % every == 0 || k == n_steps) {
            for (int64_t r = 0; r < none; r++)
                one_dst[r][row] = *one_src[r];
            for (int64_t r = 0; r < nrec; r++) {
                const double *src = rec[r].src;
                int64_t w = rec[r].w;
                if (rec[r].f32) {
                    float *dst = (float *)rec[r].dst + row * w;
                    for (int64_t i = 0; i < w; i++)
                        dst[i] = (float)src[i];
                } else {
                    double *dst = (double *)rec[r].dst + row * w;
                    for (int64_t i = 0; i < w; i++)
                        dst[i] = src[i];
                }
            }
            row++;
            recorded++;
            atomic_thread_fence(memory_order_release);  /* the row first, then its count */
            L.live[0] = recorded;
        }
        if (k == a->k1)
            break;
        code = step_pass(&L, t0 + (double)k * h, h, &block, &status);
        if (code)
            return fail(a, code, k, block, status, recorded);
    }
    a->info[4] = recorded;
    L.live[1] = -1;
    return OK;
}
