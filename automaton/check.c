/* The master's output check in one call (automaton.master._OutputCheck, whose numpy
 * test is the reference and the fallback). Called through ctypes.PyDLL, so it runs
 * holding the GIL and may use the Python C API.
 *
 * ports: a list of 2-tuples (dict y, key); dims: per port its ndim then its shape,
 * flattened (int64). Each y[key] must expose a buffer of native doubles of that ndim
 * and shape holding finite numbers only (any strides). Returns the index of the
 * first port that fails (missing, not such a buffer, another shape, a NaN or an inf),
 * or -1 when all pass; the caller then names what failed. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "check_args.h"

static int finite_nd(const char *p, int ndim, const Py_ssize_t *shape,
                     const Py_ssize_t *strides) {
    if (ndim == 0) return isfinite(*(const double *)p);
    if (ndim == 1) {
        for (Py_ssize_t i = 0; i < shape[0]; i++)
            if (!isfinite(*(const double *)(p + i * strides[0]))) return 0;
        return 1;
    }
    for (Py_ssize_t i = 0; i < shape[0]; i++)
        if (!finite_nd(p + i * strides[0], ndim - 1, shape + 1, strides + 1)) return 0;
    return 1;
}

static int is_double(const char *f) {
    if (!f) return 0;
    if (*f == '<' || *f == '=' || *f == '@') f++;  /* native order on the machines we run */
    return strcmp(f, "d") == 0;
}

/* The entry point: its fields by name (check_args.h, generated from
 * automaton.master.CHECK_OUTPUTS). */
int k_check_outputs(const struct k_check_outputs_args *arg) {
    const Py_ssize_t n = PyList_GET_SIZE(arg->ports);
    const int64_t *d = arg->dims;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *pair = PyList_GET_ITEM(arg->ports, i);
        PyObject *v = PyDict_GetItemWithError(PyTuple_GET_ITEM(pair, 0),
                                              PyTuple_GET_ITEM(pair, 1));  /* borrowed */
        const int ndim = (int)*d++;
        const int64_t *shape = d;
        d += ndim;
        Py_buffer b;
        if (!v || PyObject_GetBuffer(v, &b, PyBUF_RECORDS_RO) < 0) {
            PyErr_Clear();
            return (int)i;
        }
        int bad = b.ndim != ndim || b.itemsize != 8 || !is_double(b.format);
        for (int k = 0; !bad && k < ndim; k++) bad = b.shape[k] != shape[k];
        if (!bad) bad = !finite_nd((const char *)b.buf, ndim, b.shape, b.strides);
        PyBuffer_Release(&b);
        if (bad) return (int)i;
    }
    return -1;
}
