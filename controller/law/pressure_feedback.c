/* PressureFeedback.apply of controller/law/pressure_feedback.py, in C.
 *
 * pressure_feedback.py is the reference and the documentation: the statements here are its
 * apply's and _stiffness's, with the same operands in the same order, built with
 * -ffp-contract=off (hal/native.py), so the commands and the high-pass state are
 * bit-identical (tests/unit/test_pressure_feedback_kernel.py). The state is the object's own
 * lists, read and written in place.
 */

#include "native_seq.h"

#define N 6

/* apply(consts, primed, pressures, u, y, last, hp): consts: a1, a2, gain, alpha, k0,
 * half_stroke, dead_volume. y None: no scheduling. */
static PyObject *apply(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "apply(consts, primed, pressures, u, y, last, hp)");
        return NULL;
    }
    const double *c = constants(args[0], 7);
    int primed = PyObject_IsTrue(args[1]);
    double p[2 * N], u[N], y[N], last[N], hp[N];
    int scheduled = args[4] != Py_None;
    if (c == NULL || primed < 0 || read_doubles(args[2], p, 2 * N) < 0
        || read_doubles(args[3], u, N) < 0 || (scheduled && read_doubles(args[4], y, N) < 0)
        || read_doubles(args[5], last, N) < 0 || read_doubles(args[6], hp, N) < 0)
        return NULL;
    const double a1 = c[0], a2 = c[1], gain = c[2], alpha = c[3], k0 = c[4], lim = c[5];
    const double v0 = c[6];
    for (int n = 0; n < N; n++) {
        double f = a1 * p[n] - a2 * p[N + n];
        double h = primed ? alpha * (hp[n] + f - last[n]) : 0.0;
        hp[n] = h, last[n] = f;
        if (k0 > 0.0 && scheduled) {
            double yn = y[n];
            double yc = yn > lim ? lim : (yn < -lim ? -lim : yn);
            double k = a1 * a1 / (v0 + a1 * (lim + yc)) + a2 * a2 / (v0 + a2 * (lim - yc));
            u[n] -= gain * h * k0 / k;
        } else
            u[n] -= gain * h;
    }
    if (write_doubles(args[3], u, N) < 0 || write_doubles(args[5], last, N) < 0
        || write_doubles(args[6], hp, N) < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"apply", (PyCFunction)(void (*)(void))apply, METH_FASTCALL,
     "apply(consts, primed, pressures, u, y, last, hp): PressureFeedback.apply"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "pressure_feedback_kernel", NULL, -1,
                                    methods};

PyMODINIT_FUNC PyInit_pressure_feedback_kernel(void) { return PyModule_Create(&module); }
