/* numpy's array head, read without numpy's headers: shared by the compiled twins of the 1 kHz
 * tick, drivers/_sample.c and labrig/sim/_step.c (issue 18), which are built without numpy's C
 * API.
 *
 * An exact ndarray's data pointer is read from the head of its struct (numpy's
 * PyArrayObject_fields: data, nd, dimensions, strides, base, descr, flags — its ABI since 1.7, the
 * layout its PyArray_DATA macro reads) when the array is 1-d, of the float64 dtype singleton,
 * aligned and C-contiguous (and writable, if asked): numpy's buffer export costs ~800
 * instructions an array, and the tick's arrays are fresh every call. nd_layout() turns this on
 * only after checking the head against the buffer protocol's answer on live arrays; until then
 * (or when it said no) nd_vector() is NULL and the caller takes its other path. Each extension
 * that includes this file holds its own (static) g_ndarray and g_float64.
 */
#ifndef LABRIG_NDHEAD_H
#define LABRIG_NDHEAD_H

#include <Python.h>
#include <string.h>

typedef struct {
    PyObject_HEAD
    char *data;
    int nd;
    Py_ssize_t *dimensions;
    Py_ssize_t *strides;
    PyObject *base;
    PyObject *descr;
    int flags;
} ArrayHead;

enum { NPY_C_CONTIGUOUS = 0x0001, NPY_ALIGNED = 0x0100, NPY_WRITEABLE = 0x0400 };

static PyTypeObject *g_ndarray = NULL;   /* numpy.ndarray, once nd_layout() checked the head */
static PyObject *g_float64 = NULL;       /* numpy.dtype('float64') */

/* The doubles of an exact 1-d, aligned, C-contiguous float64 ndarray (and writable, if
 * ``writable``), their count in *n; NULL for anything else. */
static double *nd_vector(PyObject *o, Py_ssize_t *n, int writable)
{
    if (g_ndarray == NULL || Py_TYPE(o) != g_ndarray)
        return NULL;
    ArrayHead *a = (ArrayHead *)o;
    int need = NPY_C_CONTIGUOUS | NPY_ALIGNED | (writable ? NPY_WRITEABLE : 0);
    if (a->nd != 1 || a->descr != g_float64 || (a->flags & need) != need)
        return NULL;
    *n = a->dimensions[0];
    return (double *)a->data;
}

/* The extensions' layout(ndarray, float64, probes) -> bool: read 1-d float64 arrays from their
 * head from now on, if on every probe the head's data pointer and length agree with the buffer
 * protocol's (``writable``: each probe exported writable and read as such). */
static PyObject *nd_layout(PyObject *args, int writable)
{
    PyObject *nd, *f64, *probes;
    if (!PyArg_ParseTuple(args, "O!OO", &PyType_Type, &nd, &f64, &probes))
        return NULL;
    PyObject *seq = PySequence_Fast(probes, "probes must be a sequence");
    if (seq == NULL)
        return NULL;
    PyTypeObject *old_nd = g_ndarray;
    PyObject *old_f64 = g_float64;
    g_ndarray = (PyTypeObject *)nd;
    g_float64 = f64;
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    int ok = PySequence_Fast_GET_SIZE(seq) > 0;
    for (Py_ssize_t i = 0; ok && i < PySequence_Fast_GET_SIZE(seq); i++) {
        PyObject *o = PySequence_Fast_GET_ITEM(seq, i);
        Py_buffer v;
        if (PyObject_GetBuffer(o, &v, flags) < 0) {
            PyErr_Clear();
            ok = 0;
            break;
        }
        Py_ssize_t n = -1;
        double *p = nd_vector(o, &n, writable);
        ok = p != NULL && p == (double *)v.buf && v.itemsize == 8 && v.format != NULL &&
             strcmp(v.format, "d") == 0 && n * 8 == v.len;
        PyBuffer_Release(&v);
    }
    Py_DECREF(seq);
    if (!ok) {
        g_ndarray = old_nd;
        g_float64 = old_f64;
        Py_RETURN_FALSE;
    }
    Py_INCREF(nd);
    Py_INCREF(f64);
    Py_XDECREF((PyObject *)old_nd);
    Py_XDECREF(old_f64);
    Py_RETURN_TRUE;
}

#endif /* LABRIG_NDHEAD_H */
