/* A macro step of a diagram as one native call (automaton.chain, design decision D33):
 * the blocks' compiled calls in evaluation order, with the copies that wire them and
 * the rows that record them, run one after the other with no Python between them.
 *
 * k_chain runs the ops start .. n-1: op i is the entry point fn[i] (a kernel's
 * int f(const struct *)) called with the struct at arg[i], after writing the step's
 * time t into the double at tptr[i] (when not 0). It returns the index of the first
 * op whose result is not ok[i] (its result in *code: the caller handles it in Python
 * and goes on with the next op), or n when every op went as expected. */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "chain_args.h"

typedef int (*entry_fn)(const void *);

int k_chain(const struct k_chain_args *a) {
    for (int i = a->start; i < a->n; i++) {
        if (a->tptr[i]) *(double *)(intptr_t)a->tptr[i] = a->t;
        const entry_fn f = (entry_fn)(intptr_t)a->fn[i];
        const int r = f((const void *)(intptr_t)a->arg[i]);
        if (r != a->ok[i]) {
            *a->code = r;
            return i;
        }
    }
    return a->n;
}

/* n copies, each a row of spec (src, dst, rows, width, ss, ds, rowbytes): rows rows of
 * width bytes from address src (rows ss bytes apart) to address dst, plus row[0] rowbytes
 * when rowbytes > 0 (rows ds bytes apart): the wires between blocks' buffers and the
 * recorded samples, each into its row of the trace. */
int k_copies(const struct k_copies_args *a) {
    for (int j = 0; j < a->n; j++) {
        const int64_t *c = a->spec + 7 * j;
        const char *src = (const char *)(intptr_t)c[0];
        char *dst = (char *)(intptr_t)c[1] + (c[6] > 0 ? a->row[0] * c[6] : 0);
        const int64_t rows = c[2], width = c[3], ss = c[4], ds = c[5];
        if (rows == 1 || (ss == width && ds == width)) {
            memcpy(dst, src, (size_t)(rows * width));
            continue;
        }
        if (width <= 64 && width % 8 == 0 && ss % 8 == 0 && ds % 8 == 0) {
            /* narrow rows (a column or three of an (N, k) array): word by word, inline;
             * a call of memcpy per 8 or 24 bytes cost more than the bytes themselves */
            const int64_t w = width / 8;
            for (int64_t r = 0; r < rows; r++)
                for (int64_t l = 0; l < w; l++)
                    memcpy(dst + r * ds + 8 * l, src + r * ss + 8 * l, 8);
            continue;
        }
        for (int64_t r = 0; r < rows; r++) memcpy(dst + r * ds, src + r * ss, (size_t)width);
    }
    return 0;
}

/* The recorded samples of a float32 trace: n copies as k_copies's (the same spec; width
 * the bytes of a source row of doubles, the target contiguous), each double rounded to
 * the nearest float as numpy's float64 -> float32 assignment rounds it. */
int k_narrow(const struct k_narrow_args *a) {
    for (int j = 0; j < a->n; j++) {
        const int64_t *c = a->spec + 7 * j;
        const char *src = (const char *)(intptr_t)c[0];
        float *dst = (float *)((char *)(intptr_t)c[1] + a->row[0] * c[6]);
        const int64_t rows = c[2], w = c[3] / 8, ss = c[4];
        for (int64_t r = 0; r < rows; r++) {
            const double *x = (const double *)(src + r * ss);
            for (int64_t l = 0; l < w; l++) dst[r * w + l] = (float)x[l];
        }
    }
    return 0;
}

/* Whether every double of the n buffers (buffer j: count[j] doubles at ptr[j]) is
 * finite: -1 if so, else the index of the first buffer holding a NaN or an inf (the
 * caller's precise check names the block, port and index). */
int k_finite(const struct k_finite_args *a) {
    for (int j = 0; j < a->n; j++) {
        const double *x = (const double *)(intptr_t)a->ptr[j];
        /* x * 0 is 0 for a finite x and NaN for NaN or inf: one sum, which vectorises
         * (no -ffast-math: the product is not folded away) */
        /* eight sums, so that the additions of one do not wait for those of another */
        double s[8] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
        const int64_t m = a->count[j];
        int64_t i = 0;
        for (; i + 8 <= m; i += 8)
            for (int l = 0; l < 8; l++) s[l] += x[i + l] * 0.0;
        for (; i < m; i++) s[0] += x[i] * 0.0;
        for (int l = 1; l < 8; l++) s[0] += s[l];
        if (s[0] != 0.0) return j;  /* NaN != 0 */
    }
    return -1;
}

/* Whether the counter *x is 0 (the op after a call that counts what its caller must
 * hear of, say the inputs a tube projected): returns 1 when it is not. */
int k_nonzero(const struct k_nonzero_args *a) { return a->x[0] != 0; }
