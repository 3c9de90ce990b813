/* One coupled step of hal/sim/platform.py (Platform.step, after legs.prepare), in C.
 *
 * platform.py is the reference: each statement here is one of its statements (_geometry,
 * _assemble, hal/sim/linalg.py's symv, sub_jtdj and spd_solve, the leg loop of step,
 * _advance_pose) with the same operands in the same order, and sqrt, sin and cos are the C
 * library's, as Python's math module calls them, so with -ffp-contract=off (hal/native.py)
 * the platform's state is bit-identical (tests/unit/test_sim_platform_kernel.py). The 6x6
 * work stays on the stack; nothing is allocated beyond the floats written into the caller's
 * lists, as the Python statements `out[n] = x` make them.
 */

#include "native_seq.h"
#include <math.h>

#define N 6
#define N_CONSTANTS 62

/* The constants, packed once by Platform.__init__ (62 doubles). */
enum {
    K_H = 0,       /* the period h (s) */
    K_GAIN = 1,    /* _DRIFT_GAIN / h */
    K_MASS = 2,    /* m (kg) */
    K_COM = 3,     /* the centre of mass, platform frame (3) */
    K_INERTIA = 6, /* the principal inertias (3) */
    K_GRAVITY = 9, /* g, or zeros with the static load at the pose (3) */
    K_SHARE = 12,  /* Mt - m_leg (kg) */
    K_RIGID = 13,  /* b of a leg held rigid */
    K_F0 = 14,     /* the static leg forces f0, or zeros (6) */
    K_JOINTS = 20, /* a'_n, platform frame (6 x 3) */
    K_BASE = 38,   /* b_n, base frame (6 x 3) */
    K_MID = 56,    /* the mid-stroke lengths (6) */
};

/* step(constants, position, rotation, twist, y, v, v_free, dv_df, external, loads, dynamic,
 * total, drift): the platform one period on; position (3), rotation (9) and twist (6) in
 * place, the leg loads, dynamic forces, totals and drifts (6 each) written. */
static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 13) {
        PyErr_SetString(PyExc_TypeError, "step(constants, position, rotation, twist, y, v, "
                                         "v_free, dv_df, external, loads, dynamic, total, drift)");
        return NULL;
    }
    const double *k = constants(args[0], N_CONSTANTS);
    double pos[3], rot[9], tw[N], strokes[N], v_old[N], v_free[N], dv_df[N], ext[N];
    if (k == NULL || read_doubles(args[1], pos, 3) < 0 || read_doubles(args[2], rot, 9) < 0
        || read_doubles(args[3], tw, N) < 0 || read_doubles(args[4], strokes, N) < 0
        || read_doubles(args[5], v_old, N) < 0 || read_doubles(args[6], v_free, N) < 0
        || read_doubles(args[7], dv_df, N) < 0 || read_doubles(args[8], ext, N) < 0)
        return NULL;
    const double h = k[K_H];
    double jac[N][N], g[N], drifts[N], a[36] = {0.0}, rhs[N], d[N];
    double loads[N], dynamic[N], total[N];

    /* _geometry */
    {
        const double r00 = rot[0], r01 = rot[1], r02 = rot[2], r10 = rot[3], r11 = rot[4],
                     r12 = rot[5], r20 = rot[6], r21 = rot[7], r22 = rot[8];
        const double x = pos[0], y = pos[1], z = pos[2];
        const double vx = tw[0], vy = tw[1], vz = tw[2], wx = tw[3], wy = tw[4], wz = tw[5];
        const double gain = k[K_GAIN];
        for (int n = 0; n < N; n++) {
            const double ax = k[K_JOINTS + 3 * n], ay = k[K_JOINTS + 3 * n + 1],
                         az = k[K_JOINTS + 3 * n + 2];
            const double px = r00 * ax + r01 * ay + r02 * az;
            const double py = r10 * ax + r11 * ay + r12 * az;
            const double pz = r20 * ax + r21 * ay + r22 * az;
            const double bx = k[K_BASE + 3 * n], by = k[K_BASE + 3 * n + 1],
                         bz = k[K_BASE + 3 * n + 2];
            const double lx = x + px - bx, ly = y + py - by, lz = z + pz - bz;
            const double length = sqrt(lx * lx + ly * ly + lz * lz);
            const double ux = lx / length, uy = ly / length, uz = lz / length;
            double *row = jac[n];
            row[0] = ux, row[1] = uy, row[2] = uz;
            row[3] = py * uz - pz * uy, row[4] = pz * ux - px * uz, row[5] = px * uy - py * ux;
            const double cx = wy * pz - wz * py, cy = wz * px - wx * pz, cz = wx * py - wy * px;
            const double ax_ = vx + cx, ay_ = vy + cy, az_ = vz + cz;
            const double along = ux * ax_ + uy * ay_ + uz * az_;
            const double across = (ax_ * ax_ + ay_ * ay_ + az_ * az_ - along * along) / length;
            const double cen = ux * (wy * cz - wz * cy) + uy * (wz * cx - wx * cz)
                               + uz * (wx * cy - wy * cx);
            const double drift = strokes[n] - (length - k[K_MID + n]);
            drifts[n] = drift;
            g[n] = h * (across + cen) - gain * drift;
        }
    }

    /* _assemble */
    {
        const double inv_h = 1.0 / h, m = k[K_MASS];
        const double r00 = rot[0], r01 = rot[1], r02 = rot[2], r10 = rot[3], r11 = rot[4],
                     r12 = rot[5], r20 = rot[6], r21 = rot[7], r22 = rot[8];
        const double lx = k[K_COM], ly = k[K_COM + 1], lz = k[K_COM + 2];
        const double ia = k[K_INERTIA], ib = k[K_INERTIA + 1], ic = k[K_INERTIA + 2];
        const double cx = r00 * lx + r01 * ly + r02 * lz;
        const double cy = r10 * lx + r11 * ly + r12 * lz;
        const double cz = r20 * lx + r21 * ly + r22 * lz;
        const double i00 = ia * r00 * r00 + ib * r01 * r01 + ic * r02 * r02;
        const double i11 = ia * r10 * r10 + ib * r11 * r11 + ic * r12 * r12;
        const double i22 = ia * r20 * r20 + ib * r21 * r21 + ic * r22 * r22;
        const double i10 = ia * r10 * r00 + ib * r11 * r01 + ic * r12 * r02;
        const double i20 = ia * r20 * r00 + ib * r21 * r01 + ic * r22 * r02;
        const double i21 = ia * r20 * r10 + ib * r21 * r11 + ic * r22 * r12;
        const double mh = m * inv_h;
        const double cc = cx * cx + cy * cy + cz * cz;
        a[0] = a[7] = a[14] = mh;
        a[6] = a[12] = a[13] = 0.0;
        a[18] = 0.0, a[19] = -mh * cz, a[20] = mh * cy;
        a[24] = mh * cz, a[25] = 0.0, a[26] = -mh * cx;
        a[30] = -mh * cy, a[31] = mh * cx, a[32] = 0.0;
        a[21] = (i00 + m * (cc - cx * cx)) * inv_h;
        a[27] = (i10 - m * cy * cx) * inv_h;
        a[28] = (i11 + m * (cc - cy * cy)) * inv_h;
        a[33] = (i20 - m * cz * cx) * inv_h;
        a[34] = (i21 - m * cz * cy) * inv_h;
        a[35] = (i22 + m * (cc - cz * cz)) * inv_h;
        /* symv(a, nu, rhs): lower triangle, a[6·max(i, j) + min(i, j)] */
        for (int i = 0; i < N; i++) {
            double s = a[N * i] * tw[0];
            for (int j = 1; j < N; j++)
                s = s + a[i >= j ? N * i + j : N * j + i] * tw[j];
            rhs[i] = s;
        }
        const double wx = tw[3], wy = tw[4], wz = tw[5];
        const double ux = wy * cz - wz * cy, uy = wz * cx - wx * cz, uz = wx * cy - wy * cx;
        const double px = wy * uz - wz * uy, py = wz * ux - wx * uz, pz = wx * uy - wy * ux;
        const double jx = i00 * wx + i10 * wy + i20 * wz;
        const double jy = i10 * wx + i11 * wy + i21 * wz;
        const double jz = i20 * wx + i21 * wy + i22 * wz;
        const double gx = k[K_GRAVITY], gy = k[K_GRAVITY + 1], gz = k[K_GRAVITY + 2];
        const double fx = m * (gx - px), fy = m * (gy - py), fz = m * (gz - pz);
        rhs[0] += fx;
        rhs[1] += fy;
        rhs[2] += fz;
        rhs[3] += cy * fz - cz * fy - (wy * jz - wz * jy);
        rhs[4] += cz * fx - cx * fz - (wz * jx - wx * jz);
        rhs[5] += cx * fy - cy * fx - (wx * jy - wy * jx);
        const double share_h = k[K_SHARE] * inv_h, rigid_b = k[K_RIGID];
        for (int n = 0; n < N; n++) {
            double b = dv_df[n];
            const double vf = v_free[n] + b * ext[n];
            if (b == 0.0)
                b = rigid_b;
            d[n] = 1.0 / b + share_h;
            const double e = (g[n] - vf) / b + share_h * (g[n] - v_old[n]) + k[K_F0 + n];
            const double *row = jac[n];
            for (int i = 0; i < N; i++)
                rhs[i] += row[i] * e;
        }
        /* sub_jtdj(a, jac, d) */
        double s[N][N];
        for (int i = 0; i < N; i++)
            for (int j = 0; j <= i; j++)
                s[i][j] = 0.0;
        for (int n = 0; n < N; n++) {
            const double *r = jac[n];
            double q[N];
            for (int i = 0; i < N; i++)
                q[i] = d[n] * r[i];
            for (int i = 0; i < N; i++)
                for (int j = 0; j <= i; j++)
                    s[i][j] += q[i] * r[j];
        }
        for (int i = 0; i < N; i++)
            for (int j = 0; j <= i; j++)
                a[N * i + j] -= s[i][j];
    }

    /* _solve: spd_solve(a, rhs), Cholesky on the lower triangle */
    {
        double l[N][N], inv[N], z[N], w[N];
        for (int i = 0; i < N; i++)
            for (int j = 0; j <= i; j++) {
                double t = a[N * i + j];
                for (int c = 0; c < j; c++)
                    t = t - l[i][c] * l[j][c];
                if (i == j) {
                    l[i][i] = sqrt(t);
                    inv[i] = 1.0 / l[i][i];
                } else {
                    l[i][j] = t * inv[j];
                }
            }
        for (int i = 0; i < N; i++) {
            double t = rhs[i];
            for (int c = 0; c < i; c++)
                t = t - l[i][c] * z[c];
            z[i] = t * inv[i];
        }
        for (int i = N - 1; i >= 0; i--) {
            double t = z[i];
            for (int c = i + 1; c < N; c++)
                t = t - l[c][i] * w[c];
            w[i] = t * inv[i];
        }
        for (int i = 0; i < N; i++)
            rhs[i] = w[i];
    }

    /* step's leg loop: ν⁺ = rhs */
    {
        const double *nu = rhs;
        const double share_h = k[K_SHARE] / h, rigid_b = k[K_RIGID];
        for (int n = 0; n < N; n++) {
            const double *r = jac[n];
            const double v_new = r[0] * nu[0] + r[1] * nu[1] + r[2] * nu[2] + r[3] * nu[3]
                                 + r[4] * nu[4] + r[5] * nu[5] + g[n];
            const double b = dv_df[n];
            double load;
            if (b != 0.0)
                load = (v_new - v_free[n]) / b - ext[n];
            else
                load = (v_new - v_free[n]) / rigid_b;
            loads[n] = load;
            dynamic[n] = load + share_h * (v_new - v_old[n]);
            total[n] = load + ext[n];
        }
    }

    /* _advance_pose */
    {
        const double *nu = rhs;
        const double h2 = 0.5 * h;
        for (int i = 0; i < 3; i++)
            pos[i] += h2 * (tw[i] + nu[i]);
        const double kx = h2 * (tw[3] + nu[3]), ky = h2 * (tw[4] + nu[4]),
                     kz = h2 * (tw[5] + nu[5]);
        for (int i = 0; i < N; i++)
            tw[i] = nu[i];
        const double theta2 = kx * kx + ky * ky + kz * kz;
        if (theta2 != 0.0) {
            const double theta = sqrt(theta2);
            double sn, c1;
            if (theta < 1e-4) {
                sn = 1.0 - theta2 / 6.0, c1 = 0.5 - theta2 / 24.0;
            } else {
                sn = sin(theta) / theta, c1 = (1.0 - cos(theta)) / theta2;
            }
            const double e00 = 1.0 - c1 * (ky * ky + kz * kz);
            const double e11 = 1.0 - c1 * (kx * kx + kz * kz);
            const double e22 = 1.0 - c1 * (kx * kx + ky * ky);
            const double e01 = c1 * kx * ky - sn * kz, e10 = c1 * kx * ky + sn * kz;
            const double e02 = c1 * kx * kz + sn * ky, e20 = c1 * kx * kz - sn * ky;
            const double e12 = c1 * ky * kz - sn * kx, e21 = c1 * ky * kz + sn * kx;
            for (int j = 0; j < 3; j++) {
                const double r0 = rot[j], r1 = rot[3 + j], r2 = rot[6 + j];
                rot[j] = e00 * r0 + e01 * r1 + e02 * r2;
                rot[3 + j] = e10 * r0 + e11 * r1 + e12 * r2;
                rot[6 + j] = e20 * r0 + e21 * r1 + e22 * r2;
            }
        }
    }

    if (write_doubles(args[9], loads, N) < 0 || write_doubles(args[10], dynamic, N) < 0
        || write_doubles(args[11], total, N) < 0 || write_doubles(args[12], drifts, N) < 0
        || write_doubles(args[1], pos, 3) < 0 || write_doubles(args[2], rot, 9) < 0
        || write_doubles(args[3], tw, N) < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL,
     "step(constants, position, rotation, twist, y, v, v_free, dv_df, external, loads, "
     "dynamic, total, drift): the platform one period on (Platform.step after legs.prepare)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "platform_kernel", NULL, -1, methods};

PyMODINIT_FUNC PyInit_platform_kernel(void) { return PyModule_Create(&module); }
