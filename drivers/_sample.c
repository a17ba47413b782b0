/* drivers._sample: two pieces of the 1 kHz tick compiled (issue 18), each the twin of Python code
 * it is checked against once a process and falls back to.
 *
 * 1. from_packed(cls, t, seq, raw, di=0, status=0): Sample.from_packed's clean case
 *    (drivers/sample.py). The same checks on the same types in the same order (cls is Sample; t
 *    an exact float, finite; seq, di, status exact ints >= 0; raw exact bytes of 8 to 512 bytes
 *    in whole doubles), and the same Sample: object.__new__(Sample), its instance dict filled
 *    with t, seq, ai = numpy.frombuffer(raw) (numpy's own function, called as the Python path
 *    calls it: a read-only float64 view of raw), di and the cached DeviceStatus member (_STATUS,
 *    else _status(bits), which caches it). Anything else (keywords, a subclass, any other type
 *    or value) is handed, as it came, to the Python from_packed, which decides and raises.
 *
 * 2. Converter(twin, consts): labrig.rig's generated read_tick converter (labrig.rig._converter,
 *    the sensors' _read_consts of drivers/sensors.py: Eqs. 21 and 24 inverted) on the float64
 *    data of the sample's ai array itself, instead of an ai.tolist(). Per channel, in the
 *    generated code's order, one IEEE operation at a time (built with -ffp-contract=off):
 *        v = ai[index]; clear iff -rail < v < rail [and q_lo < v / lsb <= q_hi]
 *        pot:   theta = theta_null + (v - offset) / c_p
 *        gauge: s     = (v - offset) / c_s
 *    returning (theta, [s...]) or None where the generated code does (a reading at a rail; fewer
 *    volts than the highest index needs). An ai that is not an exact 1-d, aligned, C-contiguous
 *    float64 ndarray whose head layout() verified is handed to the twin.
 *
 * No numpy headers: the array's data pointer is read from the head of its struct (numpy's
 * PyArrayObject_fields: data, nd, dimensions, strides, base, descr, flags; the layout its
 * PyArray_DATA macro reads since 1.7), as labrig/sim/_step.c does, only after layout() checked
 * that head against the buffer protocol's answer on live arrays.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include "_ndhead.h"
#include <math.h>
#include <stddef.h>
#include <string.h>

/* ---- from_packed ----------------------------------------------------------------------------- */

static PyObject *g_sample = NULL;      /* drivers.sample.Sample */
static PyObject *g_python = NULL;      /* the Python from_packed (a function of cls, t, ...) */
static PyObject *g_cache = NULL;       /* drivers.sample._STATUS */
static PyObject *g_status = NULL;      /* drivers.sample._status */
static PyObject *g_frombuffer = NULL;  /* numpy.frombuffer */
static PyObject *g_empty = NULL;       /* () for object.__new__ */
static PyObject *g_zero = NULL;        /* 0, di's and status's default (the same object) */
static PyObject *k_t, *k_seq, *k_ai, *k_di, *k_status;

/* An exact int >= 0 (no exception possible for an exact int). */
static int nonneg_int(PyObject *o)
{
    if (!PyLong_CheckExact(o))
        return 0;
    int overflow = 0;
    long long v = PyLong_AsLongLongAndOverflow(o, &overflow);
    return overflow > 0 || (overflow == 0 && v >= 0);
}

static PyObject *sample_setup(PyObject *self, PyObject *args)
{
    PyObject *cls, *python, *cache, *status, *frombuffer;
    if (!PyArg_ParseTuple(args, "O!OO!OO", &PyType_Type, &cls, &python, &PyDict_Type, &cache,
                          &status, &frombuffer))
        return NULL;
    PyObject *old[5] = {g_sample, g_python, g_cache, g_status, g_frombuffer};
    Py_INCREF(cls);
    Py_INCREF(python);
    Py_INCREF(cache);
    Py_INCREF(status);
    Py_INCREF(frombuffer);
    g_sample = cls;
    g_python = python;
    g_cache = cache;
    g_status = status;
    g_frombuffer = frombuffer;
    for (int i = 0; i < 5; i++)
        Py_XDECREF(old[i]);
    Py_RETURN_NONE;
}

static PyObject *python_path(PyObject *const *args, size_t nargsf, PyObject *kwnames)
{
    return PyObject_Vectorcall(g_python, args, PyVectorcall_NARGS(nargsf), kwnames);
}

static PyObject *sample_from_packed(PyObject *self, PyObject *const *args, size_t nargsf,
                                    PyObject *kwnames)
{
    if (g_sample == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "drivers._sample: setup() first");
        return NULL;
    }
    Py_ssize_t nargs = PyVectorcall_NARGS(nargsf);
    if ((kwnames != NULL && PyTuple_GET_SIZE(kwnames) > 0) || nargs < 4 || nargs > 6)
        return python_path(args, nargsf, kwnames);
    PyObject *cls = args[0], *t = args[1], *seq = args[2], *raw = args[3];
    PyObject *di = nargs > 4 ? args[4] : g_zero;
    PyObject *status = nargs > 5 ? args[5] : g_zero;
    /* Sample.from_packed's condition, term by term. */
    Py_ssize_t n = PyBytes_CheckExact(raw) ? PyBytes_GET_SIZE(raw) : 0;
    if (!(cls == g_sample && PyFloat_CheckExact(t) && PyLong_CheckExact(seq) &&
          PyLong_CheckExact(di) && PyLong_CheckExact(status) && 0 < n && n <= 512 &&
          !(n & 7) && isfinite(PyFloat_AS_DOUBLE(t)) && nonneg_int(seq) && nonneg_int(di) &&
          nonneg_int(status)))
        return python_path(args, nargsf, kwnames);

    PyObject *obj = PyBaseObject_Type.tp_new((PyTypeObject *)g_sample, g_empty, NULL);
    if (obj == NULL)
        return NULL;
    PyObject *d = PyObject_GenericGetDict(obj, NULL);      /* self.__dict__ */
    if (d == NULL)
        goto fail;
    if (PyDict_SetItem(d, k_t, t) < 0 || PyDict_SetItem(d, k_seq, seq) < 0)
        goto fail_d;
    PyObject *ai = PyObject_Vectorcall(g_frombuffer, &raw, 1, NULL);
    if (ai == NULL)
        goto fail_d;
    int bad = PyDict_SetItem(d, k_ai, ai) < 0;
    Py_DECREF(ai);
    if (bad || PyDict_SetItem(d, k_di, di) < 0)
        goto fail_d;
    PyObject *st = PyDict_GetItemWithError(g_cache, status);   /* borrowed */
    if (st != NULL) {
        if (PyDict_SetItem(d, k_status, st) < 0)
            goto fail_d;
    } else {
        if (PyErr_Occurred())
            goto fail_d;
        st = PyObject_Vectorcall(g_status, &status, 1, NULL);
        if (st == NULL)
            goto fail_d;
        bad = PyDict_SetItem(d, k_status, st) < 0;
        Py_DECREF(st);
        if (bad)
            goto fail_d;
    }
    Py_DECREF(d);
    return obj;
fail_d:
    Py_DECREF(d);
fail:
    Py_DECREF(obj);
    return NULL;
}

/* ---- array heads: drivers/_ndhead.h (shared with labrig/sim/_step.c) ---------------------- */

/* layout(ndarray, float64, probes) -> bool: read 1-d float64 arrays' data from their head, if on
 * every probe (1-d float64 arrays, read-only ones among them) it agrees with the buffer
 * protocol's pointer and length. */
static PyObject *sample_layout(PyObject *self, PyObject *args)
{
    return nd_layout(args, 0);
}

/* ---- Converter ------------------------------------------------------------------------------- */

typedef struct {
    Py_ssize_t index;
    double rail, lsb, q_lo, q_hi, offset, a, b;   /* a, b: theta_null, c_p (pot); c_s, - */
    int quantized;
} Channel;

typedef struct {
    PyObject_HEAD
    vectorcallfunc vectorcall;
    PyObject *twin;          /* the generated converter: what takes any other ai */
    Py_ssize_t n;            /* channels: the pot, then the gauges */
    Py_ssize_t min_len;      /* 1 + the highest index */
    Channel *ch;
} Converter;

static void converter_dealloc(Converter *o)
{
    PyObject_GC_UnTrack(o);
    Py_CLEAR(o->twin);
    PyMem_Free(o->ch);
    PyObject_GC_Del(o);
}

static int converter_traverse(Converter *o, visitproc visit, void *arg)
{
    Py_VISIT(o->twin);
    return 0;
}

static int converter_clear(Converter *o)
{
    Py_CLEAR(o->twin);
    return 0;
}

/* A float constant of the generated code (an exact float: what _converter embedded). */
static int constant(PyObject *o, double *x)
{
    if (!PyFloat_CheckExact(o)) {
        PyErr_SetString(PyExc_ValueError, "drivers._sample.Converter: a constant is no float");
        return -1;
    }
    *x = PyFloat_AS_DOUBLE(o);
    return 0;
}

static PyObject *converter_call(Converter *o, PyObject *const *args, size_t nargsf,
                                PyObject *kwnames);

/* Converter(twin, consts): consts as labrig.rig._converter embedded them, the pot's first:
 * (index, rail_v, lsb | None, q_lo | None, q_hi | None, offset_v, theta_null, c_p), then each
 * gauge's (index, rail_v, lsb | None, q_lo | None, q_hi | None, offset_v, c_s_adc). ValueError for
 * anything the generated code would not compute as plain C does (a zero divisor raises
 * ZeroDivisionError there; a negative index counts from the end of a list). */
static PyObject *converter_new(PyTypeObject *type, PyObject *args, PyObject *kw)
{
    PyObject *twin, *consts;
    if (kw != NULL && PyDict_GET_SIZE(kw) > 0) {
        PyErr_SetString(PyExc_TypeError, "Converter takes no keywords");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "OO!", &twin, &PyTuple_Type, &consts))
        return NULL;
    Py_ssize_t n = PyTuple_GET_SIZE(consts);
    if (n < 1) {
        PyErr_SetString(PyExc_ValueError, "drivers._sample.Converter: no channels");
        return NULL;
    }
    Channel *ch = PyMem_Calloc((size_t)n, sizeof(Channel));
    if (ch == NULL)
        return PyErr_NoMemory();
    Py_ssize_t min_len = 0;
    for (Py_ssize_t j = 0; j < n; j++) {
        PyObject *k = PyTuple_GET_ITEM(consts, j);
        Py_ssize_t want = j == 0 ? 8 : 7;
        if (!PyTuple_CheckExact(k) || PyTuple_GET_SIZE(k) != want) {
            PyErr_Format(PyExc_ValueError, "drivers._sample.Converter: channel %zd needs %zd "
                         "constants", j, want);
            goto fail;
        }
        Channel *c = &ch[j];
        PyObject *index = PyTuple_GET_ITEM(k, 0), *lsb = PyTuple_GET_ITEM(k, 2);
        if (!PyLong_CheckExact(index)) {
            PyErr_SetString(PyExc_ValueError, "drivers._sample.Converter: an index is no int");
            goto fail;
        }
        c->index = PyLong_AsSsize_t(index);
        if (c->index == -1 && PyErr_Occurred())
            goto fail;
        if (c->index < 0 || c->index >= PY_SSIZE_T_MAX) {
            PyErr_SetString(PyExc_ValueError, "drivers._sample.Converter: a negative index");
            goto fail;
        }
        c->quantized = lsb != Py_None;
        if (constant(PyTuple_GET_ITEM(k, 1), &c->rail) < 0 ||
            constant(PyTuple_GET_ITEM(k, 5), &c->offset) < 0 ||
            constant(PyTuple_GET_ITEM(k, 6), &c->a) < 0 ||
            (j == 0 && constant(PyTuple_GET_ITEM(k, 7), &c->b) < 0))
            goto fail;
        if (c->quantized && (constant(lsb, &c->lsb) < 0 ||
                             constant(PyTuple_GET_ITEM(k, 3), &c->q_lo) < 0 ||
                             constant(PyTuple_GET_ITEM(k, 4), &c->q_hi) < 0))
            goto fail;
        if ((c->quantized && c->lsb == 0.0) || (j == 0 ? c->b : c->a) == 0.0) {
            PyErr_SetString(PyExc_ValueError, "drivers._sample.Converter: a zero divisor");
            goto fail;
        }
        if (c->index + 1 > min_len)
            min_len = c->index + 1;
    }
    Converter *o = PyObject_GC_New(Converter, type);
    if (o == NULL)
        goto fail;
    o->vectorcall = (vectorcallfunc)converter_call;
    Py_INCREF(twin);
    o->twin = twin;
    o->n = n;
    o->min_len = min_len;
    o->ch = ch;
    PyObject_GC_Track(o);
    return (PyObject *)o;
fail:
    PyMem_Free(ch);
    return NULL;
}

/* convert(ai) -> (theta, [strains]) | None */
static PyObject *converter_call(Converter *o, PyObject *const *args, size_t nargsf,
                                PyObject *kwnames)
{
    Py_ssize_t nargs = PyVectorcall_NARGS(nargsf);
    Py_ssize_t len = 0;
    const double *ai = NULL;
    if (nargs == 1 && kwnames == NULL)
        ai = nd_vector(args[0], &len, 0);
    if (ai == NULL)                       /* not a plain float64 vector: the generated code */
        return PyObject_Vectorcall(o->twin, args, nargs, kwnames);
    if (len < o->min_len)
        Py_RETURN_NONE;
    /* Every reading checked before any result is built, as the generated code returns None at
     * the first reading at a rail. */
    double out[64];
    double *res = o->n <= 64 ? out : PyMem_Malloc((size_t)o->n * sizeof(double));
    if (res == NULL)
        return PyErr_NoMemory();
    for (Py_ssize_t j = 0; j < o->n; j++) {
        const Channel *c = &o->ch[j];
        double v = ai[c->index];
        if (!(-c->rail < v && v < c->rail)) {
            goto at_rail;
        }
        if (c->quantized) {
            double q = v / c->lsb;
            if (!(c->q_lo < q && q <= c->q_hi))
                goto at_rail;
        }
        if (j == 0)
            res[j] = c->a + (v - c->offset) / c->b;
        else
            res[j] = (v - c->offset) / c->a;
    }
    PyObject *theta = PyFloat_FromDouble(res[0]);
    PyObject *strains = theta ? PyList_New(o->n - 1) : NULL;
    if (strains == NULL)
        goto fail;
    for (Py_ssize_t j = 1; j < o->n; j++) {
        PyObject *s = PyFloat_FromDouble(res[j]);
        if (s == NULL)
            goto fail;
        PyList_SET_ITEM(strains, j - 1, s);
    }
    if (res != out)
        PyMem_Free(res);
    PyObject *got = PyTuple_New(2);
    if (got == NULL) {
        Py_DECREF(theta);
        Py_DECREF(strains);
        return NULL;
    }
    PyTuple_SET_ITEM(got, 0, theta);
    PyTuple_SET_ITEM(got, 1, strains);
    return got;
fail:
    Py_XDECREF(theta);
    Py_XDECREF(strains);
    if (res != out)
        PyMem_Free(res);
    return NULL;
at_rail:
    if (res != out)
        PyMem_Free(res);
    Py_RETURN_NONE;
}

static PyObject *converter_get_twin(Converter *o, void *closure)
{
    Py_INCREF(o->twin);
    return o->twin;
}

static PyObject *converter_get_min_len(Converter *o, void *closure)
{
    return PyLong_FromSsize_t(o->min_len);
}

static PyGetSetDef converter_getset[] = {
    {"twin", (getter)converter_get_twin, NULL, "the generated converter it is the twin of", NULL},
    {"min_len", (getter)converter_get_min_len, NULL, "1 + the highest index it reads", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject ConverterType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "drivers._sample.Converter",
    .tp_basicsize = sizeof(Converter),
    .tp_dealloc = (destructor)converter_dealloc,
    .tp_vectorcall_offset = offsetof(Converter, vectorcall),
    .tp_call = PyVectorcall_Call,
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC | Py_TPFLAGS_HAVE_VECTORCALL,
    .tp_doc = "Converter(twin, consts): labrig.rig's generated read_tick converter on an ai "
              "array's doubles; convert(ai) -> (theta, [strains]) | None",
    .tp_traverse = (traverseproc)converter_traverse,
    .tp_clear = (inquiry)converter_clear,
    .tp_getset = converter_getset,
    .tp_new = converter_new,
};

/* ---- the module ------------------------------------------------------------------------------ */

static PyMethodDef sample_methods[] = {
    {"setup", sample_setup, METH_VARARGS,
     "setup(Sample, python_from_packed, status_cache, status, frombuffer): what from_packed "
     "builds with, and hands anything off its case to"},
    {"from_packed", (PyCFunction)(void (*)(void))sample_from_packed,
     METH_FASTCALL | METH_KEYWORDS,
     "from_packed($module, cls, t, seq, raw, di=0, status=0)\n--\n\n"
     "Sample.from_packed's clean case, compiled (drivers/_sample.c); the Python path otherwise."},
    {"layout", sample_layout, METH_VARARGS,
     "layout(ndarray, float64, probes) -> bool: read 1-d float64 arrays' data from their head"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef sample_module = {
    PyModuleDef_HEAD_INIT, "drivers._sample",
    "Sample.from_packed's clean case and labrig.rig's read_tick converter, compiled (see "
    "drivers.sample.kernel_status).", -1, sample_methods,
};

PyMODINIT_FUNC PyInit__sample(void)
{
    if (PyType_Ready(&ConverterType) < 0)
        return NULL;
    g_empty = PyTuple_New(0);
    g_zero = PyLong_FromLong(0);
    k_t = PyUnicode_InternFromString("t");
    k_seq = PyUnicode_InternFromString("seq");
    k_ai = PyUnicode_InternFromString("ai");
    k_di = PyUnicode_InternFromString("di");
    k_status = PyUnicode_InternFromString("status");
    if (!g_empty || !g_zero || !k_t || !k_seq || !k_ai || !k_di || !k_status)
        return NULL;
    PyObject *mod = PyModule_Create(&sample_module);
    if (mod == NULL)
        return NULL;
    Py_INCREF(&ConverterType);
    if (PyModule_AddObject(mod, "Converter", (PyObject *)&ConverterType) < 0) {
        Py_DECREF(&ConverterType);
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
