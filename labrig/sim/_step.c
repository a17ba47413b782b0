/* labrig.sim._step: the simulated rig's plain sample period and its event path, compiled (issue
 * 18).
 *
 * The reference implementation is the numpy code of labrig/sim/stepper.py (Stepper._settle,
 * _forces, _segment's first product, _classify; the event path's _first_tick, _propagate and
 * _locate) and labrig/sim/signals.py (Instruments.sample_volts); this file does the same
 * operations in the same order. Its matrix products are made by the very BLAS routines numpy's
 * ndarray.dot calls (cblas_dgemv, RowMajor, NoTrans, alpha 1, beta 0; cblas_ddot for a vector
 * dot, added to 0.0 as numpy's DOUBLE_dot does), found in numpy's own OpenBLAS at bind() time,
 * so the results are the same bits; the
 * elementwise arithmetic is IEEE double, one operation at a time (built with -ffp-contract=off:
 * no fused multiply-add), and Python's round() is nearbyint() under round-to-nearest-even.
 * labrig.sim.kernels binds it, checks its products against numpy's, and chooses the path.
 *
 * No numpy headers: arrays come in through the buffer protocol (held for the life of the objects,
 * which also keeps numpy from resizing them).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include "_ndhead.h"
#include <dlfcn.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef int64_t blasint64;
typedef void (*dgemv_fn)(int order, int trans, blasint64 m, blasint64 n, double alpha,
                         const double *a, blasint64 lda, const double *x, blasint64 incx,
                         double beta, double *y, blasint64 incy);
typedef double (*ddot_fn)(blasint64 n, const double *x, blasint64 incx, const double *y,
                          blasint64 incy);

enum { ROW_MAJOR = 101, NO_TRANS = 111 };

static dgemv_fn g_dgemv = NULL;
static ddot_fn g_ddot = NULL;

/* y = A x, A (m, n) C-contiguous: what ndarray.dot does for a 2-d by 1-d product. */
static inline void gemv(const double *a, Py_ssize_t m, Py_ssize_t n, const double *x, double *y)
{
    g_dgemv(ROW_MAJOR, NO_TRANS, (blasint64)m, (blasint64)n, 1.0, a, (blasint64)(n > 1 ? n : 1),
            x, 1, 0.0, y, 1);
}

/* a . b of two contiguous vectors: numpy's DOUBLE_dot (sum = 0.; sum += ddot(...)). */
static inline double dot(const double *a, const double *b, Py_ssize_t n)
{
    double sum = 0.0;
    sum += g_ddot((blasint64)n, a, 1, b, 1);
    return sum;
}

/* ---- buffers ----------------------------------------------------------------------------- */

/* A C-contiguous float64 buffer of exactly `n` elements (n < 0: any length); writable if asked. */
static int get_doubles(PyObject *obj, Py_buffer *view, Py_ssize_t n, int writable,
                       const char *what)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0)
        return -1;
    if (view->itemsize != 8 || view->format == NULL || strcmp(view->format, "d") != 0 ||
        (n >= 0 && view->len != n * 8)) {
        PyErr_Format(PyExc_ValueError, "labrig.sim._step: %s must be %zd float64 values", what, n);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* ---- per-call arrays ------------------------------------------------------------------------
 *
 * The state vectors change every call (a fresh z each period), and numpy's buffer export costs
 * ~800 instructions an array: an exact ndarray's data is read from the head of its struct instead
 * (drivers/_ndhead.h, shared with drivers/_sample.c), when it is 1-d, float64, aligned,
 * C-contiguous and (if asked) writable; anything else goes through the buffer protocol. layout()
 * turns this on only after checking the head against the buffer protocol's answer on live
 * arrays. */

static double *head_doubles(PyObject *o, Py_ssize_t n, int writable)
{
    Py_ssize_t len = -1;
    double *p = nd_vector(o, &len, writable);
    return p != NULL && len == n ? p : NULL;
}

/* The same for a (rows, cols) C-contiguous float64 matrix (read only): the event path's
 * transitions and switching forms, read from their head on every event; NULL (the caller takes the
 * Python path) when the head cannot be read so. */
static const double *head_matrix(PyObject *o, Py_ssize_t rows, Py_ssize_t cols)
{
    if (g_ndarray == NULL || Py_TYPE(o) != g_ndarray)
        return NULL;
    ArrayHead *a = (ArrayHead *)o;
    int need = NPY_C_CONTIGUOUS | NPY_ALIGNED;
    if (a->nd != 2 || a->dimensions[0] != rows || a->dimensions[1] != cols ||
        a->descr != g_float64 || (a->flags & need) != need)
        return NULL;
    return (const double *)a->data;
}

typedef struct {
    double *p;
    Py_buffer view;     /* held only when the head could not be read (view.obj != NULL) */
} Arg;

static int arg_get(Arg *a, PyObject *o, Py_ssize_t n, int writable, const char *what)
{
    a->view.obj = NULL;
    a->p = head_doubles(o, n, writable);
    if (a->p != NULL)
        return 0;
    if (get_doubles(o, &a->view, n, writable, what) < 0)
        return -1;
    a->p = a->view.buf;
    return 0;
}

static void arg_release(Arg *a)
{
    if (a->view.obj != NULL)
        PyBuffer_Release(&a->view);
}

/* layout(ndarray, float64, probes): read the data pointer from the head of exact ndarrays, if it
 * agrees with the buffer protocol's on every probe (1-d float64 arrays, exported writable); True
 * if so. */
static PyObject *step_layout(PyObject *self, PyObject *args)
{
    return nd_layout(args, 1);
}

/* ---- bind ---------------------------------------------------------------------------------- */

static PyObject *step_bind(PyObject *self, PyObject *args)
{
    const char *path, *gemv_name, *dot_name;
    if (!PyArg_ParseTuple(args, "sss", &path, &gemv_name, &dot_name))
        return NULL;
    /* RTLD_NOLOAD: only the library this process has loaded already (numpy's own). */
    void *h = dlopen(path, RTLD_NOW | RTLD_NOLOAD | RTLD_LOCAL);
    if (h == NULL) {
        PyErr_Format(PyExc_OSError, "%s is not loaded in this process", path);
        return NULL;
    }
    void *gv = dlsym(h, gemv_name), *dt = dlsym(h, dot_name);
    if (gv == NULL || dt == NULL) {
        PyErr_Format(PyExc_OSError, "%s exports no %s or %s", path, gemv_name, dot_name);
        return NULL;   /* the handle stays open: the library is numpy's, loaded for good */
    }
    g_dgemv = (dgemv_fn)gv;
    g_ddot = (ddot_fn)dt;
    Py_RETURN_NONE;
}

static int need_bound(void)
{
    if (g_dgemv == NULL || g_ddot == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "labrig.sim._step: no BLAS bound (bind() first)");
        return -1;
    }
    return 0;
}

/* gemv(A, x) and dot(a, b) as numpy arrays would give them: for the binding's check. */
static PyObject *step_gemv(PyObject *self, PyObject *args)
{
    PyObject *ao, *xo, *yo;
    Py_ssize_t m, n;
    if (!PyArg_ParseTuple(args, "OnnOO", &ao, &m, &n, &xo, &yo) || need_bound() < 0)
        return NULL;
    Py_buffer a, x, y;
    if (get_doubles(ao, &a, m * n, 0, "A") < 0)
        return NULL;
    if (get_doubles(xo, &x, n, 0, "x") < 0) {
        PyBuffer_Release(&a);
        return NULL;
    }
    if (get_doubles(yo, &y, m, 1, "y") < 0) {
        PyBuffer_Release(&a);
        PyBuffer_Release(&x);
        return NULL;
    }
    gemv(a.buf, m, n, x.buf, y.buf);
    PyBuffer_Release(&a);
    PyBuffer_Release(&x);
    PyBuffer_Release(&y);
    Py_RETURN_NONE;
}

static PyObject *step_dot(PyObject *self, PyObject *args)
{
    PyObject *ao, *bo;
    if (!PyArg_ParseTuple(args, "OO", &ao, &bo) || need_bound() < 0)
        return NULL;
    Py_buffer a, b;
    if (get_doubles(ao, &a, -1, 0, "a") < 0)
        return NULL;
    if (get_doubles(bo, &b, a.len / 8, 0, "b") < 0) {
        PyBuffer_Release(&a);
        return NULL;
    }
    double r = dot(a.buf, b.buf, a.len / 8);
    PyBuffer_Release(&a);
    PyBuffer_Release(&b);
    return PyFloat_FromDouble(r);
}

/* ---- Piece: one piecewise-linear piece's period data ------------------------------------- */

typedef struct {
    PyObject_HEAD
    Py_buffer S, lam, hold;     /* S (nz, nz), lam, hold (nz), each or not held (obj NULL): an
                                 * event piece (Model.locate, classify) holds no S */
    double torque;
    int contact;                /* 0, +1, -1 */
    int slip;                   /* 0, +1, -1; SLIP_NONE: no friction piece */
    Py_ssize_t nz;
} Piece;

#define SLIP_NONE 2

static void piece_dealloc(Piece *p)
{
    if (p->S.obj) PyBuffer_Release(&p->S);
    if (p->lam.obj) PyBuffer_Release(&p->lam);
    if (p->hold.obj) PyBuffer_Release(&p->hold);
    Py_TYPE(p)->tp_free((PyObject *)p);
}

static int piece_init(Piece *p, PyObject *args, PyObject *kw)
{
    PyObject *S, *lam, *hold, *slip;
    Py_ssize_t nz;
    if (!PyArg_ParseTuple(args, "nOOOdiO", &nz, &S, &lam, &hold, &p->torque, &p->contact, &slip))
        return -1;
    p->nz = nz;
    if (slip == Py_None) {
        p->slip = SLIP_NONE;
    } else {
        long s = PyLong_AsLong(slip);
        if (s == -1 && PyErr_Occurred())
            return -1;
        p->slip = (int)s;
    }
    if (S != Py_None && get_doubles(S, &p->S, nz * nz, 0, "S") < 0)
        return -1;
    if (lam != Py_None && get_doubles(lam, &p->lam, nz, 0, "lam") < 0)
        return -1;
    if (hold != Py_None && get_doubles(hold, &p->hold, nz, 0, "hold") < 0)
        return -1;
    if (p->contact != 0 && p->lam.obj == NULL) {
        PyErr_SetString(PyExc_ValueError, "labrig.sim._step: an engaged piece needs its lam row");
        return -1;
    }
    if (p->slip == 0 && p->hold.obj == NULL) {
        PyErr_SetString(PyExc_ValueError, "labrig.sim._step: a stuck piece needs its hold row");
        return -1;
    }
    return 0;
}

static PyTypeObject PieceType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "labrig.sim._step.Piece",
    .tp_basicsize = sizeof(Piece),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Piece(nz, S, lam, hold, torque, contact, slip): one piece's period transition "
              "(None: an event piece, for Model.locate and Model.classify only) and switching "
              "rows (Stepper._rows), held for Model.period.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)piece_init,
    .tp_dealloc = (destructor)piece_dealloc,
};

/* ---- Model: one stepper's constants and drag buffers -------------------------------------- */

typedef struct {
    PyObject_HEAD
    Py_ssize_t nz, nq, npts, im, ih, iwm, tail;
    double half_gap;
    int split, drag;
    Py_buffer V, cd, P, tails[2];   /* drag only: V (npts, nz), cd (npts), P (nq, npts), 2nq each */
    double *v, *t;                  /* scratch (npts) */
    double *ev;                     /* the event path's states (Model.locate): EV_BUFS × nz */
} Model;

enum { EV_BUFS = 4 };

static void model_dealloc(Model *m)
{
    if (m->V.obj) PyBuffer_Release(&m->V);
    if (m->cd.obj) PyBuffer_Release(&m->cd);
    if (m->P.obj) PyBuffer_Release(&m->P);
    for (int k = 0; k < 2; k++)
        if (m->tails[k].obj) PyBuffer_Release(&m->tails[k]);
    PyMem_Free(m->v);
    PyMem_Free(m->t);
    PyMem_Free(m->ev);
    Py_TYPE(m)->tp_free((PyObject *)m);
}

static int model_init(Model *m, PyObject *args, PyObject *kw)
{
    PyObject *V, *cd, *P, *t0, *t1;
    if (!PyArg_ParseTuple(args, "nnnnnndiiOOOOO", &m->nz, &m->nq, &m->im, &m->ih, &m->iwm,
                          &m->tail, &m->half_gap, &m->split, &m->drag, &V, &cd, &P, &t0, &t1))
        return -1;
    if (m->tail + 2 * m->nq != m->nz || m->im >= m->nz || m->ih >= m->nz || m->iwm >= m->nz) {
        PyErr_SetString(PyExc_ValueError, "labrig.sim._step: inconsistent state layout");
        return -1;
    }
    PyMem_Free(m->ev);
    m->ev = PyMem_Malloc(sizeof(double) * (size_t)(EV_BUFS * (m->nz > 0 ? m->nz : 1)));
    if (m->ev == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    if (!m->drag)
        return 0;
    if (get_doubles(cd, &m->cd, -1, 0, "cd") < 0)
        return -1;
    m->npts = m->cd.len / 8;
    if (get_doubles(V, &m->V, m->npts * m->nz, 0, "V") < 0 ||
        get_doubles(P, &m->P, m->nq * m->npts, 0, "P") < 0 ||
        get_doubles(t0, &m->tails[0], 2 * m->nq, 1, "tail 0") < 0 ||
        get_doubles(t1, &m->tails[1], 2 * m->nq, 1, "tail 1") < 0)
        return -1;
    m->v = PyMem_Malloc(sizeof(double) * (size_t)m->npts);
    m->t = PyMem_Malloc(sizeof(double) * (size_t)m->npts);
    if (m->v == NULL || m->t == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

/* The piece that z is classified into from p (Stepper._classify). */
static void classify(const Model *m, const Piece *p, const double *z, int *contact, int *slip)
{
    int c = p->contact, s = p->slip;
    if (m->split) {
        if (c == 0) {
            double d = z[m->im] - z[m->ih];
            if (d > m->half_gap)
                c = 1;
            else if (d < -m->half_gap)
                c = -1;
        } else if ((double)c * dot(p->lam.buf, z, m->nz) < 0.0) {
            c = 0;
        }
    }
    if (s == 0) {
        double hold = dot(p->hold.buf, z, m->nz);
        if (fabs(hold) > p->torque)
            s = hold > 0 ? -1 : 1;
    } else if (s != SLIP_NONE && (double)s * z[m->iwm] < 0.0) {
        s = 0;
    }
    *contact = c;
    *slip = s;
}

/* Stepper._forces into tails[k] (drag models only): f = P (cd·v·|v|) with v = V z, plus f_load
 * when given; its slope g = (f − fp)·(1/h_prev) against the previous f `fp`, or 0 (fp NULL). */
static void forces(const Model *m, const double *z, int k, const double *fp, double h_prev,
                   const double *f_load)
{
    Py_ssize_t nq = m->nq, np_ = m->npts;
    double *fg = m->tails[k].buf, *f = fg, *g = fg + nq;
    const double *cd = m->cd.buf;
    double *v = m->v, *t = m->t;
    gemv(m->V.buf, np_, m->nz, z, v);              /* v = V z */
    for (Py_ssize_t j = 0; j < np_; j++) {         /* t = cd * v; t *= |v| */
        double tj = cd[j] * v[j];
        tj *= fabs(v[j]);
        t[j] = tj;
    }
    gemv(m->P.buf, nq, np_, t, f);                 /* f = P t */
    if (f_load != NULL)
        for (Py_ssize_t i = 0; i < nq; i++)
            f[i] += f_load[i];
    if (fp != NULL) {
        double s = 1.0 / h_prev;
        for (Py_ssize_t i = 0; i < nq; i++) {
            double gi = f[i] - fp[i];
            gi *= s;
            g[i] = gi;
        }
    } else {
        for (Py_ssize_t i = 0; i < nq; i++)
            g[i] = 0.0;
    }
}

/* A Model method's fastcall arguments: `want` of them; the first a Piece (ANY_PIECE) or a Piece
 * of this model (OWN_PIECE) when asked; and the BLAS bound. -1 with the error set. */
enum { NO_PIECE, ANY_PIECE, OWN_PIECE };

static int model_args(const Model *m, const char *name, PyObject *const *args, Py_ssize_t nargs,
                      Py_ssize_t want, int piece)
{
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "Model.%s takes %zd arguments", name, want);
        return -1;
    }
    if (piece != NO_PIECE && (Py_TYPE(args[0]) != &PieceType ||
                              (piece == OWN_PIECE && ((Piece *)args[0])->nz != m->nz))) {
        PyErr_Format(PyExc_TypeError, "Model.%s: piece must be a Piece%s", name,
                     piece == OWN_PIECE ? " of this model" : "");
        return -1;
    }
    return need_bound();
}

/* Model.period(piece, z, zn, k, have_prev, h_prev, f_load) -> None | -1 | (contact, slip)
 *
 * One aligned sample period of Stepper.advance in `piece` (one segment: substeps 1):
 * - if _settle would leave the piece (engaged teeth that pull; a stuck shaft whose load exceeds
 *   the friction torque), -1 and nothing is touched: the caller takes the reference path;
 * - with drag, Stepper._forces into tails[k] (the slope against tails[1 - k]'s f when have_prev),
 *   f_load added when given, and the tail (f, g) stored into z;
 * - zn = S z, classified from the piece: None if it stays (the caller commits zn), else the new
 *   piece's (contact, slip), slip None for no friction piece (the caller locates the event). */
static PyObject *model_period(Model *m, PyObject *const *args, Py_ssize_t nargs)
{
    if (model_args(m, "period", args, nargs, 7, ANY_PIECE) < 0)
        return NULL;
    Piece *p = (Piece *)args[0];
    int k = PyLong_AsLong(args[3]) ? 1 : 0;
    int have_prev = PyObject_IsTrue(args[4]);
    double h_prev = PyFloat_AsDouble(args[5]);
    if (PyErr_Occurred())
        return NULL;
    Py_ssize_t nz = m->nz;
    if (p->nz != nz) {
        PyErr_SetString(PyExc_ValueError, "Model.period: the piece is of another model");
        return NULL;
    }
    if (p->S.obj == NULL) {
        PyErr_SetString(PyExc_ValueError, "Model.period: an event piece has no period transition");
        return NULL;
    }
    Arg za, zna, la;
    la.p = NULL;
    la.view.obj = NULL;
    if (arg_get(&za, args[1], nz, 1, "z") < 0)
        return NULL;
    if (arg_get(&zna, args[2], nz, 1, "zn") < 0) {
        arg_release(&za);
        return NULL;
    }
    if (args[6] != Py_None && arg_get(&la, args[6], m->nq, 0, "f_load") < 0) {
        arg_release(&za);
        arg_release(&zna);
        return NULL;
    }
    double *z = za.p, *zn = zna.p;
    PyObject *result = NULL;

    /* _settle on the current state */
    if ((p->contact != 0 && (double)p->contact * dot(p->lam.buf, z, nz) < 0.0) ||
        (p->slip == 0 && fabs(dot(p->hold.buf, z, nz)) > p->torque)) {
        result = PyLong_FromLong(-1);
        goto done;
    }
    if (m->drag) {
        forces(m, z, k, have_prev ? (double *)m->tails[1 - k].buf : NULL, h_prev, la.p);
        memcpy(z + m->tail, m->tails[k].buf, sizeof(double) * (size_t)(2 * m->nq));
    }
    gemv(p->S.buf, nz, nz, z, zn);                     /* zn = S z */
    int c, s;
    classify(m, p, zn, &c, &s);
    if (c == p->contact && s == p->slip) {
        result = Py_None;
        Py_INCREF(result);
    } else if (s == SLIP_NONE) {
        result = Py_BuildValue("(iO)", c, Py_None);
    } else {
        result = Py_BuildValue("(ii)", c, s);
    }
done:
    arg_release(&za);
    arg_release(&zna);
    arg_release(&la);
    return result;
}


/* ---- the event path: Stepper._first_tick, _propagate, _classify, _locate ------------------- */

/* Stepper._first_tick, op for op (IEEE doubles, no contraction; n as Python converts an int to a
 * float). 1: *best is the tick; 0: no function changes sign (Python's None); -1: Python's int()
 * of t·n would raise (NaN: ValueError; ±inf or beyond a long: OverflowError), the error set. */
static int first_tick(const double *ga, const double *gb, const double *b, Py_ssize_t j, long n,
                      long *best)
{
    int found = 0;
    double nf = (double)n;
    for (Py_ssize_t i = 0; i < j; i++) {
        double g0 = ga[i] + b[i], g1 = gb[i] + b[i];
        if (!(g0 <= 0.0 && 0.0 < g1))
            continue;
        double d0 = ga[j + i] * nf, d1 = gb[j + i] * nf;
        double c2 = 3.0 * (g1 - g0) - 2.0 * d0 - d1;
        double c3 = 2.0 * (g0 - g1) + d0 + d1;
        double lo = 0.0, hi = 1.0;
        double t = g0 / (g0 - g1);
        for (int it = 0; it < 12; it++) {
            double p = g0 + t * (d0 + t * (c2 + t * c3));
            if (p > 0.0)
                hi = t;
            else
                lo = t;
            if ((hi - lo) * nf < 0.05)
                break;
            double dp = d0 + t * (2.0 * c2 + 3.0 * t * c3);
            double tn = dp != 0.0 ? t - p / dp : -1.0;
            if (!(lo < tn && tn < hi))
                tn = 0.5 * (lo + hi);
            if (fabs(tn - t) * nf < 0.01) {
                t = tn;
                break;
            }
            t = tn;
        }
        double tk = t * nf;
        if (isnan(tk)) {
            PyErr_SetString(PyExc_ValueError, "cannot convert float NaN to integer");
            return -1;
        }
        if (isinf(tk)) {
            PyErr_SetString(PyExc_OverflowError, "cannot convert float infinity to integer");
            return -1;
        }
        if (!(fabs(tk) < 4611686018427387904.0)) {       /* 2^62: k and lo + k stay a long */
            PyErr_SetString(PyExc_OverflowError, "labrig.sim._step: tick beyond a long");
            return -1;
        }
        long k = (long)tk + 1;                            /* int(): toward zero */
        if (!found || k < *best)
            *best = k;
        found = 1;
    }
    return found;
}

/* The doubles of a list of floats (or float subclasses: numpy's float64) into out[0..n); -1 with
 * Python's error when an item is not a float. */
static int list_doubles(PyObject *seq, double *out, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++) {
        double v = PyFloat_AsDouble(PyList_GET_ITEM(seq, i));
        if (v == -1.0 && PyErr_Occurred())
            return -1;
        out[i] = v;
    }
    return 0;
}

enum { FORMS_MAX = 8 };   /* switching functions of one event (Stepper._forms: at most 4) */

/* first_tick(ga, gb, b, n) -> int | None: Stepper._first_tick's twin on lists of floats (ga and gb
 * of 2·len(b), 1 ≤ len(b) ≤ 8), for its tests. */
static PyObject *step_first_tick(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "first_tick takes 4 arguments");
        return NULL;
    }
    for (int i = 0; i < 3; i++)
        if (!PyList_Check(args[i])) {
            PyErr_SetString(PyExc_TypeError, "first_tick: ga, gb and b must be lists");
            return NULL;
        }
    Py_ssize_t j = PyList_GET_SIZE(args[2]);
    if (j < 1 || j > FORMS_MAX || PyList_GET_SIZE(args[0]) != 2 * j ||
        PyList_GET_SIZE(args[1]) != 2 * j) {
        PyErr_SetString(PyExc_ValueError, "first_tick: 1..8 offsets, ga and gb twice as long");
        return NULL;
    }
    long n = PyLong_AsLong(args[3]);
    if (n == -1 && PyErr_Occurred())
        return NULL;
    double ga[2 * FORMS_MAX], gb[2 * FORMS_MAX], b[FORMS_MAX];
    if (list_doubles(args[0], ga, 2 * j) < 0 || list_doubles(args[1], gb, 2 * j) < 0 ||
        list_doubles(args[2], b, j) < 0)
        return NULL;
    long k = 0;
    int got = first_tick(ga, gb, b, j, n, &k);
    if (got < 0)
        return NULL;
    if (got == 0)
        Py_RETURN_NONE;
    return PyLong_FromLong(k);
}

/* Stepper._propagate: dst = the state n ticks after src in the piece whose ramped transitions by
 * level are the list `row` (L = len(row) − 1): one product per set bit of n, the longest step
 * first, through tmp (dst, src, tmp distinct; n ≥ 1). 0, or 1 when a transition it needs is not
 * built (None) or not a plain (nz, nz) array: dst is then garbage and the caller takes the Python
 * path (which builds it). */
static int propagate(const Model *m, PyObject *row, const double *src, long n, double *dst,
                     double *tmp)
{
    Py_ssize_t nz = m->nz, L = PyList_GET_SIZE(row) - 1;
    double *out = (__builtin_popcountl((unsigned long)n) & 1) ? dst : tmp;
    double *other = out == dst ? tmp : dst;
    const double *x = src;
    while (n > 0) {
        int p = 63 - __builtin_clzl((unsigned long)n);
        if (p > L)
            return 1;
        const double *S = head_matrix(PyList_GET_ITEM(row, L - p), nz, nz);
        if (S == NULL)
            return 1;
        gemv(S, nz, nz, x, out);
        x = out;
        out = other;
        other = (double *)x;
        n -= 1L << p;
    }
    return 0;
}

/* The piece's (contact, slip) as Python has them (slip None for no friction piece). */
static PyObject *piece_pair(int c, int s)
{
    return s == SLIP_NONE ? Py_BuildValue("(iO)", c, Py_None) : Py_BuildValue("(ii)", c, s);
}

/* Model.propagate(row, z, n, out) -> out | None: Stepper._propagate's twin (out = z after n ≥ 1
 * ticks in the piece of `row`, Stepper._ramped's list); None, out untouched, when a transition it
 * needs is not built yet (the caller's Python path builds it). */
static PyObject *model_propagate(Model *m, PyObject *const *args, Py_ssize_t nargs)
{
    if (model_args(m, "propagate", args, nargs, 4, NO_PIECE) < 0)
        return NULL;
    long n = PyLong_AsLong(args[2]);
    if (n == -1 && PyErr_Occurred())
        return NULL;
    Py_ssize_t nz = m->nz;
    const double *z = head_doubles(args[1], nz, 0);
    double *out = head_doubles(args[3], nz, 1);
    if (!PyList_CheckExact(args[0]) || n < 1 || z == NULL || out == NULL)
        Py_RETURN_NONE;
    double *ev = m->ev;
    if (propagate(m, args[0], z, n, ev, ev + nz))
        Py_RETURN_NONE;
    memcpy(out, ev, sizeof(double) * (size_t)nz);
    Py_INCREF(args[3]);
    return args[3];
}

/* Model.forces(z, k, f_prev, h_prev, f_load) -> True | None: Stepper._forces' twin into tails[k]
 * (f, then ġ: against f_prev, or 0 when it is None; f_load added when given). None, nothing
 * written, when the model has no drag or an array is not the plain one (f_prev may be the other
 * tail's f: read before tails[k] is written, as numpy's does). */
static PyObject *model_forces(Model *m, PyObject *const *args, Py_ssize_t nargs)
{
    if (model_args(m, "forces", args, nargs, 5, NO_PIECE) < 0)
        return NULL;
    int k = PyLong_AsLong(args[1]) ? 1 : 0;
    double h_prev = PyFloat_AsDouble(args[3]);
    if (PyErr_Occurred())
        return NULL;
    if (!m->drag)
        Py_RETURN_NONE;
    const double *z = head_doubles(args[0], m->nz, 0);
    const double *fp = args[2] == Py_None ? NULL : head_doubles(args[2], m->nq, 0);
    const double *fl = args[4] == Py_None ? NULL : head_doubles(args[4], m->nq, 0);
    if (z == NULL || (args[2] != Py_None && fp == NULL) || (args[4] != Py_None && fl == NULL))
        Py_RETURN_NONE;
    const double *out = m->tails[k].buf;
    if (fp != NULL && fp != out && fp < out + 2 * m->nq && out < fp + m->nq)
        Py_RETURN_NONE;                 /* overlapping the tail it writes otherwise: numpy's path */
    forces(m, z, k, fp, h_prev, fl);
    Py_RETURN_TRUE;
}

/* Model.classify(piece, z) -> None | (contact, slip): Stepper._classify's twin (None: z stays in
 * the piece). */
static PyObject *model_classify(Model *m, PyObject *const *args, Py_ssize_t nargs)
{
    if (model_args(m, "classify", args, nargs, 2, OWN_PIECE) < 0)
        return NULL;
    Piece *p = (Piece *)args[0];
    Arg za;
    if (arg_get(&za, args[1], m->nz, 0, "z") < 0)
        return NULL;
    int c, s;
    classify(m, p, za.p, &c, &s);
    arg_release(&za);
    if (c == p->contact && s == p->slip)
        Py_RETURN_NONE;
    return piece_pair(c, s);
}

/* Model.locate(piece, row, M, b, z, n, zn, out) -> (k, state, contact, slip) | None
 *
 * Stepper._locate's twin, statement for statement: the first tick k (1..n) of the trajectory from
 * z (in `piece`, whose ramped transitions are `row`) classified out of the piece, zn being the
 * state at tick n (out of it); (M, b) = Stepper._forms of the event. The state at k is `zn`
 * itself with contact None (the caller's piece of zn), else `out` holding it with the new piece's
 * (contact, slip). None, nothing returned, when a transition it needs is not built yet or an
 * argument is not the plain array it takes: the caller's Python path runs instead. Python's
 * errors where its _locate raises them (int() of a NaN tick). */
static PyObject *model_locate(Model *m, PyObject *const *args, Py_ssize_t nargs)
{
    if (model_args(m, "locate", args, nargs, 8, OWN_PIECE) < 0)
        return NULL;
    const Piece *pc = (Piece *)args[0];
    PyObject *row = args[1], *bo = args[3];
    long n = PyLong_AsLong(args[5]);
    if (n == -1 && PyErr_Occurred())
        return NULL;
    Py_ssize_t nz = m->nz;
    if (!PyList_CheckExact(row) || !PyList_CheckExact(bo))
        Py_RETURN_NONE;
    Py_ssize_t j = PyList_GET_SIZE(bo);
    if (j < 1 || j > FORMS_MAX)
        Py_RETURN_NONE;
    double b[FORMS_MAX], ga[2 * FORMS_MAX], gb[2 * FORMS_MAX];
    if (list_doubles(bo, b, j) < 0)
        return NULL;
    const double *M = head_matrix(args[2], 2 * j, nz);
    const double *z0 = head_doubles(args[4], nz, 0), *zn0 = head_doubles(args[6], nz, 0);
    double *outp = head_doubles(args[7], nz, 1);
    if (M == NULL || z0 == NULL || zn0 == NULL || outp == NULL)
        Py_RETURN_NONE;

    /* The states: z (the bracket's low end), zn (its high end) point at the arguments or at three
     * of the scratch buffers; a new state goes into one neither holds; the fourth is
     * propagate's. */
    double *pool[3] = {m->ev, m->ev + nz, m->ev + 2 * nz}, *tmp = m->ev + 3 * nz;
    const double *z = z0, *zn = zn0;
    int cn = 0, sn = 0, have_ga = 0;
    long lo = 0, hi = n, k = 0;
#define FRESH() (pool[0] != z && pool[0] != zn ? pool[0] \
                 : (pool[1] != z && pool[1] != zn ? pool[1] : pool[2]))
    for (int it = 0; it < 4; it++) {
        if (hi - lo <= 1)
            goto answer;
        if (!have_ga) {
            gemv(M, 2 * j, nz, z, ga);
            have_ga = 1;
        }
        gemv(M, 2 * j, nz, zn, gb);
        int got = first_tick(ga, gb, b, j, hi - lo, &k);
        if (got < 0)
            return NULL;
        if (got == 0)
            break;
        k = lo + (k > 1 ? (k < hi - lo ? k : hi - lo) : (1 < hi - lo ? 1 : hi - lo));
        int c, s;
        if (k - 1 > lo) {               /* the ticks k−1 and k: the crossing between them */
            double *zb = FRESH();
            if (propagate(m, row, z, k - 1 - lo, zb, tmp))
                Py_RETURN_NONE;
            classify(m, pc, zb, &c, &s);
            if (c != pc->contact || s != pc->slip) {
                hi = k - 1;
                zn = zb;
                cn = c;
                sn = s;
                continue;
            }
            lo = k - 1;
            z = zb;
            have_ga = 0;
        }
        double *zk = FRESH();
        if (propagate(m, row, z, 1, zk, tmp))
            Py_RETURN_NONE;
        classify(m, pc, zk, &c, &s);
        if (c != pc->contact || s != pc->slip) {
            hi = k;
            zn = zk;
            cn = c;
            sn = s;
            goto answer;
        }
        lo = k;
        z = zk;
        have_ga = 0;
    }
    while (hi - lo > 1) {               /* bisection: the interval has the piece at lo, not at hi */
        long step = 1L << (63 - __builtin_clzl((unsigned long)(hi - lo - 1)));
        double *zm = FRESH();
        if (propagate(m, row, z, step, zm, tmp))
            Py_RETURN_NONE;
        int c, s;
        classify(m, pc, zm, &c, &s);
        if (c == pc->contact && s == pc->slip) {
            lo += step;
            z = zm;
        } else {
            hi = lo + step;
            zn = zm;
            cn = c;
            sn = s;
        }
    }
#undef FRESH
answer:
    if (zn == zn0)
        return Py_BuildValue("(lOOO)", hi, args[6], Py_None, Py_None);
    memcpy(outp, zn, sizeof(double) * (size_t)nz);
    if (sn == SLIP_NONE)
        return Py_BuildValue("(lOiO)", hi, args[7], cn, Py_None);
    return Py_BuildValue("(lOii)", hi, args[7], cn, sn);
}

static PyMethodDef model_methods[] = {
    {"period", (PyCFunction)(void (*)(void))model_period, METH_FASTCALL,
     "period(piece, z, zn, k, have_prev, h_prev, f_load) -> None | -1 | (contact, slip)"},
    {"propagate", (PyCFunction)(void (*)(void))model_propagate, METH_FASTCALL,
     "propagate(row, z, n, out) -> out | None: Stepper._propagate into out (None: not built)"},
    {"forces", (PyCFunction)(void (*)(void))model_forces, METH_FASTCALL,
     "forces(z, k, f_prev, h_prev, f_load) -> True | None: Stepper._forces into tails[k]"},
    {"classify", (PyCFunction)(void (*)(void))model_classify, METH_FASTCALL,
     "classify(piece, z) -> None | (contact, slip): Stepper._classify (None: stays)"},
    {"locate", (PyCFunction)(void (*)(void))model_locate, METH_FASTCALL,
     "locate(piece, row, M, b, z, n, zn, out) -> (k, state, contact, slip) | None: "
     "Stepper._locate (contact None: the state is zn, in its piece)"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject ModelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "labrig.sim._step.Model",
    .tp_basicsize = sizeof(Model),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Model(nz, nq, im, ih, iwm, tail, half_gap, split, drag, V, cd, P, tail0, tail1): "
              "one Stepper's layout and drag buffers.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)model_init,
    .tp_dealloc = (destructor)model_dealloc,
    .tp_methods = model_methods,
};

/* ---- Volts: Instruments.sample_volts -------------------------------------------------------- */

typedef struct {
    PyObject_HEAD
    Py_ssize_t i;                  /* the next row of the noise block (Instruments._i) */
    Py_ssize_t n, nz, block, ih;
    double a, rail, lsb, lo, hi;
    double limit_lo, limit_hi;     /* the limit switches (Instruments.limit_di) */
    int active_high, bit_lo, bit_hi;
    Py_buffer C, offsets, drift, xi, white;   /* C (n, nz); offsets, drift (n); xi, white (block, n) */
    double *y;
} Volts;

static void volts_dealloc(Volts *o)
{
    Py_buffer *b[] = {&o->C, &o->offsets, &o->drift, &o->xi, &o->white};
    for (int i = 0; i < 5; i++)
        if (b[i]->obj) PyBuffer_Release(b[i]);
    PyMem_Free(o->y);
    Py_TYPE(o)->tp_free((PyObject *)o);
}

static int volts_init(Volts *o, PyObject *args, PyObject *kw)
{
    PyObject *C, *off, *drift, *xi, *white;
    if (!PyArg_ParseTuple(args, "nnnOOOOOddddd(nddiii)", &o->n, &o->nz, &o->block, &C, &off,
                          &drift, &xi, &white, &o->a, &o->rail, &o->lsb, &o->lo, &o->hi, &o->ih,
                          &o->limit_lo, &o->limit_hi, &o->active_high, &o->bit_lo, &o->bit_hi))
        return -1;
    if (o->ih < 0 || o->ih >= o->nz || o->bit_lo < 0 || o->bit_lo > 62 || o->bit_hi < 0 ||
        o->bit_hi > 62) {
        PyErr_SetString(PyExc_ValueError, "labrig.sim._step: Volts: bad hub index or bit");
        return -1;
    }
    if (get_doubles(C, &o->C, o->n * o->nz, 0, "C") < 0 ||
        get_doubles(off, &o->offsets, o->n, 0, "offsets") < 0 ||
        get_doubles(drift, &o->drift, o->n, 1, "drift") < 0 ||
        get_doubles(xi, &o->xi, o->block * o->n, 0, "xi") < 0 ||
        get_doubles(white, &o->white, o->block * o->n, 0, "white") < 0)
        return -1;
    o->y = PyMem_Malloc(sizeof(double) * (size_t)(o->n > 0 ? o->n : 1));
    if (o->y == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

/* Volts.sample(z) -> (list, di) | None: Instruments.sample_volts' loop on the noise block's next
 * row (the drift updated, the row counted), and the limit switches' digital inputs at the hub
 * angle (Instruments.limit_di); None, nothing done, when the block is used up (refill it).
 * Volts.packed(z): the same, the volts as their packed doubles (bytes, native order: what
 * struct.pack("=nd") of the list gives) when every one is finite, else the list as sample's. */
static PyObject *volts_core(Volts *o, PyObject *const *args, Py_ssize_t nargs, int packed)
{
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "Volts.sample takes 1 argument");
        return NULL;
    }
    if (need_bound() < 0)
        return NULL;
    Py_ssize_t i = o->i;
    if (i < 0 || i >= o->block)
        Py_RETURN_NONE;
    Arg za;
    if (arg_get(&za, args[0], o->nz, 0, "z") < 0)
        return NULL;
    Py_ssize_t n = o->n;
    double *y = o->y;
    gemv(o->C.buf, n, o->nz, za.p, y);
    double theta = za.p[o->ih];
    arg_release(&za);
    int ah = o->active_high != 0;
    long di = ((long)((theta <= o->limit_lo) == ah) << o->bit_lo) |
              ((long)((theta >= o->limit_hi) == ah) << o->bit_hi);
    const double *off = o->offsets.buf;
    const double *xi = (double *)o->xi.buf + i * n, *w = (double *)o->white.buf + i * n;
    double *drift = o->drift.buf;
    double a = o->a, rail = o->rail, lsb = o->lsb, lo = o->lo, hi = o->hi;
    int finite = 1;
    /* y becomes the volts in place: each y[ch] is read once, before its volts are stored */
    for (Py_ssize_t ch = 0; ch < n; ch++) {
        double d = a * drift[ch];
        d += xi[ch];                       /* d = a·p + x */
        double add = off[ch] + d;
        add += w[ch];                      /* o + d + w, left to right */
        double v = y[ch] + add;
        v = v > rail ? rail : (v < -rail ? -rail : v);
        /* round(): half to even, and an int (no -0: Python's count 0 times lsb is +0.0) */
        double c = nearbyint(v / lsb) + 0.0;
        c = c < lo ? lo : (c > hi ? hi : c);
        drift[ch] = d;
        y[ch] = c * lsb;
        finite &= isfinite(y[ch]) != 0;    /* NaN passes the clamps (a state gone NaN) */
    }
    PyObject *out;
    if (packed && finite && n > 0) {
        out = PyBytes_FromStringAndSize((const char *)y, (Py_ssize_t)sizeof(double) * n);
        if (out == NULL)
            return NULL;
    } else {
        out = PyList_New(n);
        if (out == NULL)
            return NULL;
        for (Py_ssize_t ch = 0; ch < n; ch++) {
            PyObject *f = PyFloat_FromDouble(y[ch]);
            if (f == NULL) {
                Py_DECREF(out);
                return NULL;
            }
            PyList_SET_ITEM(out, ch, f);
        }
    }
    PyObject *dio = PyLong_FromLong(di);
    if (dio == NULL) {
        Py_DECREF(out);
        return NULL;
    }
    PyObject *pair = PyTuple_New(2);
    if (pair == NULL) {
        Py_DECREF(out);
        Py_DECREF(dio);
        return NULL;
    }
    PyTuple_SET_ITEM(pair, 0, out);
    PyTuple_SET_ITEM(pair, 1, dio);
    o->i = i + 1;
    return pair;
}

static PyObject *volts_sample(Volts *o, PyObject *const *args, Py_ssize_t nargs)
{
    return volts_core(o, args, nargs, 0);
}

static PyObject *volts_packed(Volts *o, PyObject *const *args, Py_ssize_t nargs)
{
    return volts_core(o, args, nargs, 1);
}

static PyMethodDef volts_methods[] = {
    {"sample", (PyCFunction)(void (*)(void))volts_sample, METH_FASTCALL,
     "sample(z) -> (volts, di) | None: the next noise row (None: the block is used up)"},
    {"packed", (PyCFunction)(void (*)(void))volts_packed, METH_FASTCALL,
     "packed(z) -> (bytes | volts, di) | None: sample's, the volts packed when all finite"},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef volts_members[] = {
    {"i", T_PYSSIZET, offsetof(Volts, i), 0, "the next row of the noise block"},
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject VoltsType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "labrig.sim._step.Volts",
    .tp_basicsize = sizeof(Volts),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Volts(n, nz, block, C, offsets, drift, xi, white, a, rail, lsb, lo, hi, "
              "(ih, limit_lo, limit_hi, active_high, bit_lo, bit_hi)): Instruments.sample_volts "
              "and limit_di over its buffers.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)volts_init,
    .tp_dealloc = (destructor)volts_dealloc,
    .tp_methods = volts_methods,
    .tp_members = volts_members,
};

/* ---- Track: TruthModel.drag_track's stroke bookkeeping -------------------------------------- */

typedef struct {
    PyObject_HEAD
    Py_ssize_t n, nz;
    double half_min;
    int started;
    Py_buffer UV, turn, sign, last, amp;   /* UV (2n, nz); the rest (n), amp the output */
    double *uv;
} Track;

static void track_dealloc(Track *o)
{
    Py_buffer *b[] = {&o->UV, &o->turn, &o->sign, &o->last, &o->amp};
    for (int i = 0; i < 5; i++)
        if (b[i]->obj) PyBuffer_Release(b[i]);
    PyMem_Free(o->uv);
    Py_TYPE(o)->tp_free((PyObject *)o);
}

static int track_init(Track *o, PyObject *args, PyObject *kw)
{
    PyObject *UV, *turn, *sign, *last, *amp;
    if (!PyArg_ParseTuple(args, "nndOOOOO", &o->n, &o->nz, &o->half_min, &UV, &turn, &sign,
                          &last, &amp))
        return -1;
    if (get_doubles(UV, &o->UV, 2 * o->n * o->nz, 0, "UV") < 0 ||
        get_doubles(turn, &o->turn, o->n, 1, "turn") < 0 ||
        get_doubles(sign, &o->sign, o->n, 1, "sign") < 0 ||
        get_doubles(last, &o->last, o->n, 1, "last") < 0 ||
        get_doubles(amp, &o->amp, o->n, 1, "amp") < 0)
        return -1;
    o->uv = PyMem_Malloc(sizeof(double) * (size_t)(2 * o->n > 0 ? 2 * o->n : 1));
    if (o->uv == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

static inline double sign_of(double x)
{
    return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : 0.0);
}

/* Track.track(z) -> bool: one sample's stroke bookkeeping (TruthModel.drag_track's loop); True
 * when some amplitude changed, the new amplitudes in `amp` (the caller updates C_d from them). */
static PyObject *track_track(Track *o, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "Track.track takes 1 argument");
        return NULL;
    }
    if (need_bound() < 0)
        return NULL;
    Arg za;
    if (arg_get(&za, args[0], o->nz, 0, "z") < 0)
        return NULL;
    Py_ssize_t n = o->n;
    double *uv = o->uv;
    gemv(o->UV.buf, 2 * n, o->nz, za.p, uv);
    arg_release(&za);
    const double *u = uv, *v = uv + n;
    double *turn = o->turn.buf, *sign = o->sign.buf, *last = o->last.buf, *amp = o->amp.buf;
    if (!o->started) {                   /* the first sample: still air, no stroke yet */
        for (Py_ssize_t j = 0; j < n; j++) {
            turn[j] = u[j];
            sign[j] = sign_of(v[j]);
            last[j] = INFINITY;
        }
        o->started = 1;
        Py_RETURN_FALSE;
    }
    int changed = 0;
    memcpy(amp, last, sizeof(double) * (size_t)n);
    for (Py_ssize_t j = 0; j < n; j++) {
        double vj = v[j], sj = sign[j];
        if (sj == 0.0)
            sj = sign[j] = sign_of(vj);
        double h = 0.5 * fabs(u[j] - turn[j]);
        if (vj * sj < 0.0 && h >= o->half_min) {
            amp[j] = last[j] = h;
            turn[j] = u[j];
            sign[j] = -sj;
            changed = 1;
        } else if (h > last[j]) {
            amp[j] = h;
            changed = 1;
        }
    }
    return PyBool_FromLong(changed);
}

static PyMethodDef track_methods[] = {
    {"track", (PyCFunction)(void (*)(void))track_track, METH_FASTCALL,
     "track(z) -> bool: the stroke bookkeeping of one sample (amp holds the amplitudes)"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject TrackType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "labrig.sim._step.Track",
    .tp_basicsize = sizeof(Track),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Track(n, nz, half_min, UV, turn, sign, last, amp): TruthModel.drag_track's "
              "bookkeeping over its buffers.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)track_init,
    .tp_dealloc = (destructor)track_dealloc,
    .tp_methods = track_methods,
};

/* ---- kc_cd: TruthModel._update_cd ------------------------------------------------------------ */

/* kc_cd(amp, out, a, s, cd_lo, cd_hi) -> True | None
 *
 * TruthModel._update_cd element by element: kc = maximum(amp·s, 1e-12), cd = minimum(maximum(
 * a·kc^(−1/3), cd_lo), cd_hi) into out, numpy's operations one at a time (maximum and minimum
 * NaN-propagating, as numpy's; the power through libm's pow, numpy's npy_pow where its power
 * loop is not a SIMD one: labrig.sim.kernels checks the two agree before it hands this out).
 * None, nothing written, when an array is not the plain 1-d float64 one (out writable). */
static PyObject *step_kc_cd(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "kc_cd takes 6 arguments");
        return NULL;
    }
    double a = PyFloat_AsDouble(args[2]), sc = PyFloat_AsDouble(args[3]);
    double lo = PyFloat_AsDouble(args[4]), hi = PyFloat_AsDouble(args[5]);
    if (PyErr_Occurred())
        return NULL;
    Py_ssize_t n = PyObject_Length(args[0]);
    if (n < 0) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    Arg amp, out;
    if (arg_get(&amp, args[0], n, 0, "amp") < 0) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    if (arg_get(&out, args[1], n, 1, "out") < 0) {
        PyErr_Clear();
        arg_release(&amp);
        Py_RETURN_NONE;
    }
    const double e = -1.0 / 3.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        double kc = amp.p[i] * sc;
        kc = (kc >= 1e-12 || isnan(kc)) ? kc : 1e-12;        /* np.maximum(kc, 1e-12) */
        double cd = a * pow(kc, e);
        cd = (cd >= lo || isnan(cd)) ? cd : lo;               /* np.maximum(cd, cd_lo) */
        cd = (cd <= hi || isnan(cd)) ? cd : hi;               /* np.minimum(cd, cd_hi) */
        out.p[i] = cd;
    }
    arg_release(&amp);
    arg_release(&out);
    Py_RETURN_TRUE;
}

/* ---- drive: RigSim._apply's live command ------------------------------------------------------ */

/* drive(v, lsb, lo, hi, gain, v_max, z, nz, iu) -> float | None
 *
 * RigSim._apply's live amplifier on the accepted motor-channel DAC volts v: the DAC's count
 * round(v / lsb) (Python's round: half to even, an int, so a count of 0 is +0.0), clipped to
 * [lo, hi], times lsb; times the motor gain; clamped to ±v_max as max(-v_max, min(v_max, .)) is;
 * stored into z[iu] (Stepper.set_drive's held volts). Returns e_a. None, nothing stored, when the
 * count is not finite (Python's round raises there: the caller's Python path does) or z is not
 * the plain writable 1-d float64 one. */
static PyObject *step_drive(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "drive takes 9 arguments");
        return NULL;
    }
    if (!PyFloat_CheckExact(args[0]))
        Py_RETURN_NONE;
    double v = PyFloat_AS_DOUBLE(args[0]);
    double lsb = PyFloat_AsDouble(args[1]), lo = PyFloat_AsDouble(args[2]);
    double hi = PyFloat_AsDouble(args[3]), gain = PyFloat_AsDouble(args[4]);
    double v_max = PyFloat_AsDouble(args[5]);
    Py_ssize_t nz = PyLong_AsSsize_t(args[7]), iu = PyLong_AsSsize_t(args[8]);
    if (PyErr_Occurred())
        return NULL;
    if (iu < 0 || iu >= nz)
        Py_RETURN_NONE;
    double c = v / lsb;
    if (!isfinite(c))
        Py_RETURN_NONE;
    c = nearbyint(c) + 0.0;
    c = c < lo ? lo : (c > hi ? hi : c);
    double dac = c * lsb;
    double e_a = gain * dac;
    e_a = e_a < v_max ? e_a : v_max;
    e_a = e_a > -v_max ? e_a : -v_max;
    Arg z;
    if (arg_get(&z, args[6], nz, 1, "z") < 0) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    z.p[iu] = e_a;
    arg_release(&z);
    return PyFloat_FromDouble(e_a);
}

/* ---- the module ------------------------------------------------------------------------------ */

static PyMethodDef step_methods[] = {
    {"bind", step_bind, METH_VARARGS,
     "bind(path, dgemv_symbol, ddot_symbol): the BLAS of an already loaded library (numpy's)"},
    {"layout", step_layout, METH_VARARGS,
     "layout(ndarray, float64, probes) -> bool: read 1-d float64 arrays' data from their head"},
    {"gemv", step_gemv, METH_VARARGS, "gemv(A, m, n, x, y): y = A x through the bound BLAS"},
    {"dot", step_dot, METH_VARARGS, "dot(a, b) -> float through the bound BLAS"},
    {"first_tick", (PyCFunction)(void (*)(void))step_first_tick, METH_FASTCALL,
     "first_tick(ga, gb, b, n) -> int | None: Stepper._first_tick on lists of floats"},
    {"kc_cd", (PyCFunction)(void (*)(void))step_kc_cd, METH_FASTCALL,
     "kc_cd(amp, out, a, s, cd_lo, cd_hi) -> True | None: TruthModel._update_cd into out"},
    {"drive", (PyCFunction)(void (*)(void))step_drive, METH_FASTCALL,
     "drive(v, lsb, lo, hi, gain, v_max, z, nz, iu) -> float | None: RigSim._apply's live "
     "command, stored into z[iu]"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef step_module = {
    PyModuleDef_HEAD_INIT, "labrig.sim._step",
    "The simulated rig's plain sample period, compiled (see labrig.sim.kernels).", -1,
    step_methods,
};

PyMODINIT_FUNC PyInit__step(void)
{
    if (PyType_Ready(&PieceType) < 0 || PyType_Ready(&ModelType) < 0 ||
        PyType_Ready(&VoltsType) < 0 || PyType_Ready(&TrackType) < 0)
        return NULL;
    PyObject *mod = PyModule_Create(&step_module);
    if (mod == NULL)
        return NULL;
    Py_INCREF(&PieceType);
    Py_INCREF(&ModelType);
    Py_INCREF(&VoltsType);
    Py_INCREF(&TrackType);
    if (PyModule_AddObject(mod, "Piece", (PyObject *)&PieceType) < 0 ||
        PyModule_AddObject(mod, "Model", (PyObject *)&ModelType) < 0 ||
        PyModule_AddObject(mod, "Volts", (PyObject *)&VoltsType) < 0 ||
        PyModule_AddObject(mod, "Track", (PyObject *)&TrackType) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
