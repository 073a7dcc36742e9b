/* The damped Gauss-Newton step of tiltcal.solve.normal_equations.FreeNormalEquations.step, through the Schur
 * complement over the poses (the module docstring of normal_equations.py):
 *
 *     S = U + mu I - sum_v Y_v W_v^T,  Y_v = W_v (V_v + mu I)^-1,
 *     S dc = g_c - sum_v Y_v g_v,      dp_v = (V_v + mu I)^-1 (g_v - W_v^T dc).
 *
 * Every solve is an LU factorisation with partial pivoting (LAPACK's gesv, as numpy.linalg.solve), so a system
 * is refused only where NumPy's would be. Plain C99 and CPython's buffer API.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

enum { POSE = 6 };

/* LU of the n x n row-major a in place, pivots in piv; 0 when a pivot is exactly 0 or not finite. */
static int lu(double *a, int n, int *piv)
{
    for (int k = 0; k < n; k++) {
        int p = k;
        for (int i = k + 1; i < n; i++)
            if (fabs(a[i * n + k]) > fabs(a[p * n + k]))
                p = i;
        piv[k] = p;
        if (a[p * n + k] == 0.0 || !isfinite(a[p * n + k]))
            return 0;
        if (p != k)
            for (int j = 0; j < n; j++) {
                const double t = a[k * n + j];
                a[k * n + j] = a[p * n + j], a[p * n + j] = t;
            }
        const double inv = 1.0 / a[k * n + k];
        for (int i = k + 1; i < n; i++) {
            const double f = a[i * n + k] *= inv;
            for (int j = k + 1; j < n; j++)
                a[i * n + j] -= f * a[k * n + j];
        }
    }
    return 1;
}

/* Solve (LU) x = b in place for b of n entries. */
static void lu_solve(const double *a, int n, const int *piv, double *b)
{
    for (int k = 0; k < n; k++) { /* P b: the rows were swapped whole, so every swap comes first */
        const double t = b[piv[k]];
        b[piv[k]] = b[k], b[k] = t;
    }
    for (int k = 0; k < n; k++)
        for (int i = k + 1; i < n; i++)
            b[i] -= a[i * n + k] * b[k];
    for (int k = n - 1; k >= 0; k--) {
        for (int j = k + 1; j < n; j++)
            b[k] -= a[k * n + j] * b[j];
        b[k] /= a[k * n + k];
    }
}

static int get(PyObject *obj, Py_buffer *view, int writable, Py_ssize_t items, const char *name)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0)) < 0)
        return -1;
    if (view->len != items * (Py_ssize_t)sizeof(double)) {
        PyErr_Format(PyExc_ValueError, "%s: %zd bytes, expected %zd", name, view->len, items * 8);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

PyDoc_STRVAR(damped_step_doc,
"damped_step(u, w, v, g_c, g_p, mu, dc, dp) -> bool\n\n"
"The step of the damped system (module comment): u (C, C), w (V, C, 6), v (V, 6, 6), g_c (C,), g_p (V, 6),\n"
"float64 and C-contiguous; writes dc (C,) and dp (V, 6). False, with dc and dp undefined, when a damped\n"
"block or the Schur complement is singular.");

enum { N_ARRAYS = 7 };

static PyObject *damped_step(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o[N_ARRAYS];
    double mu;
    if (!PyArg_ParseTuple(args, "OOOOOdOO", &o[0], &o[1], &o[2], &o[3], &o[4], &mu, &o[5], &o[6]))
        return NULL;
    Py_buffer b[N_ARRAYS];
    int got = 0, ok = 0;
    PyObject *result = NULL;
    double *work = NULL;
    int *pivots = NULL;
    if (PyObject_GetBuffer(o[3], &b[3], PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    got |= 1 << 3;
    const Py_ssize_t c = b[3].len / 8;
    if (PyObject_GetBuffer(o[4], &b[4], PyBUF_C_CONTIGUOUS) < 0)
        goto done;
    got |= 1 << 4;
    const Py_ssize_t n_views = b[4].len / (8 * POSE);
    if (get(o[0], &b[0], 0, c * c, "u") < 0) goto done;
    got |= 1 << 0;
    if (get(o[1], &b[1], 0, n_views * c * POSE, "w") < 0) goto done;
    got |= 1 << 1;
    if (get(o[2], &b[2], 0, n_views * POSE * POSE, "v") < 0) goto done;
    got |= 1 << 2;
    if (get(o[5], &b[5], 1, c, "dc") < 0) goto done;
    got |= 1 << 5;
    if (get(o[6], &b[6], 1, n_views * POSE, "dp") < 0) goto done;
    got |= 1 << 6;
    /* per view: the LU of V_v + mu I, Y_v^T = (V_v + mu I)^-1 W_v^T (6 x C); then S (C x C) and its rhs */
    const Py_ssize_t per_view = POSE * POSE + POSE * c;
    work = malloc(sizeof(double) * (n_views * per_view + c * c + c + POSE + 1));
    pivots = malloc(sizeof(int) * (n_views * POSE + c + 1));
    if (!work || !pivots) {
        PyErr_NoMemory();
        goto done;
    }
    const double *u = b[0].buf, *w = b[1].buf, *v = b[2].buf, *g_c = b[3].buf, *g_p = b[4].buf;
    double *dc = b[5].buf, *dp = b[6].buf;
    Py_BEGIN_ALLOW_THREADS
    double *s = work + n_views * per_view, *rhs = s + c * c, *tmp = rhs + c;
    int *s_piv = pivots + n_views * POSE;
    memcpy(s, u, sizeof(double) * c * c);
    for (Py_ssize_t i = 0; i < c; i++)
        s[i * c + i] += mu;
    memcpy(rhs, g_c, sizeof(double) * c);
    ok = 1;
    for (Py_ssize_t k = 0; k < n_views && ok; k++) {
        double *lu_v = work + k * per_view, *yt = lu_v + POSE * POSE;  /* yt: (6, C) */
        int *piv = pivots + k * POSE;
        const double *wk = w + k * c * POSE, *gk = g_p + k * POSE;
        memcpy(lu_v, v + k * POSE * POSE, sizeof(double) * POSE * POSE);
        for (int i = 0; i < POSE; i++)
            lu_v[i * POSE + i] += mu;
        if (!(ok = lu(lu_v, POSE, piv)))
            break;
        for (Py_ssize_t j = 0; j < c; j++) { /* column j of Y_v^T solves (V + mu I) y = W_v[j, :] */
            for (int i = 0; i < POSE; i++)
                tmp[i] = wk[j * POSE + i];
            lu_solve(lu_v, POSE, piv, tmp);
            for (int i = 0; i < POSE; i++)
                yt[i * c + j] = tmp[i];
        }
        for (Py_ssize_t i = 0; i < c; i++) {
            double acc = 0.0;
            for (int m = 0; m < POSE; m++)
                acc += yt[m * c + i] * gk[m];
            rhs[i] -= acc;
            for (Py_ssize_t j = 0; j < c; j++) {
                double sum = 0.0;
                for (int m = 0; m < POSE; m++)
                    sum += yt[m * c + i] * wk[j * POSE + m];
                s[i * c + j] -= sum;
            }
        }
    }
    if (ok && (ok = lu(s, (int)c, s_piv))) {
        lu_solve(s, (int)c, s_piv, rhs);
        memcpy(dc, rhs, sizeof(double) * c);
        for (Py_ssize_t k = 0; k < n_views; k++) { /* dp_v = (V_v + mu I)^-1 (g_v - W_v^T dc) */
            const double *lu_v = work + k * per_view, *wk = w + k * c * POSE, *gk = g_p + k * POSE;
            for (int i = 0; i < POSE; i++) {
                double acc = gk[i];
                for (Py_ssize_t j = 0; j < c; j++)
                    acc -= wk[j * POSE + i] * dc[j];
                tmp[i] = acc;
            }
            lu_solve(lu_v, POSE, pivots + k * POSE, tmp);
            memcpy(dp + k * POSE, tmp, sizeof(double) * POSE);
        }
    }
    Py_END_ALLOW_THREADS
    result = PyBool_FromLong(ok);
done:
    free(work);
    free(pivots);
    for (int k = 0; k < N_ARRAYS; k++)
        if (got & (1 << k))
            PyBuffer_Release(&b[k]);
    return result;
}

static PyMethodDef methods[] = {
    {"damped_step", damped_step, METH_VARARGS, damped_step_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_schur",
    "The compiled damped Schur-complement step of tiltcal.solve.normal_equations (see _schur.c).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__schur(void)
{
    return PyModule_Create(&module);
}
