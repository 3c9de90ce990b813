/* The supervisor's per-tick checks of controller/loop/safety.py, in C.
 *
 * safety.py (Supervisor) is the reference and the documentation: each function here is one
 * of its methods' loops, statement for statement with the same operands in the same order,
 * built with -ffp-contract=off (hal/native.py), so every state and result is bit-identical
 * (tests/unit/test_checks_kernel.py). The latch itself stays in Python: a function returns
 * the fault it would latch (which leg, what value) and Supervisor.trip decides. The states
 * are the Supervisor's own lists, read and written in place, so the Python form (the
 * fallback without gcc) and this one can take over from each other at any tick.
 */

#include "native_seq.h"
#include <math.h>

#define N 6

#define ARGS(count, usage)                                                                 \
    if (nargs != (count)) {                                                                \
        PyErr_SetString(PyExc_TypeError, usage);                                           \
        return NULL;                                                                       \
    }

enum { JUMPED = 1, OUTSIDE = 2 }; /* flags of inputs(): sensors not ok, a leg past hard */
enum { NONE = 0, RANGE = 1, STATUS = 2, JUMP = 3, HARD = 4 }; /* the fault it would latch */

static PyObject *result(int kind, int channel, double value, int flags) {
    if (kind == NONE)
        return PyLong_FromLong(flags);
    return Py_BuildValue("(iidi)", kind, channel, value, flags);
}

/* inputs(consts, status, volts, y, held, prev, spans, sample_periods, periods, have_prev,
 * faulted, driving, exempt): Supervisor.check_inputs after the read status. consts:
 * volts_lo, volts_hi, max_jump_m, hard_m, release_m. HARD latches only while driving, and
 * not on a leg whose exempt is set; a leg's exempt clears once |y| <= release_m (in place).
 * Returns the flags, or (kind, channel, value, flags) where a check would latch; RANGE and
 * STATUS change no state. */
static PyObject *inputs(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(13, "inputs(consts, status, volts, y, held, prev, spans, sample_periods, periods, "
             "have_prev, faulted, driving, exempt)");
    const double *c = constants(args[0], 5);
    if (c == NULL)
        return NULL;
    const double lo = c[0], hi = c[1], max_jump = c[2], hard = c[3], release = c[4];
    long status = PyLong_AsLong(args[1]);
    double volts[N], y[N], prev[N];
    long held[N], spans[N], sample_periods[N], exempt[N];
    if ((status == -1 && PyErr_Occurred()) || read_doubles(args[2], volts, N) < 0)
        return NULL;
    for (int n = 0; n < N; n++) {
        double v = volts[n];
        if (!(lo <= v && v <= hi))
            return result(RANGE, n + 1, v, 0);
    }
    if (status)
        return result(STATUS, 0, (double)status, 0);
    if (read_doubles(args[3], y, N) < 0 || read_longs(args[4], held, N) < 0
        || read_doubles(args[5], prev, N) < 0 || read_longs(args[6], spans, N) < 0
        || read_longs(args[7], sample_periods, N) < 0 || read_longs(args[12], exempt, N) < 0)
        return NULL;
    long periods = PyLong_AsLong(args[8]);
    int have_prev = PyObject_IsTrue(args[9]), faulted = PyObject_IsTrue(args[10]);
    int driving = PyObject_IsTrue(args[11]);
    if ((periods == -1 && PyErr_Occurred()) || have_prev < 0 || faulted < 0 || driving < 0)
        return NULL;
    int tripped = 0, kind = NONE, channel = 0, flags = 0;
    double value = 0.0;
    for (int n = 0; n < N; n++) {
        double yn = y[n];
        long span = spans[n] + periods, late = sample_periods[n] - periods;
        double allowed = max_jump * (double)(late > 0 ? span + late : span);
        if (have_prev && fabs(yn - prev[n]) > allowed && !tripped) {
            flags |= JUMPED;
            if (!faulted) {
                tripped = 1;
                kind = JUMP, channel = n + 1, value = yn - prev[n];
            }
        }
        if (held[n])
            spans[n] = span;
        else
            spans[n] = 0, sample_periods[n] = periods;
        double a = fabs(yn);
        if (a > hard) {
            flags |= OUTSIDE;
            if (driving && !exempt[n] && !tripped && !faulted) {
                tripped = 1;
                kind = HARD, channel = n + 1, value = yn;
            }
        }
        if (exempt[n] && a <= release)
            exempt[n] = 0;
        prev[n] = yn;
    }
    if (write_doubles(args[5], prev, N) < 0 || write_longs(args[6], spans, N) < 0
        || write_longs(args[7], sample_periods, N) < 0 || write_longs(args[12], exempt, N) < 0)
        return NULL;
    return result(kind, channel, value, flags);
}

/* tracking(limit, tracked, y, held, grace, soft, exempt): Supervisor.check_tracking's loop;
 * the leg (0-5) whose error would latch TRACKING_ERROR, or -1. An exempt leg is allowed its
 * reading's distance beyond soft on top. */
static PyObject *tracking(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(7, "tracking(limit, tracked, y, held, grace, soft, exempt)");
    double limit = PyFloat_AsDouble(args[0]), tracked[N], y[N];
    double soft = PyFloat_AsDouble(args[5]);
    long held[N], grace[N], exempt[N];
    if ((limit == -1.0 && PyErr_Occurred()) || (soft == -1.0 && PyErr_Occurred())
        || read_doubles(args[1], tracked, N) < 0 || read_doubles(args[2], y, N) < 0
        || read_longs(args[3], held, N) < 0 || read_longs(args[4], grace, N) < 0
        || read_longs(args[6], exempt, N) < 0)
        return NULL;
    int over = -1;
    double worst = 0.0;
    for (int n = 0; n < N; n++) {
        long h = held[n];
        if (h) {
            if (h > grace[n])
                grace[n] = h;
            continue;
        }
        if (grace[n]) {
            grace[n] -= 1;
            continue;
        }
        double yn = y[n];
        double a = fabs(tracked[n] - yn);
        if (exempt[n])
            a -= fabs(yn) - soft;
        if (a != a) {
            over = n;
            break;
        }
        if (a > limit && a > worst)
            over = n, worst = a;
    }
    if (write_longs(args[4], grace, N) < 0)
        return NULL;
    return PyLong_FromLong(over);
}

/* clamp(zone, edge, y, u): Supervisor.clamp_command's soft-stroke and voltage limit of u in
 * place (not faulted). zone: per leg the zone gain (V/m) and the limit (V); edge: per leg
 * the soft limit the zone is about (Supervisor._edge: soft_m, or further out while the leg
 * lifts off its stop). */
static PyObject *clamp(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(4, "clamp(zone, edge, y, u)");
    const double *zone = constants(args[0], 2 * N);
    double edge[N], y[N], u[N];
    if (zone == NULL || read_doubles(args[1], edge, N) < 0 || read_doubles(args[2], y, N) < 0
        || read_doubles(args[3], u, N) < 0)
        return NULL;
    for (int n = 0; n < N; n++) {
        double k = zone[2 * n], lim = zone[2 * n + 1], yn = y[n], soft = edge[n];
        double hi = k * (soft - yn);
        hi = hi > lim ? lim : (hi < -lim ? -lim : hi);
        double lo = -k * (soft + yn);
        lo = lo > lim ? lim : (lo < -lim ? -lim : lo);
        double un = u[n];
        u[n] = un > hi ? hi : (un < lo ? lo : un);
    }
    if (write_doubles(args[3], u, N) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* oscillation(consts, tick, u, state): one tick of Supervisor.check_oscillation; the leg
 * (0-5) that would latch OSCILLATION, or -1. consts: the high-pass a, the power's alpha, the
 * amplitude (V), the power limit (V^2), the gap and the time needed (ticks). state: the
 * Supervisor's _o_state, a buffer of 8 x 6 doubles (prev, h1, h2, power, sign, last, start,
 * quiet), updated in place. */
static PyObject *oscillation(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(4, "oscillation(consts, tick, u, state)");
    const double *c = constants(args[0], 6);
    double tick = PyFloat_AsDouble(args[1]);
    double u[N];
    if (c == NULL || (tick == -1.0 && PyErr_Occurred()) || read_doubles(args[2], u, N) < 0)
        return NULL;
    Py_buffer view;
    if (!buffer_of_doubles(args[3], &view, 1, 8 * N)) {
        PyErr_SetString(PyExc_TypeError, "oscillation's state is a writable buffer of 48 doubles");
        return NULL;
    }
    double *st = (double *)view.buf;
    double *prev = st, *s1 = st + N, *s2 = st + 2 * N, *power = st + 3 * N, *sign = st + 4 * N;
    double *last = st + 5 * N, *start = st + 6 * N, *quiet = st + 7 * N;
    const double a = c[0], alpha = c[1], amp = c[2], power_max = c[3], gap = c[4], need = c[5];
    int found = -1;
    for (int n = 0; n < N; n++) {
        double v = u[n];
        double h1 = a * (s1[n] + v - prev[n]);
        double h = a * (s2[n] + h1 - s1[n]);
        prev[n] = v;
        s1[n] = h1;
        s2[n] = h;
        double p = power[n];
        p += alpha * (h * h - p);
        power[n] = p;
        if (p <= power_max)
            quiet[n] = tick;
        else if (tick - quiet[n] >= need) {
            found = n;
            break;
        }
        if ((h > amp && sign[n] <= 0.0) || (h < -amp && sign[n] >= 0.0)) {
            sign[n] = h > 0.0 ? 1.0 : -1.0;
            if (tick - last[n] > gap)
                start[n] = tick;
            else if (tick - start[n] >= need) {
                found = n;
                break;
            }
            last[n] = tick;
        }
    }
    PyBuffer_Release(&view);
    return PyLong_FromLong(found);
}

/* drift(consts, primed, y, state, faulted): Supervisor._drift_kernel, one tick of the drift
 * watch; 0, or 4 * leg (1-6) + 1 reported, 2 ended, 3 would latch LEG_DRIFT. consts: the
 * position and speed low-passes' alphas, the rate (1/s), the bottom stop's sign, the speeds
 * away from it, towards it and of the fault (m/s), the ticks needed. state: the
 * Supervisor's _d_state, 7 x 6 doubles (y, v, over, fast, quiet, raised, at), in place. */
static PyObject *drift(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(5, "drift(consts, primed, y, state, faulted)");
    const double *c = constants(args[0], 8);
    int primed = PyObject_IsTrue(args[1]), faulted = PyObject_IsTrue(args[4]);
    double y[N];
    if (c == NULL || primed < 0 || faulted < 0 || read_doubles(args[2], y, N) < 0)
        return NULL;
    Py_buffer view;
    if (!buffer_of_doubles(args[3], &view, 1, 7 * N)) {
        PyErr_SetString(PyExc_TypeError, "drift's state is a writable buffer of 42 doubles");
        return NULL;
    }
    double *st = (double *)view.buf;
    double *ys = st, *vs = st + N, *over = st + 2 * N, *fast = st + 3 * N, *quiet = st + 4 * N;
    double *raised = st + 5 * N, *at = st + 6 * N;
    const double af = c[0], av = c[1], rate = c[2], bottom = c[3], rise_lim = c[4];
    const double sink_lim = c[5], fault_lim = c[6], need = c[7];
    long code = 0;
    if (!primed) {
        for (int n = 0; n < N; n++) {
            ys[n] = y[n];
            vs[n] = over[n] = fast[n] = quiet[n] = 0.0;
        }
        PyBuffer_Release(&view);
        return PyLong_FromLong(0);
    }
    for (int n = 0; n < N; n++) {
        double d = af * (y[n] - ys[n]);
        ys[n] += d;
        double v = vs[n] + av * (d * rate - vs[n]);
        vs[n] = v;
        double limit = v * bottom > 0.0 ? sink_lim : rise_lim;
        double a = fabs(v);
        over[n] = a > limit ? over[n] + 1.0 : 0.0;
        fast[n] = a > fault_lim ? fast[n] + 1.0 : 0.0;
        quiet[n] = a < 0.5 * limit ? quiet[n] + 1.0 : 0.0;
        if (code)
            continue;
        if (!raised[n]) {
            if (over[n] >= need) {
                raised[n] = 1.0, at[n] = ys[n];
                code = 4 * (n + 1) + 1;
            }
        } else if (quiet[n] >= need) {
            raised[n] = 0.0;
            code = 4 * (n + 1) + 2;
        }
        if (!code && fast[n] >= need && !faulted)
            code = 4 * (n + 1) + 3;
    }
    PyBuffer_Release(&view);
    return PyLong_FromLong(code);
}

/* limit_reference(soft, hard, r): Supervisor.limit_reference's clamp of r in place; None,
 * or (leg 0-5, value) of the first reference that would latch KINEMATICS. */
static PyObject *limit_reference(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(3, "limit_reference(soft, hard, r)");
    double soft = PyFloat_AsDouble(args[0]), hard = PyFloat_AsDouble(args[1]), r[N];
    if (PyErr_Occurred() || read_doubles(args[2], r, N) < 0)
        return NULL;
    int bad = -1;
    double value = 0.0;
    for (int n = 0; n < N; n++) {
        double x = r[n];
        if (!(fabs(x) <= hard) && bad < 0)
            bad = n, value = isfinite(x) ? x : 0.0;
        r[n] = x > soft ? soft : (x < -soft ? -soft : (x == x ? x : 0.0));
    }
    if (write_doubles(args[2], r, N) < 0)
        return NULL;
    if (bad < 0)
        Py_RETURN_NONE;
    return Py_BuildValue("(id)", bad, value);
}

/* leg_force(consts, pressures, force): Supervisor.check_leg_force's loop after the status;
 * consts: cap area, rod area, limit (N). Writes force; the first leg (0-5) over the limit
 * (or not finite), or -1. */
static PyObject *leg_force(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(3, "leg_force(consts, pressures, force)");
    const double *c = constants(args[0], 3);
    double p[2 * N], force[N];
    if (c == NULL || read_doubles(args[1], p, 2 * N) < 0)
        return NULL;
    const double a1 = c[0], a2 = c[1], limit = c[2];
    int over = -1;
    for (int n = 0; n < N; n++) {
        double f = a1 * p[n] - a2 * p[N + n];
        force[n] = f;
        if (!(fabs(f) <= limit) && over < 0)
            over = n;
    }
    if (write_doubles(args[2], force, N) < 0)
        return NULL;
    return PyLong_FromLong(over);
}

/* reference(hard, r): Supervisor.check_reference's loop; the first leg (0-5) whose reference
 * is not finite or beyond the hard stroke, or -1. */
static PyObject *reference(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(2, "reference(hard, r)");
    double hard = PyFloat_AsDouble(args[0]), r[N];
    if ((hard == -1.0 && PyErr_Occurred()) || read_doubles(args[1], r, N) < 0)
        return NULL;
    for (int n = 0; n < N; n++)
        if (!(fabs(r[n]) <= hard))
            return PyLong_FromLong(n);
    return PyLong_FromLong(-1);
}

/* hold_bias(consts, engaged, held, r, u, prev, mean, warned): HoldBias.update after the
 * Python side counted this tick into ``held`` (its _held_ticks + 1). consts: still_m, alpha,
 * limit (V), settle ticks. -1: not holding still (the count restarts); else its return. */
static PyObject *hold_bias(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    ARGS(8, "hold_bias(consts, engaged, held, r, u, prev, mean, warned)");
    const double *c = constants(args[0], 4);
    int still = PyObject_IsTrue(args[1]);
    long held = PyLong_AsLong(args[2]);
    double r[N], prev[N];
    if (c == NULL || still < 0 || (held == -1 && PyErr_Occurred())
        || read_doubles(args[3], r, N) < 0 || read_doubles(args[5], prev, N) < 0)
        return NULL;
    const double still_m = c[0], alpha = c[1], limit = c[2], settle = c[3];
    for (int n = 0; n < N; n++) {
        if (still && fabs(r[n] - prev[n]) > still_m)
            still = 0;
        prev[n] = r[n];
    }
    if (write_doubles(args[5], prev, N) < 0)
        return NULL;
    if (!still)
        return PyLong_FromLong(-1);
    double u[N], mean[N];
    if (read_doubles(args[4], u, N) < 0)
        return NULL;
    if (held == 1) {
        if (write_doubles(args[6], u, N) < 0)
            return NULL;
        return PyLong_FromLong(0);
    }
    if (read_doubles(args[6], mean, N) < 0)
        return NULL;
    for (int n = 0; n < N; n++)
        mean[n] += (u[n] - mean[n]) * alpha;
    if (write_doubles(args[6], mean, N) < 0)
        return NULL;
    if ((double)held < settle)
        return PyLong_FromLong(0);
    PyObject *warned = args[7];
    for (int n = 0; n < N; n++) {
        double a = fabs(mean[n]);
        PyObject *item = PySequence_GetItem(warned, n);
        int was = item == NULL ? -1 : PyObject_IsTrue(item);
        Py_XDECREF(item);
        if (was < 0)
            return NULL;
        if (!was && a > limit) {
            if (PySequence_SetItem(warned, n, Py_True) < 0)
                return NULL;
            return PyLong_FromLong(2 * (n + 1) + 1);
        }
        if (was && a < 0.5 * limit) {
            if (PySequence_SetItem(warned, n, Py_False) < 0)
                return NULL;
            return PyLong_FromLong(2 * (n + 1));
        }
    }
    return PyLong_FromLong(0);
}

#define METHOD(name, doc) {#name, (PyCFunction)(void (*)(void))name, METH_FASTCALL, doc}

static PyMethodDef methods[] = {
    METHOD(inputs, "Supervisor.check_inputs after the read status"),
    METHOD(tracking, "Supervisor.check_tracking's loop"),
    METHOD(clamp, "Supervisor.clamp_command, not faulted"),
    METHOD(oscillation, "one tick of Supervisor.check_oscillation, state in place"),
    METHOD(limit_reference, "Supervisor.limit_reference's clamp"),
    METHOD(reference, "Supervisor.check_reference's loop"),
    METHOD(leg_force, "Supervisor.check_leg_force's loop"),
    METHOD(hold_bias, "HoldBias.update after the tick count"),
    METHOD(drift, "one tick of Supervisor._drift_kernel, state in place"),
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "checks_kernel", NULL, -1, methods};

PyMODINIT_FUNC PyInit_checks_kernel(void) { return PyModule_Create(&module); }
