/* One call of kernel.c's fmrac_update from Python without ctypes (controller/law/fuzzy_mrac).
 *
 * CompiledChannels.update copied r and y into the block through ctypes slices, called
 * fmrac_update through ctypes (0.5-1 us of argument conversion and libffi) and read u back
 * element by element. update() here does the same three things in one CPython call: r and y
 * into the block's r_in and y_in, the call, u_out into the caller's list. The kernel and its
 * block are kernel.py's (the addresses come from it, packed once); the results are the same
 * call's, so bit-identical (tests/unit/test_fuzzy_mrac_kernel.py).
 */

#include "native_seq.h"
#include <stdint.h>

#define N 6

typedef void (*update_fn)(int, int);

/* update(consts, r, y, u): consts = fmrac_update's address, r_in's, y_in's, u_out's (uint64)
 * and the block's two address halves (int64), as kernel.py packs them. */
static PyObject *update(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "update(consts, r, y, u)");
        return NULL;
    }
    if (!PyBytes_CheckExact(args[0]) || PyBytes_GET_SIZE(args[0]) != 6 * 8) {
        PyErr_SetString(PyExc_TypeError, "update's constants are 6 packed 64-bit words");
        return NULL;
    }
    const uint64_t *c = (const uint64_t *)PyBytes_AS_STRING(args[0]);
    double *r_in = (double *)(uintptr_t)c[1], *y_in = (double *)(uintptr_t)c[2];
    const double *u_out = (const double *)(uintptr_t)c[3];
    if (read_doubles(args[1], r_in, N) < 0 || read_doubles(args[2], y_in, N) < 0)
        return NULL;
    ((update_fn)(uintptr_t)c[0])((int)c[4], (int)c[5]);
    if (write_doubles(args[3], u_out, N) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* known(consts, r, v, a): consts = known_r_m's address, known_v_m_s's, known_a_m_s2's and
 * known's (uint64), as kernel.py packs them; the three copies, then the flag. */
static PyObject *known(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "known(consts, r, v, a)");
        return NULL;
    }
    if (!PyBytes_CheckExact(args[0]) || PyBytes_GET_SIZE(args[0]) != 4 * 8) {
        PyErr_SetString(PyExc_TypeError, "known's constants are 4 packed 64-bit words");
        return NULL;
    }
    const uint64_t *c = (const uint64_t *)PyBytes_AS_STRING(args[0]);
    for (int k = 0; k < 3; k++)
        if (read_doubles(args[1 + k], (double *)(uintptr_t)c[k], N) < 0)
            return NULL;
    *(double *)(uintptr_t)c[3] = 1.0;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"update", (PyCFunction)(void (*)(void))update, METH_FASTCALL,
     "update(consts, r, y, u): r, y in, one fmrac_update, u out"},
    {"known", (PyCFunction)(void (*)(void))known, METH_FASTCALL,
     "known(consts, r, v, a): the next update's reference and its exact derivatives"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "fmrac_call", NULL, -1, methods};

PyMODINIT_FUNC PyInit_fmrac_call(void) { return PyModule_Create(&module); }
