/* The renderer's sampling of a checkerboard (tiltcal.sim.render._sample): the grey of every sample ray of every
 * pixel, the rays interpolated bilinearly between the exact rays of the pixel's corners on their homogeneous
 * board points, divided, and shaded by the board (tiltcal.images.targets.Target.reflectance, the checkerboard).
 *
 * The same operations in the same order as the NumPy path, which stays for every other target and is the
 * reference the tests hold this kernel to (the same image, bit for bit: built with -ffp-contract=off). Plain
 * C99 and CPython's buffer API.
 */
#include "../_buffers.h"
#include <math.h>

typedef struct {
    double pitch, x0, y0, x1, y1;
    long long cols, rows;
} Checkerboard;

/* Target.reflectance of a checkerboard, then _shade: black 0.08, white 0.92, off the board (or no hit) 0.45. */
static double shade(const Checkerboard *b, double x, double y)
{
    if (!(x >= b->x0 && x < b->x1 && y >= b->y0 && y < b->y1))
        return 0.45;
    const double a = floor(x / b->pitch), c = floor(y / b->pitch);
    const int even = ((((long long)a) + ((long long)c)) & 1) == 0;
    const int black = even && a >= -1 && a < (double)b->cols && c >= -1 && c < (double)b->rows;
    return 0.08 + 0.84 * (black ? 0.0 : 1.0);
}

/* _bilinear of one component: top + (bottom - top) fv with top = c00 + (c01 - c00) fu. */
static double bilinear(double c00, double c01, double c10, double c11, double fu, double fv)
{
    const double top = fu * (c01 - c00) + c00;
    double out = fu * (c11 - c10) + c10;
    out -= top;
    out *= fv;
    return out + top;
}

/* Built for AVX2 too (GCC target_clones, chosen at load; SSE4.1's rounding makes floor an instruction): the same
 * numbers, as no operation is fused. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define TARGET_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define TARGET_CLONES
#endif

/* The grey of every sample of every pixel (checker_grey's docstring); ju, jv NULL: the cells' centres. */
TARGET_CLONES static void sample_all(const double *hom, Py_ssize_t width, const long long *pix, Py_ssize_t n_pix,
                                     Py_ssize_t n, const double *ju, const double *jv, double depth_sign,
                                     const Checkerboard *b, double *out)
{
    const Py_ssize_t per = n * n;
    const Py_ssize_t row = (width + 1) * 3;
    for (Py_ssize_t p = 0; p < n_pix; p++) {
        const double *c00 = hom + pix[2 * p + 1] * row + pix[2 * p] * 3, *c01 = c00 + 3, *c10 = c00 + row;
        const double *c11 = c10 + 3;
        for (Py_ssize_t i = 0; i < n; i++) /* sample k = i n + j: row i, column j (no integer division) */
            for (Py_ssize_t j = 0; j < n; j++) {
                const Py_ssize_t at = p * per + i * n + j;
                const double fu = ((double)j + (ju ? ju[at] : 0.5)) / (double)n;
                const double fv = ((double)i + (jv ? jv[at] : 0.5)) / (double)n;
                const double x = bilinear(c00[0], c01[0], c10[0], c11[0], fu, fv);
                const double y = bilinear(c00[1], c01[1], c10[1], c11[1], fu, fv);
                const double w = bilinear(c00[2], c01[2], c10[2], c11[2], fu, fv);
                /* t = (z_mm - c_z) / d_z must be positive: a ray behind the camera hits nothing */
                out[at] = w * depth_sign > 0 ? shade(b, x / w, y / w) : 0.45;
            }
    }
}

PyDoc_STRVAR(checker_grey_doc,
"checker_grey(hom, height, width, pixels, n, jitter_u, jitter_v, depth_sign, board, out)\n\n"
"hom (height + 1, width + 1, 3) float64: the homogeneous board points of the pixels' corner rays; pixels (P, 2)\n"
"int64 (u, v); n samples a side; jitter_u, jitter_v (P, n n) float64 or empty (the cell centres); depth_sign:\n"
"z_mm minus the camera centre's z (a ray meets the board when w times it is positive); board: (pitch, x0, y0,\n"
"x1, y1, cols, rows). Writes the grey of every sample into out (P, n n), sample k at column k % n, row k / n.");

enum { N_BUF = 5 };

static PyObject *checker_grey(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o_hom, *o_pix, *o_ju, *o_jv, *o_out;
    Py_ssize_t height, width, n;
    double depth_sign;
    Checkerboard b;
    if (!PyArg_ParseTuple(args, "OnnOnOOd(dddddLL)O", &o_hom, &height, &width, &o_pix, &n, &o_ju, &o_jv, &depth_sign,
                          &b.pitch, &b.x0, &b.y0, &b.x1, &b.y1, &b.cols, &b.rows, &o_out))
        return NULL;
    if (height < 1 || width < 1 || height > 1 << 20 || width > 1 << 20 || n < 1 || n > 4096 || !(b.pitch > 0.0)) {
        PyErr_SetString(PyExc_ValueError,
                        "the image 1 to 2^20 pixels a side, the samples 1 to 4096 a side, the pitch positive");
        return NULL;
    }
    Py_buffer buf[N_BUF];
    int got = 0;
    PyObject *result = NULL;
    if (get_buffer(o_hom, &buf[0], 0, (height + 1) * (width + 1) * 3, FLOAT64, "hom") < 0) goto done;
    got |= 1;
    if (get_buffer(o_pix, &buf[1], 0, -1, INT64, "pixels") < 0) goto done;
    got |= 2;
    const Py_ssize_t n_pix = buf[1].len / 16, per = n * n;
    if (buf[1].len % 16) {
        PyErr_SetString(PyExc_ValueError, "pixels: (P, 2)");
        goto done;
    }
    if (get_buffer(o_ju, &buf[2], 0, -1, FLOAT64, "jitter_u") < 0) goto done;
    got |= 4;
    if (get_buffer(o_jv, &buf[3], 0, buf[2].len / 8, FLOAT64, "jitter_v") < 0) goto done;
    got |= 8;
    const int jittered = buf[2].len != 0;
    if (jittered && buf[2].len != n_pix * per * 8) {
        PyErr_SetString(PyExc_ValueError, "jitter: one per sample or none");
        goto done;
    }
    if (get_buffer(o_out, &buf[4], 1, n_pix * per, FLOAT64, "out") < 0) goto done;
    got |= 16;
    const long long *pix = buf[1].buf;
    for (Py_ssize_t p = 0; p < n_pix; p++)
        if (pix[2 * p] < 0 || pix[2 * p] >= width || pix[2 * p + 1] < 0 || pix[2 * p + 1] >= height) {
            PyErr_SetString(PyExc_ValueError, "a pixel outside the image");
            goto done;
        }
    const double *hom = buf[0].buf, *ju = buf[2].buf, *jv = buf[3].buf;
    double *out = buf[4].buf;
    Py_BEGIN_ALLOW_THREADS
    sample_all(hom, width, pix, n_pix, n, jittered ? ju : NULL, jittered ? jv : NULL, depth_sign, &b, out);
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    result = Py_None;
done:
    for (int k = 0; k < N_BUF; k++)
        if (got & (1 << k))
            PyBuffer_Release(&buf[k]);
    return result;
}

static PyMethodDef methods[] = {
    {"checker_grey", checker_grey, METH_VARARGS, checker_grey_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_render",
    "The compiled checkerboard sampling of tiltcal.sim.render (see _render.c).", -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__render(void)
{
    return PyModule_Create(&module);
}
