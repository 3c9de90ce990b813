/* The end of a tick into the shared region (controller/ipc/region.py, stats.py), in C.
 *
 * region.py's Shared.publish_tick (the telemetry row) and stats.py's Stats.record_tick (the
 * stage and compute histograms) are the reference and the fallback without gcc: each
 * function here writes the same words, in the same places, as those methods' Python
 * statements (tests/unit/test_publish_kernel.py). The layout constants are the Python
 * modules': kernel.py checks them against this module's own at load and refuses a mismatch.
 * A buffer is held only for the call, so the region can be closed between ticks.
 */

#include "native_seq.h"

#define N 6
#define N_COLUMNS 85
#define COL_R 7
#define COL_ADAPT 31
#define COL_TRUE_STROKE 73
#define N_STAGES 9
#define STAGE_SUM 8
#define STAGE_MAX (STAGE_SUM + N_STAGES)
#define WAKE (STAGE_MAX + N_STAGES)
#define WAKE_BINS 2001
#define COMPUTE (WAKE + WAKE_BINS)
#define COMPUTE_BINS 2001
#define STAGE_HIST (COMPUTE + COMPUTE_BINS)
#define STAGE_BINS 501
#define TICKS 0
#define COMPUTE_MAX_NS 4

#define ARGS(count, usage)                                                                 \
    if (nargs != (count)) {                                                                \
        PyErr_SetString(PyExc_TypeError, usage);                                           \
        return NULL;                                                                       \
    }

/* A writable C-contiguous buffer of at least n items of itemsize bytes, format f. */
static int writable(PyObject *obj, Py_buffer *view, Py_ssize_t n, Py_ssize_t itemsize,
                    char f) {
    if (PyObject_GetBuffer(obj, view, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return -1;
    const char *fmt = view->format ? view->format : "B";
    if (fmt[0] == '@' || fmt[0] == '=' || fmt[0] == '<')
        fmt++;
    if (view->itemsize != itemsize || fmt[0] != f || fmt[1] != 0 || view->len < n * itemsize) {
        PyBuffer_Release(view);
        PyErr_SetString(PyExc_ValueError, "a kernel's buffer has the wrong type or size");
        return -1;
    }
    return 0;
}

/* row(tel, slot, t, tick, state, fault, motion, wake, compute, r, y, ym, u, adapt, stroke,
 * force): the telemetry row of one tick into row ``slot`` of tel (the ring, doubles). */
static PyObject *row(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(16, "row(tel, slot, t, tick, state, fault, motion, wake, compute, r, y, ym, u, "
             "adapt, stroke, force)");
    double out[N_COLUMNS];
    Py_ssize_t slot = PyLong_AsSsize_t(args[1]);
    if (slot == -1 && PyErr_Occurred())
        return NULL;
    for (int k = 0; k < COL_R; k++) {
        out[k] = PyFloat_AsDouble(args[2 + k]);
        if (out[k] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    if (read_doubles(args[9], out + COL_R, N) < 0 || read_doubles(args[10], out + COL_R + N, N) < 0
        || read_doubles(args[11], out + COL_R + 2 * N, N) < 0
        || read_doubles(args[12], out + COL_R + 3 * N, N) < 0
        || read_doubles(args[13], out + COL_ADAPT, COL_TRUE_STROKE - COL_ADAPT) < 0
        || read_doubles(args[14], out + COL_TRUE_STROKE, N) < 0
        || read_doubles(args[15], out + COL_TRUE_STROKE + N, N) < 0)
        return NULL;
    Py_buffer view;
    if (slot < 0 || writable(args[0], &view, (slot + 1) * N_COLUMNS, 8, 'd') < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_IndexError, "a telemetry slot outside the ring");
        return NULL;
    }
    memcpy((double *)view.buf + slot * N_COLUMNS, out, sizeof out);
    PyBuffer_Release(&view);
    Py_RETURN_NONE;
}

/* Python's a // b for b > 0. */
static long long floor_div(long long a, long long b) {
    long long q = a / b;
    return (a % b != 0 && a < 0) ? q - 1 : q;
}

/* record_tick(words, stamps, plant): Stats.record_tick into the stats block (int64 words). */
static PyObject *record_tick(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(3, "record_tick(words, stamps, plant)");
    long stamps[N_STAGES + 1];
    long long plant = PyLong_AsLongLong(args[2]);
    if ((plant == -1 && PyErr_Occurred()) || read_longs(args[1], stamps, N_STAGES + 1) < 0)
        return NULL;
    Py_buffer view;
    if (writable(args[0], &view, STAGE_HIST + N_STAGES * STAGE_BINS, 8, 'q') < 0)
        return NULL;
    long long *mv = (long long *)view.buf;
    mv[TICKS] += 1;
    long long prev = stamps[0];
    for (int k = 0; k < N_STAGES; k++) {
        long long now = stamps[k + 1], dt = now - prev;
        prev = now;
        mv[STAGE_SUM + k] += dt;
        if (dt > mv[STAGE_MAX + k])
            mv[STAGE_MAX + k] = dt;
        long long us = floor_div(dt, 1000);
        mv[STAGE_HIST + k * STAGE_BINS + (us < 0 ? 0 : (us < STAGE_BINS ? us : STAGE_BINS - 1))] += 1;
    }
    long long compute = prev - stamps[0] - plant, us = floor_div(compute, 1000);
    mv[COMPUTE + (0 <= us && us < COMPUTE_BINS ? us : COMPUTE_BINS - 1)] += 1;
    if (compute > mv[COMPUTE_MAX_NS])
        mv[COMPUTE_MAX_NS] = compute;
    PyBuffer_Release(&view);
    Py_RETURN_NONE;
}

#define METHOD(name, doc) {#name, (PyCFunction)(void (*)(void))name, METH_FASTCALL, doc}

static PyMethodDef methods[] = {
    METHOD(row, "Shared.publish_tick's telemetry row"),
    METHOD(record_tick, "Stats.record_tick"),
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "publish_kernel", NULL, -1, methods};

PyMODINIT_FUNC PyInit_publish_kernel(void) {
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    const struct { const char *name; long value; } layout[] = {
        {"N_COLUMNS", N_COLUMNS}, {"COL_R", COL_R}, {"COL_ADAPT", COL_ADAPT},
        {"COL_TRUE_STROKE", COL_TRUE_STROKE}, {"N_STAGES", N_STAGES},
        {"STAGE_SUM", STAGE_SUM}, {"STAGE_MAX", STAGE_MAX}, {"WAKE", WAKE},
        {"WAKE_BINS", WAKE_BINS}, {"COMPUTE", COMPUTE}, {"COMPUTE_BINS", COMPUTE_BINS},
        {"STAGE_HIST", STAGE_HIST}, {"STAGE_BINS", STAGE_BINS}, {"TICKS", TICKS},
        {"COMPUTE_MAX_NS", COMPUTE_MAX_NS},
    };
    for (size_t k = 0; k < sizeof layout / sizeof layout[0]; k++)
        if (PyModule_AddIntConstant(m, layout[k].name, layout[k].value) < 0) {
            Py_DECREF(m);
            return NULL;
        }
    return m;
}
