/* labrig.control._law: one tick of ControlLaw.step's constant part, compiled (issue 18).
 *
 * The reference is the Python of labrig/control/law.py (ControlLaw.step): the band-limited
 * derivative r' = a·r + b·(x − p) of each measurement (RateFilter.step_list's expression, one IEEE
 * operation at a time: built with -ffp-contract=off, no fused multiply-add), y = (e, ė) written
 * into the law's own buffer, and Eq. 43's g·y as numpy's ndarray.dot computes it for two float64
 * vectors: DOUBLE_dot's `sum = 0.; sum += cblas_ddot(n, g, 1, y, 1)`, through the very ddot of
 * numpy's OpenBLAS, bound at bind() time. So the rates, y and the dot are the same bits as the
 * Python and numpy path; labrig.control.law checks the binding against numpy once a process and
 * falls back to that path when it differs, or when anything handed in is off the plain case.
 *
 * No numpy headers: g comes in through the buffer protocol.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <dlfcn.h>
#include <stdint.h>
#include <string.h>

typedef int64_t blasint64;
typedef double (*ddot_fn)(blasint64 n, const double *x, blasint64 incx, const double *y,
                          blasint64 incy);

static ddot_fn g_ddot = NULL;

/* numpy's DOUBLE_dot for two contiguous vectors (n > 0). */
static double dot(const double *a, const double *b, Py_ssize_t n)
{
    double sum = 0.0;
    sum += g_ddot((blasint64)n, a, 1, b, 1);
    return sum;
}

/* A C-contiguous float64 buffer of exactly n elements (n < 0: any), writable if asked; 0 if it
 * is not one (no exception left set), 1 if it is (release the view), -1 on a real error. */
static int doubles(PyObject *o, Py_buffer *v, Py_ssize_t n, int writable)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(o, v, flags) < 0) {
        if (PyErr_ExceptionMatches(PyExc_BufferError) || PyErr_ExceptionMatches(PyExc_TypeError)) {
            PyErr_Clear();
            return 0;
        }
        return -1;
    }
    if (v->itemsize != 8 || v->format == NULL || strcmp(v->format, "d") != 0 ||
        (n >= 0 && v->len != n * 8)) {
        PyBuffer_Release(v);
        return 0;
    }
    return 1;
}

static PyObject *law_bind(PyObject *self, PyObject *args)
{
    const char *path, *name;
    if (!PyArg_ParseTuple(args, "ss", &path, &name))
        return NULL;
    /* RTLD_NOLOAD: only a library this process has loaded already (numpy's own). */
    void *h = dlopen(path, RTLD_NOW | RTLD_NOLOAD | RTLD_LOCAL);
    if (h == NULL) {
        PyErr_Format(PyExc_OSError, "%s is not loaded in this process", path);
        return NULL;
    }
    void *f = dlsym(h, name);
    if (f == NULL) {
        PyErr_Format(PyExc_OSError, "%s exports no %s", path, name);
        return NULL;
    }
    g_ddot = (ddot_fn)f;
    Py_RETURN_NONE;
}

static int need_bound(void)
{
    if (g_ddot == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "labrig.control._law: no BLAS bound (bind() first)");
        return -1;
    }
    return 0;
}

/* dot(a, b) -> float: a·b through the bound ddot (the binding's check against numpy). */
static PyObject *law_dot(PyObject *self, PyObject *args)
{
    PyObject *ao, *bo;
    if (!PyArg_ParseTuple(args, "OO", &ao, &bo) || need_bound() < 0)
        return NULL;
    Py_buffer a, b;
    int got = doubles(ao, &a, -1, 0);
    if (got <= 0) {
        if (got == 0)
            PyErr_SetString(PyExc_ValueError, "labrig.control._law.dot: a must be float64");
        return NULL;
    }
    got = doubles(bo, &b, a.len / 8, 0);
    if (got <= 0) {
        PyBuffer_Release(&a);
        if (got == 0)
            PyErr_SetString(PyExc_ValueError, "labrig.control._law.dot: b must match a");
        return NULL;
    }
    double r = a.len ? dot(a.buf, b.buf, a.len / 8) : 0.0;
    PyBuffer_Release(&a);
    PyBuffer_Release(&b);
    return PyFloat_FromDouble(r);
}

/* step(g, a, b, rate, prev, e, y) -> float | None
 *
 * rate, prev, e: lists of n Python floats (three distinct lists); g: n2 = 2n float64 values; y: a
 * writable buffer of 2n doubles. For each i: r' = a·rate[i] + b·(e[i] − prev[i]); y = (e, r');
 * rate[i] = r', prev[i] = e[i] (the same float objects, as e[:] holds them); returns g·y. None,
 * with nothing touched, when anything is off that plain case: the caller's Python path decides. */
static PyObject *law_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "step takes 7 arguments");
        return NULL;
    }
    if (need_bound() < 0)
        return NULL;
    PyObject *go = args[0], *rate = args[3], *prev = args[4], *e = args[5], *yo = args[6];
    if (!PyFloat_CheckExact(args[1]) || !PyFloat_CheckExact(args[2]) ||
        !PyList_CheckExact(rate) || !PyList_CheckExact(prev) || !PyList_CheckExact(e) ||
        rate == prev || rate == e || prev == e)
        Py_RETURN_NONE;
    Py_ssize_t n = PyList_GET_SIZE(e);
    if (n < 1 || PyList_GET_SIZE(rate) != n || PyList_GET_SIZE(prev) != n)
        Py_RETURN_NONE;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (!PyFloat_CheckExact(PyList_GET_ITEM(e, i)) ||
            !PyFloat_CheckExact(PyList_GET_ITEM(rate, i)) ||
            !PyFloat_CheckExact(PyList_GET_ITEM(prev, i)))
            Py_RETURN_NONE;
    }
    Py_buffer g, y;
    int got = doubles(go, &g, 2 * n, 0);
    if (got <= 0) {
        if (got < 0)
            return NULL;
        Py_RETURN_NONE;
    }
    got = doubles(yo, &y, 2 * n, 1);
    if (got <= 0) {
        PyBuffer_Release(&g);
        if (got < 0)
            return NULL;
        Py_RETURN_NONE;
    }
    /* the new rates as float objects first: nothing is changed unless all could be made */
    PyObject *fresh[64];
    PyObject **nr = n <= 64 ? fresh : PyMem_Malloc(sizeof(PyObject *) * (size_t)n);
    if (nr == NULL) {
        PyBuffer_Release(&g);
        PyBuffer_Release(&y);
        return PyErr_NoMemory();
    }
    double a = PyFloat_AS_DOUBLE(args[1]), b = PyFloat_AS_DOUBLE(args[2]);
    double *yd = y.buf;
    Py_ssize_t i;
    for (i = 0; i < n; i++) {
        double x = PyFloat_AS_DOUBLE(PyList_GET_ITEM(e, i));
        double p = PyFloat_AS_DOUBLE(PyList_GET_ITEM(prev, i));
        double r = PyFloat_AS_DOUBLE(PyList_GET_ITEM(rate, i));
        double ar = a * r;                  /* a * r + b * (x - p), left to right */
        double d = x - p;
        double bd = b * d;
        double v = ar + bd;
        yd[i] = x;
        yd[n + i] = v;
        nr[i] = PyFloat_FromDouble(v);
        if (nr[i] == NULL)
            break;
    }
    if (i < n) {
        for (Py_ssize_t j = 0; j < i; j++)
            Py_DECREF(nr[j]);
        if (nr != fresh)
            PyMem_Free(nr);
        PyBuffer_Release(&g);
        PyBuffer_Release(&y);
        return NULL;
    }
    double u = dot(g.buf, yd, 2 * n);
    PyBuffer_Release(&g);
    PyBuffer_Release(&y);
    for (i = 0; i < n; i++) {
        PyObject *old = PyList_GET_ITEM(rate, i);
        PyList_SET_ITEM(rate, i, nr[i]);
        Py_DECREF(old);
        PyObject *x = PyList_GET_ITEM(e, i);
        Py_INCREF(x);
        old = PyList_GET_ITEM(prev, i);
        PyList_SET_ITEM(prev, i, x);
        Py_DECREF(old);
    }
    if (nr != fresh)
        PyMem_Free(nr);
    return PyFloat_FromDouble(u);
}

static PyMethodDef law_methods[] = {
    {"bind", law_bind, METH_VARARGS,
     "bind(path, ddot_symbol): the ddot of an already loaded library (numpy's OpenBLAS)"},
    {"dot", law_dot, METH_VARARGS, "dot(a, b) -> float through the bound ddot"},
    {"step", (PyCFunction)(void (*)(void))law_step, METH_FASTCALL,
     "step(g, a, b, rate, prev, e, y) -> float | None: the rate filter, y = (e, rates), g.y"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef law_module = {
    PyModuleDef_HEAD_INIT, "labrig.control._law",
    "ControlLaw.step's rate filter and g.y, compiled (see labrig.control.law).", -1, law_methods,
};

PyMODINIT_FUNC PyInit__law(void)
{
    return PyModule_Create(&law_module);
}
