/* Six floats in and out of whatever sequence the loop hands a kernel (hal/native.py).
 *
 * The loop's vectors are Python lists of floats; some are array('d') or ctypes views (the
 * sensor volts, a compiled law's y_m). Lists are read and written item by item (a float
 * from the free list, as the Python statement `out[n] = x` makes one); buffers of doubles
 * by memcpy; anything else through the sequence protocol. Each returns -1 with a Python
 * error set if the object is not a sequence of six numbers.
 */
#ifndef STEWARTD_NATIVE_SEQ_H
#define STEWARTD_NATIVE_SEQ_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

static int as_double(PyObject *item, double *out) {
    if (PyFloat_CheckExact(item)) {
        *out = PyFloat_AS_DOUBLE(item);
        return 0;
    }
    *out = PyFloat_AsDouble(item);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int buffer_of_doubles(PyObject *obj, Py_buffer *view, int writable, Py_ssize_t n) {
    if (!PyObject_CheckBuffer(obj))
        return 0;
    if (PyObject_GetBuffer(obj, view, PyBUF_FORMAT | PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0)) < 0) {
        PyErr_Clear();
        return 0;
    }
    const char *f = view->format ? view->format : "B";
    if (view->len >= (Py_ssize_t)(n * sizeof(double)) && view->itemsize == sizeof(double)
        && (strcmp(f, "d") == 0 || strcmp(f, "<d") == 0 || strcmp(f, "=d") == 0))
        return 1;
    PyBuffer_Release(view);
    return 0;
}

/* obj[0:n] into v. */
static int read_doubles(PyObject *obj, double *v, Py_ssize_t n) {
    if (PyList_CheckExact(obj) || PyTuple_CheckExact(obj)) {
        PyObject **items = PySequence_Fast_ITEMS(obj);
        if (PySequence_Fast_GET_SIZE(obj) < n) {
            PyErr_SetString(PyExc_ValueError, "a kernel's vector is shorter than its legs");
            return -1;
        }
        for (Py_ssize_t i = 0; i < n; i++)
            if (as_double(items[i], &v[i]) < 0)
                return -1;
        return 0;
    }
    Py_buffer view;
    if (buffer_of_doubles(obj, &view, 0, n)) {
        memcpy(v, view.buf, n * sizeof(double));
        PyBuffer_Release(&view);
        return 0;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *item = PySequence_GetItem(obj, i);
        if (item == NULL)
            return -1;
        int bad = as_double(item, &v[i]);
        Py_DECREF(item);
        if (bad < 0)
            return -1;
    }
    return 0;
}

/* v[0:n] into obj[0:n]. */
static int write_doubles(PyObject *obj, const double *v, Py_ssize_t n) {
    if (PyList_CheckExact(obj)) {
        if (PyList_GET_SIZE(obj) < n) {
            PyErr_SetString(PyExc_ValueError, "a kernel's vector is shorter than its legs");
            return -1;
        }
        for (Py_ssize_t i = 0; i < n; i++) {
            PyObject *x = PyFloat_FromDouble(v[i]);
            if (x == NULL)
                return -1;
            PyObject *old = PyList_GET_ITEM(obj, i);
            PyList_SET_ITEM(obj, i, x);
            Py_DECREF(old);
        }
        return 0;
    }
    Py_buffer view;
    if (buffer_of_doubles(obj, &view, 1, n)) {
        memcpy(view.buf, v, n * sizeof(double));
        PyBuffer_Release(&view);
        return 0;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *x = PyFloat_FromDouble(v[i]);
        if (x == NULL || PySequence_SetItem(obj, i, x) < 0) {
            Py_XDECREF(x);
            return -1;
        }
        Py_DECREF(x);
    }
    return 0;
}

/* obj[0:n] (integers: reads in a row held, periods) into v. */
static int read_longs(PyObject *obj, long *v, Py_ssize_t n) {
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *item = (PyList_CheckExact(obj) || PyTuple_CheckExact(obj))
                             && PySequence_Fast_GET_SIZE(obj) > i
                             ? Py_NewRef(PySequence_Fast_ITEMS(obj)[i])
                             : PySequence_GetItem(obj, i);
        if (item == NULL)
            return -1;
        v[i] = PyLong_AsLong(item);
        Py_DECREF(item);
        if (v[i] == -1 && PyErr_Occurred())
            return -1;
    }
    return 0;
}

/* v[0:n] into the list obj[0:n] (small integers are shared objects: no allocation). */
static int write_longs(PyObject *obj, const long *v, Py_ssize_t n) {
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *x = PyLong_FromLong(v[i]);
        if (x == NULL || PySequence_SetItem(obj, i, x) < 0) {
            Py_XDECREF(x);
            return -1;
        }
        Py_DECREF(x);
    }
    return 0;
}

/* The n doubles a bytes object holds (constants packed once at set-up), or NULL. */
static const double *constants(PyObject *obj, Py_ssize_t n) {
    if (!PyBytes_CheckExact(obj) || PyBytes_GET_SIZE(obj) < (Py_ssize_t)(n * sizeof(double))) {
        PyErr_SetString(PyExc_TypeError, "a kernel's constants are bytes of doubles");
        return NULL;
    }
    return (const double *)PyBytes_AS_STRING(obj);
}

#endif
