/* The damped Gauss-Newton step of tiltcal.solve.normal_equations.FreeNormalEquations.step, through the Schur
 * complement over the poses (the module docstring of normal_equations.py):
 *
 *     S = U + mu I - sum_v Y_v W_v^T,  Y_v = W_v (V_v + mu I)^-1,
 *     S dc = g_c - sum_v Y_v g_v,      dp_v = (V_v + mu I)^-1 (g_v - W_v^T dc).
 *
 * Every solve is an LU factorisation with partial pivoting (LAPACK's gesv, as numpy.linalg.solve), so a system
 * is refused only where NumPy's would be. Plain C99 and CPython's buffer API.
 */
#include "../_buffers.h"
#include <math.h>
#include <stdlib.h>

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

/* The doubles schur_solve's work holds: each view's LU and Y^T, then S, its right-hand side and a 6-vector. */
static Py_ssize_t work_doubles(Py_ssize_t c, Py_ssize_t n_views)
{
    return n_views * (POSE * POSE + POSE * c) + c * c + c + POSE + 1;
}

/* The step of the damped system (file comment) on u (c, c), w (V, c, 6), v (V, 6, 6), g_c, g_p into dc, dp; work
 * holds work_doubles(c, V) doubles, pivots V 6 + c ints. 0 when a damped block or S is singular. */
static int schur_solve(const double *u, const double *w, const double *v, const double *g_c, const double *g_p,
                       Py_ssize_t c, Py_ssize_t n_views, double mu, double *dc, double *dp, double *work, int *pivots)
{
    const Py_ssize_t per_view = POSE * POSE + POSE * c;
    double *s = work + n_views * per_view, *rhs = s + c * c, *tmp = rhs + c;
    int *s_piv = pivots + n_views * POSE;
    memcpy(s, u, sizeof(double) * c * c);
    for (Py_ssize_t i = 0; i < c; i++)
        s[i * c + i] += mu;
    memcpy(rhs, g_c, sizeof(double) * c);
    for (Py_ssize_t k = 0; k < n_views; k++) {
        double *lu_v = work + k * per_view, *yt = lu_v + POSE * POSE; /* yt = (V + mu I)^-1 W^T: (6, c) */
        int *piv = pivots + k * POSE;
        const double *wk = w + k * c * POSE, *gk = g_p + k * POSE;
        memcpy(lu_v, v + k * POSE * POSE, sizeof(double) * POSE * POSE);
        for (int i = 0; i < POSE; i++)
            lu_v[i * POSE + i] += mu;
        if (!lu(lu_v, POSE, piv))
            return 0;
        for (Py_ssize_t j = 0; j < c; j++) { /* column j of Y^T solves (V + mu I) y = W[j, :] */
            for (int i = 0; i < POSE; i++)
                tmp[i] = wk[j * POSE + i];
            lu_solve(lu_v, POSE, piv, tmp);
            for (int i = 0; i < POSE; i++)
                yt[i * c + j] = tmp[i];
        }
        for (Py_ssize_t i = 0; i < c; i++) { /* S -= Y W^T, rhs -= Y g_v */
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
    if (!lu(s, (int)c, s_piv))
        return 0;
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
    return 1;
}

/* The Jacobi scale of a parameter (normal_equations._scale): sqrt of its curvature, 1 where it is fixed, the data
 * do not touch it or the curvature is not finite. */
static double scale_of(double curvature, double is_free)
{
    if (!(is_free != 0.0 && curvature > 0.0))
        return 1.0;
    const double d = sqrt(curvature);
    return isfinite(d) ? d : 1.0;
}

/* The arrays of a call: u w v g_c g_p, then per entry point its own. */
typedef struct {
    Py_buffer b[9];
    int got;
} Buffers;

static void release(Buffers *bufs)
{
    release_buffers(bufs->b, bufs->got, 9);
}

/* u, w, v, g_c, g_p into bufs->b[0..4]; c and V from g_c and g_p. -1 on error. */
static int get_system(PyObject **o, Buffers *bufs, Py_ssize_t *c, Py_ssize_t *n_views)
{
    Py_buffer *b = bufs->b;
    if (get_buffer(o[3], &b[3], 0, -1, FLOAT64, "g_c") < 0)
        return -1;
    bufs->got |= 1 << 3;
    if (get_buffer(o[4], &b[4], 0, -1, FLOAT64, "g_p") < 0)
        return -1;
    bufs->got |= 1 << 4;
    *c = b[3].len / 8, *n_views = b[4].len / (8 * POSE);
    if (*c < 1 || *c > 4096 || b[4].len != *n_views * POSE * 8) {
        PyErr_SetString(PyExc_ValueError, "g_c needs 1 to 4096 intrinsics and g_p 6 entries a view");
        return -1;
    }
    if (get_buffer(o[0], &b[0], 0, *c * *c, FLOAT64, "u") < 0) return -1;
    bufs->got |= 1 << 0;
    if (get_buffer(o[1], &b[1], 0, *n_views * *c * POSE, FLOAT64, "w") < 0) return -1;
    bufs->got |= 1 << 1;
    if (get_buffer(o[2], &b[2], 0, *n_views * POSE * POSE, FLOAT64, "v") < 0) return -1;
    bufs->got |= 1 << 2;
    return 0;
}

PyDoc_STRVAR(damped_step_doc,
"damped_step(u, w, v, g_c, g_p, mu, dc, dp) -> bool\n\n"
"The step of the damped system (file comment): u (C, C), w (V, C, 6), v (V, 6, 6), g_c (C,), g_p (V, 6),\n"
"float64 and C-contiguous; writes dc (C,) and dp (V, 6). False, with dc and dp undefined, when a damped\n"
"block or the Schur complement is singular.");

static PyObject *damped_step(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o[7];
    double mu;
    if (!PyArg_ParseTuple(args, "OOOOOdOO", &o[0], &o[1], &o[2], &o[3], &o[4], &mu, &o[5], &o[6]))
        return NULL;
    Buffers bufs = {.got = 0};
    Py_buffer *b = bufs.b;
    PyObject *result = NULL;
    double *work = NULL;
    int *pivots = NULL;
    Py_ssize_t c, n_views;
    if (get_system(o, &bufs, &c, &n_views) < 0) goto done;
    if (get_buffer(o[5], &b[5], 1, c, FLOAT64, "dc") < 0) goto done;
    bufs.got |= 1 << 5;
    if (get_buffer(o[6], &b[6], 1, n_views * POSE, FLOAT64, "dp") < 0) goto done;
    bufs.got |= 1 << 6;
    work = malloc(sizeof(double) * work_doubles(c, n_views));
    pivots = malloc(sizeof(int) * (n_views * POSE + c + 1));
    if (!work || !pivots) {
        PyErr_NoMemory();
        goto done;
    }
    int ok;
    Py_BEGIN_ALLOW_THREADS
    ok = schur_solve(b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf, c, n_views, mu, b[5].buf, b[6].buf, work,
                     pivots);
    Py_END_ALLOW_THREADS
    result = PyBool_FromLong(ok);
done:
    free(work);
    free(pivots);
    release(&bufs);
    return result;
}

PyDoc_STRVAR(scaled_step_doc,
"scaled_step(u, w, v, g_c, g_p, free_c, free_p, mu, step) -> float or None\n\n"
"NormalEquations.free(mask).step(mu) in one call: the system of the free parameters (free_c (C,), free_p\n"
"(V, 6), float64 1 or 0) Jacobi-scaled as normal_equations.py's free() scales it, its damped step written into\n"
"step (C + 6 V,) in the parameters' units (0 where fixed); returns the decrease of |r|^2 the linear model\n"
"predicts, or None when the damped system is singular.");

static PyObject *scaled_step(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o[8];
    double mu;
    if (!PyArg_ParseTuple(args, "OOOOOOOdO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &mu, &o[7]))
        return NULL;
    Buffers bufs = {.got = 0};
    Py_buffer *b = bufs.b;
    PyObject *result = NULL;
    double *mem = NULL;
    int *pivots = NULL;
    Py_ssize_t c, n_views;
    if (get_system(o, &bufs, &c, &n_views) < 0) goto done;
    if (get_buffer(o[5], &b[5], 0, c, FLOAT64, "free_c") < 0) goto done;
    bufs.got |= 1 << 5;
    if (get_buffer(o[6], &b[6], 0, n_views * POSE, FLOAT64, "free_p") < 0) goto done;
    bufs.got |= 1 << 6;
    if (get_buffer(o[7], &b[7], 1, c + n_views * POSE, FLOAT64, "step") < 0) goto done;
    bufs.got |= 1 << 7;
    /* the scaled system (u w v g_c g_p), its scales (d_c, d_p), then the solver's work */
    const Py_ssize_t n_p = n_views * POSE, system = c * c + n_views * c * POSE + n_views * POSE * POSE + c + n_p;
    mem = malloc(sizeof(double) * (system + c + n_p + work_doubles(c, n_views)));
    pivots = malloc(sizeof(int) * (n_views * POSE + c + 1));
    if (!mem || !pivots) {
        PyErr_NoMemory();
        goto done;
    }
    int ok;
    double predicted = 0.0;
    Py_BEGIN_ALLOW_THREADS
    const double *u = b[0].buf, *w = b[1].buf, *v = b[2].buf, *g_c = b[3].buf, *g_p = b[4].buf;
    const double *free_c = b[5].buf, *free_p = b[6].buf;
    double *us = mem, *ws = us + c * c, *vs = ws + n_views * c * POSE, *gcs = vs + n_views * POSE * POSE;
    double *gps = gcs + c, *d_c = gps + n_p, *d_p = d_c + c, *work = d_p + n_p, *step = b[7].buf;
    for (Py_ssize_t i = 0; i < c; i++)
        d_c[i] = scale_of(u[i * c + i], free_c[i]);
    for (Py_ssize_t i = 0; i < n_p; i++)
        d_p[i] = scale_of(v[i * POSE + i % POSE], free_p[i]);
    /* unit curvature (0 where the data do not touch a free parameter); a fixed parameter an identity row */
    for (Py_ssize_t i = 0; i < c; i++) {
        for (Py_ssize_t j = 0; j < c; j++)
            us[i * c + j] = free_c[i] * free_c[j] != 0.0 ? u[i * c + j] / (d_c[i] * d_c[j]) : 0.0;
        if (free_c[i] == 0.0)
            us[i * c + i] = 1.0;
        gcs[i] = free_c[i] != 0.0 ? g_c[i] / d_c[i] : 0.0;
    }
    for (Py_ssize_t k = 0; k < n_views; k++) {
        const double *fp = free_p + k * POSE, *dp_k = d_p + k * POSE;
        for (Py_ssize_t i = 0; i < c; i++)
            for (int m = 0; m < POSE; m++) {
                const Py_ssize_t at = (k * c + i) * POSE + m;
                ws[at] = free_c[i] * fp[m] != 0.0 ? w[at] / (d_c[i] * dp_k[m]) : 0.0;
            }
        for (int i = 0; i < POSE; i++) {
            for (int m = 0; m < POSE; m++) {
                const Py_ssize_t at = (k * POSE + i) * POSE + m;
                vs[at] = fp[i] * fp[m] != 0.0 ? v[at] / (dp_k[i] * dp_k[m]) : 0.0;
            }
            if (fp[i] == 0.0)
                vs[(k * POSE + i) * POSE + i] = 1.0;
            gps[k * POSE + i] = fp[i] != 0.0 ? g_p[k * POSE + i] / dp_k[i] : 0.0;
        }
    }
    double *h = step; /* the scaled step first, then back to the parameters' units */
    ok = schur_solve(us, ws, vs, gcs, gps, c, n_views, mu, h, h + c, work, pivots);
    if (ok) {
        /* 2 h^T g - h^T A h = h'^T g' + mu |h'|^2 in scaled units ((A' + mu I) h' = g') */
        for (Py_ssize_t i = 0; i < c + n_p; i++) {
            const double g = i < c ? gcs[i] : gps[i - c];
            predicted += h[i] * g + mu * h[i] * h[i];
        }
        for (Py_ssize_t i = 0; i < c; i++)
            h[i] = free_c[i] != 0.0 ? h[i] / d_c[i] : 0.0;
        for (Py_ssize_t i = 0; i < n_p; i++)
            h[c + i] = free_p[i] != 0.0 ? h[c + i] / d_p[i] : 0.0;
    }
    Py_END_ALLOW_THREADS
    if (ok)
        result = PyFloat_FromDouble(predicted);
    else {
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    free(mem);
    free(pivots);
    release(&bufs);
    return result;
}

static PyMethodDef methods[] = {
    {"damped_step", damped_step, METH_VARARGS, damped_step_doc},
    {"scaled_step", scaled_step, METH_VARARGS, scaled_step_doc},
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
