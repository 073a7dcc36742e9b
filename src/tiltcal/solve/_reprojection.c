/* The reprojection kernel of tiltcal.solve.refine: in one pass over the points of every view, the residuals
 * and each view's block of J^T J and J^T r (docs/model.md section 5).
 *
 * The projection and its derivatives are those of tiltcal.model.camera.project_lens_jacobian (docs/model.md
 * section 2), which is the NumPy reference the tests hold this kernel to. Plain C99 and the CPython API
 * (buffers, no NumPy headers): `pip install .` builds it with the system's C compiler.
 */
#include "../_buffers.h"
#include <math.h>

/* LENS_PARAMETER_NAMES: lambda u0 v0 k1 k2 k3 k4 k5 k6 p1 p2 s1 s2 s3 s4 rho sigma */
enum { N_LENS = 17, POSE = 6, MAX_BLOCK = N_LENS + POSE };

/* Which groups of lens parameters a fit estimates (their derivatives are computed, the others are not). */
typedef struct {
    int radial, rational, tangential, prism, tilt;
} Wanted;

/* Pixel (x, y) of a lens-frame point, and when d_lens is not NULL its derivatives with respect to the lens
 * parameters of the groups wanted (d_lens[k][axis]; lambda, u0, v0 always) and to the point (d_point[k][axis]).
 * lens: the 17 parameters, then sx, sy; tilt: R, dR/drho, dR/dsigma (row-major 3x3 each). */
static void project(const double *lens, const double *tilt, const double *p, double *pixel,
                    double (*d_lens)[2], double (*d_point)[2], Wanted want)
{
    const double lam = lens[0], u0 = lens[1], v0 = lens[2];
    const double k1 = lens[3], k2 = lens[4], k3 = lens[5], k4 = lens[6], k5 = lens[7], k6 = lens[8];
    const double p1 = lens[9], p2 = lens[10], s1 = lens[11], s2 = lens[12], s3 = lens[13], s4 = lens[14];
    const double sx = lens[17], sy = lens[18], isx = 1.0 / sx, isy = 1.0 / sy;
    const double *r = tilt;
    const double iz = 1.0 / p[2], nx = p[0] * iz, ny = p[1] * iz;
    const double qx = lam * nx, qy = lam * ny;  /* the ideal frontal point Q_f */
    const double r2 = qx * qx + qy * qy, r4 = r2 * r2;
    const double inv_b = 1.0 / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)));
    const double rad = (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) * inv_b;
    const double xy2 = 2.0 * qx * qy;
    const double pfx = qx * rad + p1 * xy2 + p2 * (r2 + 2.0 * qx * qx) + r2 * (s1 + s2 * r2);
    const double pfy = qy * rad + p1 * (r2 + 2.0 * qy * qy) + p2 * xy2 + r2 * (s3 + s4 * r2);
    /* the ray through (P_f, lambda) meets the sensor: m = R (P_f, lambda), x = lambda (r33 m1/m3 - r13) */
    const double m0 = r[0] * pfx + r[1] * pfy + r[2] * lam;
    const double m1 = r[3] * pfx + r[4] * pfy + r[5] * lam;
    const double m2 = r[6] * pfx + r[7] * pfy + r[8] * lam;
    const double im2 = 1.0 / m2, rx = m0 * im2, ry = m1 * im2;
    const double x = lam * (r[8] * rx - r[2]), y = lam * (r[8] * ry - r[5]);
    pixel[0] = x / sx + u0;
    pixel[1] = y / sy + v0;
    if (!d_lens)
        return;
    /* dP_f / dQ */
    const double d_rad = (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2) - rad * (k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2))) * inv_b;
    const double g = 2.0 * d_rad, cross = 2.0 * (p1 * qx + p2 * qy);
    const double sp = 2.0 * (s1 + 2.0 * s2 * r2), tp = 2.0 * (s3 + 2.0 * s4 * r2);
    const double j00 = rad + g * qx * qx + 2.0 * p1 * qy + 6.0 * p2 * qx + sp * qx;
    const double j01 = g * qx * qy + cross + sp * qy;
    const double j10 = g * qx * qy + cross + tp * qx;
    const double j11 = rad + g * qy * qy + 6.0 * p1 * qy + 2.0 * p2 * qx + tp * qy;
    /* D = d(x, y) / dP_f, E = D dP_f/dQ */
    const double c = lam * r[8] * im2;
    const double dx0 = c * (r[0] - rx * r[6]), dx1 = c * (r[1] - rx * r[7]);
    const double dy0 = c * (r[3] - ry * r[6]), dy1 = c * (r[4] - ry * r[7]);
    const double ex0 = dx0 * j00 + dx1 * j10, ex1 = dx0 * j01 + dx1 * j11;
    const double ey0 = dy0 * j00 + dy1 * j10, ey1 = dy0 * j01 + dy1 * j11;
#define THROUGH_PF(k, ax, ay)                                  \
    do {                                                       \
        const double ax_ = (ax), ay_ = (ay);                   \
        d_lens[k][0] = (dx0 * ax_ + dx1 * ay_) * isx;          \
        d_lens[k][1] = (dy0 * ax_ + dy1 * ay_) * isy;          \
    } while (0)
    d_lens[0][0] = (ex0 * nx + ex1 * ny + c * (r[2] - rx * r[8]) + x / lam) * isx;
    d_lens[0][1] = (ey0 * nx + ey1 * ny + c * (r[5] - ry * r[8]) + y / lam) * isy;
    d_lens[1][0] = 1.0, d_lens[1][1] = 0.0;
    d_lens[2][0] = 0.0, d_lens[2][1] = 1.0;
    if (want.radial) {
        double power = inv_b;
        for (int n = 0; n < 3; n++) { /* k1..k3: dP_f = Q r^(2n) / b */
            power *= r2;
            THROUGH_PF(3 + n, qx * power, qy * power);
        }
    }
    if (want.rational) {
        double power = -rad * inv_b;
        for (int n = 0; n < 3; n++) { /* k4..k6: dP_f = -Q rad r^(2n) / b */
            power *= r2;
            THROUGH_PF(6 + n, qx * power, qy * power);
        }
    }
    if (want.tangential) {
        THROUGH_PF(9, xy2, r2 + 2.0 * qy * qy);
        THROUGH_PF(10, r2 + 2.0 * qx * qx, xy2);
    }
    if (want.prism) {
        THROUGH_PF(11, r2, 0.0);
        THROUGH_PF(12, r4, 0.0);
        THROUGH_PF(13, 0.0, r2);
        THROUGH_PF(14, 0.0, r4);
    }
#undef THROUGH_PF
    for (int t = 0; t < 2 * want.tilt; t++) { /* rho, sigma */
        const double *dr = tilt + 9 * (t + 1);
        const double e0 = dr[0] * pfx + dr[1] * pfy + dr[2] * lam;
        const double e1 = dr[3] * pfx + dr[4] * pfy + dr[5] * lam;
        const double e2 = dr[6] * pfx + dr[7] * pfy + dr[8] * lam;
        d_lens[15 + t][0] = (c * (e0 - rx * e2) + lam * (dr[8] * rx - dr[2])) * isx;
        d_lens[15 + t][1] = (c * (e1 - ry * e2) + lam * (dr[8] * ry - dr[5])) * isy;
    }
    /* d(x, y) / dP_l = E dQ/dP_l, dQ/dP_l = (lambda / z) [[1, 0, -nx], [0, 1, -ny]] */
    const double lx = lam * iz * isx, ly = lam * iz * isy;
    d_point[0][0] = ex0 * lx, d_point[1][0] = ex1 * lx, d_point[2][0] = -(ex0 * nx + ex1 * ny) * lx;
    d_point[0][1] = ey0 * ly, d_point[1][1] = ey1 * ly, d_point[2][1] = -(ey0 * nx + ey1 * ny) * ly;
}

/* R = I + a K + b K^2 with K = [v]x: Rodrigues' rotation (a = sin t / t, b = (1 - cos t) / t^2) or the left
 * Jacobian of SO(3) (a = (1 - cos t) / t^2, b = (t - sin t) / t^3), t = |v| (tiltcal.model.rotations). */
static void rotation_series(const double *v, double a, double b, double *out)
{
    const double k[9] = {0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double kk = 0.0;
            for (int m = 0; m < 3; m++)
                kk += k[3 * i + m] * k[3 * m + j];
            out[3 * i + j] = (i == j) + a * k[3 * i + j] + b * kk;
        }
}

static void rotation_and_left_jacobian(const double *v, double *rotation, double *left)
{
    const double t2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2], t = sqrt(t2);
    /* the Taylor series below t = 1e-4 (rotation) and 1e-3 (Jacobian), as rodrigues and left_jacobian */
    if (t2 < 1e-8)
        rotation_series(v, 1.0 - t2 / 6.0, 0.5 - t2 / 24.0, rotation);
    else
        rotation_series(v, sin(t) / t, (1.0 - cos(t)) / t2, rotation);
    if (t2 < 1e-6)
        rotation_series(v, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0, left);
    else
        rotation_series(v, (1.0 - cos(t)) / t2, (t - sin(t)) / (t2 * t), left);
}

/* The sensor tilt R = Ry(sigma) Rx(rho) (paper Eq. 1), then dR/drho and dR/dsigma, row-major. */
static void tilt_matrices(double rho, double sigma, double *tilt)
{
    const double cr = cos(rho), sr = sin(rho), cs = cos(sigma), ss = sin(sigma);
    const double all[27] = {
        cs, ss * sr, ss * cr, 0.0, cr, -sr, -ss, cs * sr, cs * cr,
        0.0, ss * cr, -ss * sr, 0.0, -sr, -cr, 0.0, cs * cr, -cs * sr,
        -ss, cs * sr, cs * cr, 0.0, 0.0, 0.0, -cs, -ss * sr, -ss * cr,
    };
    memcpy(tilt, all, sizeof all);
}

/* The arrays of one evaluation (evaluate's docstring), checked. */
typedef struct {
    const double *pw, *pix;
    const long long *starts;
    const double *poses, *lens;
    const long long *columns;
    const double *weights; /* NULL: unweighted */
    Py_ssize_t n_views, n_cols;
    int with_jacobian;
    double *res, *blocks, *grads;
    double *rows; /* NULL, or every point's two rows of J (N, 2, C + 6) */
} Problem;

/* GCC builds the loop twice, for AVX2 and for the baseline, and picks one when the module loads (about 1.4 times
 * faster where the machine has AVX2; the same numbers, as setup.py forbids fused multiply-adds): nothing but the
 * compiler is needed. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define TARGET_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define TARGET_CLONES
#endif

/* The residuals and, when asked, each view's block of J^T J and J^T r (evaluate's docstring). */
TARGET_CLONES static void accumulate(const Problem *pb)
{
    const double *pw = pb->pw, *pix = pb->pix, *poses = pb->poses, *lens = pb->lens;
    const long long *starts = pb->starts, *columns = pb->columns;
    const Py_ssize_t n_views = pb->n_views, n_cols = pb->n_cols, nb = n_cols + POSE;
    double *res = pb->res, *blocks = pb->blocks, *grads = pb->grads;
    double tilt[27], s[9], jl[9], d_lens[N_LENS][2], d_point[3][2], row[2][MAX_BLOCK], pl[3], q[3], projected[2];
    tilt_matrices(lens[15], lens[16], tilt);
    Wanted want = {0, 0, 0, 0, 0};
    for (Py_ssize_t k = 0; k < n_cols; k++) {
        const long long col = columns[k];
        want.radial |= col >= 3 && col <= 5, want.rational |= col >= 6 && col <= 8;
        want.tangential |= col == 9 || col == 10, want.prism |= col >= 11 && col <= 14, want.tilt |= col >= 15;
    }
    for (Py_ssize_t v = 0; v < n_views; v++) {
        const double *t = poses + POSE * v + 3;
        rotation_and_left_jacobian(poses + POSE * v, s, jl);
        double *blk = pb->with_jacobian ? blocks + v * nb * nb : NULL, *grd = pb->with_jacobian ? grads + v * nb : NULL;
        if (blk) {
            memset(blk, 0, sizeof(double) * nb * nb);
            memset(grd, 0, sizeof(double) * nb);
        }
        for (Py_ssize_t i = starts[v]; i < starts[v + 1]; i++) {
            const double *w = pw + 3 * i;
            for (int a = 0; a < 3; a++) {
                q[a] = s[3 * a] * w[0] + s[3 * a + 1] * w[1] + s[3 * a + 2] * w[2];  /* S P_w */
                pl[a] = q[a] + t[a];
            }
            project(lens, tilt, pl, projected, blk ? d_lens : NULL, d_point, want);
            const double sw = pb->weights ? sqrt(pb->weights[i]) : 1.0;
            const double r0 = (pix[2 * i] - projected[0]) * sw, r1 = (pix[2 * i + 1] - projected[1]) * sw;
            res[2 * i] = r0, res[2 * i + 1] = r1;
            if (!blk)
                continue;
            for (int a = 0; a < 2; a++) {
                double *jr = row[a];
                for (Py_ssize_t c = 0; c < n_cols; c++)
                    jr[c] = d_lens[columns[c]][a] * sw;
                /* d(S P)/dw = -[S P]x: row a of dP gives q x dP_a; then the Rodrigues vector through J_l */
                const double ax = d_point[0][a], ay = d_point[1][a], az = d_point[2][a];
                const double lw[3] = {q[1] * az - q[2] * ay, q[2] * ax - q[0] * az, q[0] * ay - q[1] * ax};
                for (int k = 0; k < 3; k++) {
                    jr[n_cols + k] = (lw[0] * jl[k] + lw[1] * jl[3 + k] + lw[2] * jl[6 + k]) * sw;
                    jr[n_cols + 3 + k] = d_point[k][a] * sw;
                }
                if (pb->rows)
                    memcpy(pb->rows + (2 * i + a) * nb, jr, sizeof(double) * nb);
            }
            for (Py_ssize_t a = 0; a < nb; a++) {
                const double x0 = row[0][a], x1 = row[1][a];
                double *out = blk + a * nb;
                for (Py_ssize_t c = a; c < nb; c++)
                    out[c] += x0 * row[0][c] + x1 * row[1][c];
                grd[a] += x0 * r0 + x1 * r1;
            }
        }
        if (blk)
            for (Py_ssize_t a = 0; a < nb; a++)
                for (Py_ssize_t c = 0; c < a; c++)
                    blk[a * nb + c] = blk[c * nb + a];
    }
}

PyDoc_STRVAR(evaluate_doc,
"evaluate(points_w, pixels, starts, poses, lens, columns, weights, residuals, blocks, gradients[, rows])\n\n"
"Residuals (N, 2) = pixels - projection (times sqrt(weights) when weights has N entries), written into\n"
"``residuals``; when ``blocks`` is not empty, each view's (C + 6)^2 block of J^T J and (C + 6) of J^T r of\n"
"the projection (J of the prediction; the rotation columns by the Rodrigues vector), written into ``blocks``\n"
"(V, C+6, C+6) and ``gradients`` (V, C+6). ``poses`` (V, 6): rvec, tvec; ``lens``: the 17 lens parameters\n"
"(LENS_PARAMETER_NAMES) then sx, sy. Every array float64 and C-contiguous except ``starts`` (V + 1,) and\n"
"``columns`` (C,), int64: each view's first row then N, and the lens parameter of each intrinsic column.\n"
"``rows`` (N, 2, C+6), optional (with blocks): every point's two rows of J are written there too.");

enum { N_ARGS = 11 };

static PyObject *evaluate(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o[N_ARGS];
    o[10] = NULL;
    if (!PyArg_UnpackTuple(args, "evaluate", N_ARGS - 1, N_ARGS, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6],
                           &o[7], &o[8], &o[9], &o[10]))
        return NULL;
    Py_buffer b[N_ARGS];
    int got = 0;
    PyObject *result = NULL;
    /* the sizes come from starts and columns: read them first */
    if (get_buffer(o[2], &b[2], 0, -1, INT64, "starts") < 0)
        return NULL;
    got |= 1 << 2;
    if (get_buffer(o[5], &b[5], 0, -1, INT64, "columns") < 0)
        goto done;
    got |= 1 << 5;
    const Py_ssize_t n_views = b[2].len / 8 - 1, n_cols = b[5].len / 8;
    if (n_views < 0 || n_cols > N_LENS) {
        PyErr_SetString(PyExc_ValueError, "starts needs V + 1 entries and columns at most 17");
        goto done;
    }
    const long long *starts = b[2].buf, *columns = b[5].buf;
    for (Py_ssize_t c = 0; c < n_cols; c++)
        if (columns[c] < 0 || columns[c] >= N_LENS) {
            PyErr_SetString(PyExc_ValueError, "a column outside the 17 lens parameters");
            goto done;
        }
    if (starts[0] != 0)
        goto bad_starts;
    for (Py_ssize_t v = 0; v < n_views; v++)
        if (starts[v] > starts[v + 1])
            goto bad_starts;
    if (n_views > MAX_ITEMS || starts[n_views] > MAX_ITEMS) {
        PyErr_SetString(PyExc_ValueError, "starts: more points or views than any buffer holds");
        goto done;
    }
    const Py_ssize_t n = starts[n_views], nb = n_cols + POSE;
    if (get_buffer(o[0], &b[0], 0, n * 3, FLOAT64, "points_w") < 0) goto done;
    got |= 1 << 0;
    if (get_buffer(o[1], &b[1], 0, n * 2, FLOAT64, "pixels") < 0) goto done;
    got |= 1 << 1;
    if (get_buffer(o[3], &b[3], 0, n_views * POSE, FLOAT64, "poses") < 0) goto done;
    got |= 1 << 3;
    if (get_buffer(o[4], &b[4], 0, N_LENS + 2, FLOAT64, "lens") < 0) goto done;
    got |= 1 << 4;
    if (get_buffer(o[6], &b[6], 0, -1, FLOAT64, "weights") < 0) goto done;
    got |= 1 << 6;
    const int weighted = b[6].len != 0;
    if (weighted && b[6].len != n * 8) {
        PyErr_SetString(PyExc_ValueError, "weights: one per point or none");
        goto done;
    }
    if (get_buffer(o[7], &b[7], 1, n * 2, FLOAT64, "residuals") < 0) goto done;
    got |= 1 << 7;
    if (get_buffer(o[8], &b[8], 1, -1, FLOAT64, "blocks") < 0) goto done;
    got |= 1 << 8;
    const int with_jacobian = b[8].len != 0;
    if (with_jacobian && b[8].len != n_views * nb * nb * 8) {
        PyErr_SetString(PyExc_ValueError, "blocks: (V, C + 6, C + 6) or empty");
        goto done;
    }
    if (get_buffer(o[9], &b[9], 1, with_jacobian ? n_views * nb : 0, FLOAT64, "gradients") < 0) goto done;
    got |= 1 << 9;
    double *rows = NULL;
    if (o[10]) {
        if (get_buffer(o[10], &b[10], 1, with_jacobian ? n * 2 * nb : 0, FLOAT64, "rows") < 0) goto done;
        got |= 1 << 10;
        rows = b[10].len ? b[10].buf : NULL;
    }

    const double *pw = b[0].buf, *pix = b[1].buf, *poses = b[3].buf, *lens = b[4].buf, *weights = b[6].buf;
    double *res = b[7].buf, *blocks = b[8].buf, *grads = b[9].buf;
    const Problem problem = {pw, pix, starts, poses, lens, columns, weighted ? weights : NULL, n_views, n_cols,
                             with_jacobian, res, blocks, grads, rows};
    Py_BEGIN_ALLOW_THREADS
    accumulate(&problem);
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    result = Py_None;
    goto done;
bad_starts:
    PyErr_SetString(PyExc_ValueError, "starts must begin at 0 and not decrease");
done:
    release_buffers(b, got, N_ARGS);
    return result;
}

static PyMethodDef methods[] = {
    {"evaluate", evaluate, METH_VARARGS, evaluate_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_reprojection",
    "The compiled reprojection kernel of tiltcal.solve.refine (see _reprojection.c).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__reprojection(void)
{
    return PyModule_Create(&module);
}
