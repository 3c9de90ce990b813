/* The inverse kinematics of hal/kinematics.py (Kinematics.leg_outputs_into), in C.
 *
 * kinematics.py is the reference: each statement here is one of its statements with the same
 * operands in the same order, and cos, sin and sqrt are the C library's, as Python's math
 * module calls them, so with -ffp-contract=off (hal/native.py) the leg outputs are
 * bit-identical (tests/unit/test_kinematics_kernel.py). No allocation beyond the six floats
 * written into the caller's list.
 */

#include "native_seq.h"
#include <math.h>

#define N 6

/* leg_outputs(geometry, pose, out): p_n(q) (m) into out. geometry: bytes of 42 doubles,
 * per leg a'_n (x, y, z), b_n (x, y, z) and the mid-stroke length. */
static PyObject *leg_outputs(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "leg_outputs(geometry, pose, out)");
        return NULL;
    }
    const double *g = constants(args[0], 7 * N);
    double q[N], out[N];
    if (g == NULL || read_doubles(args[1], q, N) < 0)
        return NULL;
    const double x = q[0], y = q[1], z = q[2];
    const double cx = cos(q[3]), sx = sin(q[3]);
    const double cy = cos(q[4]), sy = sin(q[4]);
    const double cz = cos(q[5]), sz = sin(q[5]);
    const double r00 = cz * cy, r01 = cz * sy * sx - sz * cx, r02 = cz * sy * cx + sz * sx;
    const double r10 = sz * cy, r11 = sz * sy * sx + cz * cx, r12 = sz * sy * cx - cz * sx;
    const double r20 = -sy, r21 = cy * sx, r22 = cy * cx;
    for (int n = 0; n < N; n++, g += 7) {
        const double ax = g[0], ay = g[1], az = g[2], bx = g[3], by = g[4], bz = g[5];
        const double lx = r00 * ax + r01 * ay + r02 * az + x - bx;
        const double ly = r10 * ax + r11 * ay + r12 * az + y - by;
        const double lz = r20 * ax + r21 * ay + r22 * az + z - bz;
        out[n] = sqrt(lx * lx + ly * ly + lz * lz) - g[6];
    }
    if (write_doubles(args[2], out, N) < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"leg_outputs", (PyCFunction)(void (*)(void))leg_outputs, METH_FASTCALL,
     "leg_outputs(geometry, pose, out): the leg outputs p_n(q) (m) into out"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "kinematics_kernel", NULL, -1, methods};

PyMODINIT_FUNC PyInit_kinematics_kernel(void) { return PyModule_Create(&module); }
