/* ReferenceShaper.step of controller/loop/shaper.py, in C.
 *
 * shaper.py is the reference and the documentation: the statements here are its step's, with
 * the same operands in the same order and sqrt the C library's, as math.sqrt calls it, built
 * with -ffp-contract=off (hal/native.py), so x, v and the output are bit-identical
 * (tests/unit/test_shaper_kernel.py). int() of a NaN or an infinite tick count raises
 * ValueError / OverflowError as Python's does, with the legs before it stepped. The state is the
 * shaper's own lists, read and written in place, so either form can take over at any tick.
 */

#include "native_seq.h"
#include <math.h>

#define N 6
#define ARRIVE_M 1e-6

/* step(consts, x, v, goal, out): one tick. consts: dt, dv, k, up, down, inv_tau. */
static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "step(consts, x, v, goal, out)");
        return NULL;
    }
    const double *c = constants(args[0], 6);
    double x[N], v[N], goal[N];
    if (c == NULL || read_doubles(args[1], x, N) < 0 || read_doubles(args[2], v, N) < 0
        || read_doubles(args[3], goal, N) < 0)
        return NULL;
    const double dt = c[0], dv = c[1], k = c[2], up = c[3], down = c[4], inv_tau = c[5];
    int bad = N;
    for (int n = 0; n < N; n++) {
        double e = goal[n] - x[n];
        double d = e >= 0.0 ? e : -e;
        double ticks = 0.5 * (sqrt(1.0 + k * d) - 1.0);
        if (!isfinite(ticks)) { /* Python's int() raises here, legs before n done */
            bad = n;
            PyErr_SetString(isnan(ticks) ? PyExc_ValueError : PyExc_OverflowError,
                            isnan(ticks) ? "cannot convert float NaN to integer"
                                         : "cannot convert float infinity to integer");
            break;
        }
        double m = trunc(ticks); /* int(): whole, exact as a double below 2**53 */
        double want = d / (dt * (m + 1.0)) + 0.5 * dv * m;
        int arrive = m == 0.0;
        if (inv_tau != 0.0 && d > ARRIVE_M && d * inv_tau < want)
            want = d * inv_tau, arrive = 0;
        if (e < 0.0)
            want = -want;
        if (want > up || want < down)
            want = want > up ? up : down, arrive = 0;
        double vn = v[n];
        double change = want - vn;
        if (-dv <= change && change <= dv) {
            v[n] = want;
            x[n] = arrive ? goal[n] : x[n] + want * dt;
        } else {
            vn += change > 0.0 ? dv : -dv;
            v[n] = vn;
            x[n] += vn * dt;
        }
    }
    if (bad < N) {
        PyObject *type, *value, *trace;
        PyErr_Fetch(&type, &value, &trace);
        if (write_doubles(args[1], x, N) == 0 && write_doubles(args[2], v, N) == 0)
            for (int n = 0; n < bad; n++) {
                PyObject *item = PyFloat_FromDouble(x[n]);
                int failed = item == NULL || PySequence_SetItem(args[4], n, item) < 0;
                Py_XDECREF(item);
                if (failed)
                    break;
            }
        PyErr_Restore(type, value, trace);
        return NULL;
    }
    if (write_doubles(args[1], x, N) < 0 || write_doubles(args[2], v, N) < 0
        || write_doubles(args[4], x, N) < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL,
     "step(consts, x, v, goal, out): ReferenceShaper.step"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "shaper_kernel", NULL, -1, methods};

PyMODINIT_FUNC PyInit_shaper_kernel(void) { return PyModule_Create(&module); }
