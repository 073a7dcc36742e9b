/* The corner model's saddle (tiltcal.images.corners): g(h, k; r) = E[sgn(h + z_1) sgn(k + z_2)] for a standard
 * bivariate normal (z_1, z_2) of correlation r, and its derivatives in h, k and r, at every pixel of every patch.
 *
 * By Plackett's identity (d Phi_2 / dr is the bivariate density) and t = sin(theta),
 *     g = erf(h / sqrt 2) erf(k / sqrt 2) + (2 / pi) int_0^asin(r) exp(-(h^2 - 2 h k sin t + k^2) / (2 cos^2 t)) dt,
 * the integral by Gauss-Legendre of 6, 12 or 20 points as |r| grows (Drezner and Wesolowsky 1990, Genz's BVND for
 * |r| < 0.925; the integrand is smooth there, and the fit's corners are refused beyond |r| = cos 25 deg = 0.906).
 * Beyond 0.925 the interval is split in four, 20 points each (not Genz's treatment of the singularity at |r| = 1):
 * within 1e-15 of SciPy's Owen's T formula, which it replaces, up to |r| = 0.99, 5e-11 at 0.999 and 1e-5 at
 * 0.99998 (tested to 0.99), where no corner is accepted. Plain C99, CPython's buffer API.
 */
#include "../_buffers.h"
#include <math.h>

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define TARGET_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#define INLINE static inline __attribute__((always_inline))
#else
#define TARGET_CLONES
#define INLINE static inline
#endif

/* Gauss-Legendre on [-1, 1], 6, 12 and 20 points: the positive nodes and their weights (Abramowitz and Stegun, Table
 * 25.4), the rule of 6 for |r| < 0.3, of 12 for |r| < 0.75, of 20 beyond (Genz's choice for BVND) */
static const double NODE6[3] = {0.238619186083196908630502, 0.661209386466264513661400, 0.932469514203152027812302};
static const double WEIGHT6[3] = {0.467913934572691047389870, 0.360761573048138607569834, 0.171324492379170345040296};
static const double NODE12[6] = {
    0.125233408511468915472441, 0.367831498998180193752692, 0.587317954286617447296702,
    0.769902674194304687036894, 0.904117256370474856678466, 0.981560634246719250690549,
};
static const double WEIGHT12[6] = {
    0.249147045813402785000563, 0.233492536538354808760850, 0.203167426723065921749064,
    0.160078328543346226334653, 0.106939325995318430960255, 0.047175336386511827194616,
};
static const double NODE20[10] = {
    0.0765265211334973337546404, 0.2277858511416450780804962, 0.3737060887154195606725482,
    0.5108670019508270980043641, 0.6360536807265150254528367, 0.7463319064601507926143051,
    0.8391169718222188233945291, 0.9122344282513259058677524, 0.9639719272779137912676661,
    0.9931285991850949247861224,
};
static const double WEIGHT20[10] = {
    0.1527533871307258506980843, 0.1491729864726037467878287, 0.1420961093183820513292983,
    0.1316886384491766268984945, 0.1181945319615184173123774, 0.1019301198172404350367501,
    0.0832767415767047487247581, 0.0626720483341090635695065, 0.0406014298003869413310400,
    0.0176140071391521183118620,
};

enum { PIECES = 4, POINTS = 20 * PIECES }; /* beyond |r| = 0.925 the interval split in four, 20 points each */
#define NEGLIGIBLE_H2 80.0 /* max(h^2, k^2) beyond which the integrand, at most exp(-max / 2), is below 5e-18 */

/* The rule on [0, asin r] for one patch: sin t, 1 / (2 cos^2 t) and the weight (2 / pi) w dt at each of its points;
 * the number of points. */
static int rule(double r, double *sin_t, double *half_sec2, double *weight)
{
    const double two_over_pi = 0.6366197723675813430755351, end = asin(r), a = fabs(r);
    const double *node = a < 0.3 ? NODE6 : a < 0.75 ? NODE12 : NODE20;
    const double *w = a < 0.3 ? WEIGHT6 : a < 0.75 ? WEIGHT12 : WEIGHT20;
    const int half_count = a < 0.3 ? 3 : a < 0.75 ? 6 : 10, pieces = a < 0.925 ? 1 : PIECES;
    int n = 0;
    for (int p = 0; p < pieces; p++) {
        const double half = 0.5 * end / pieces, mid = half * (2 * p + 1);
        for (int i = 0; i < half_count; i++)
            for (int side = -1; side <= 1; side += 2, n++) {
                const double s = sin(mid + side * half * node[i]);
                sin_t[n] = s;
                half_sec2[n] = 0.5 / (1.0 - s * s);
                weight[n] = two_over_pi * half * w[i];
            }
    }
    return n;
}

TARGET_CLONES
static void saddle_all(const double *h, const double *k, const double *r, Py_ssize_t rows, Py_ssize_t per_row,
                       double *g, double *gh, double *gk, double *gr)
{
    const double sqrt_half = 0.7071067811865475244008444, two_over_pi = 0.6366197723675813430755351;
    const double two_over_sqrt2pi = 0.7978845608028653558798921;
    double sin_t[POINTS], half_sec2[POINTS], weight[POINTS];
    for (Py_ssize_t n = 0; n < rows; n++) {
        const double rn = r[n], q = sqrt(1.0 - rn * rn);
        const int points = rule(rn, sin_t, half_sec2, weight);
        for (Py_ssize_t j = n * per_row; j < (n + 1) * per_row; j++) {
            const double hj = h[j], kj = k[j], across = hj - rn * kj;
            /* (h^2 - 2 h k s + k^2) / (2 cos^2 t) = (h - k s)^2 / (2 cos^2 t) + k^2 / 2: no cancellation, and at
             * least max(h^2, k^2) / 2, so far from both edges the integral vanishes */
            double area = 0.0;
            if (hj * hj < NEGLIGIBLE_H2 || kj * kj < NEGLIGIBLE_H2) {
                for (int i = 0; i < points; i++) {
                    const double d = hj - kj * sin_t[i];
                    area += weight[i] * exp(-d * d * half_sec2[i]);
                }
                area *= exp(-0.5 * kj * kj);
            }
            g[j] = erf(sqrt_half * hj) * erf(sqrt_half * kj) + area;
            gh[j] = two_over_sqrt2pi * exp(-0.5 * hj * hj) * erf(sqrt_half * (kj - rn * hj) / q);
            gk[j] = two_over_sqrt2pi * exp(-0.5 * kj * kj) * erf(sqrt_half * (hj - rn * kj) / q);
            gr[j] = two_over_pi / q * exp(-across * across / (2.0 * q * q) - 0.5 * kj * kj);
        }
    }
}

PyDoc_STRVAR(saddle_doc,
"saddle(h, k, r, g, gh, gk, gr)\n\n"
"h, k (N P) float64: the pixels' scaled distances from the two edges, patch by patch; r (N) float64: each patch's\n"
"correlation. Writes g(h, k; r) and its derivatives dg/dh, dg/dk, dg/dr into g, gh, gk, gr (N P): not finite\n"
"where an input is not, or |r| is 1 (a fit that wanders off is flagged by its caller, not stopped here).");

enum { N_BUF = 7 };

static PyObject *saddle(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *obj[N_BUF];
    if (!PyArg_ParseTuple(args, "OOOOOOO", &obj[0], &obj[1], &obj[2], &obj[3], &obj[4], &obj[5], &obj[6]))
        return NULL;
    static const char *names[N_BUF] = {"h", "k", "r", "g", "gh", "gk", "gr"};
    Py_buffer buf[N_BUF];
    int got = 0;
    PyObject *result = NULL;
    if (get_buffer(obj[2], &buf[2], 0, -1, FLOAT64, "r") < 0)
        goto done;
    got |= 1 << 2;
    const Py_ssize_t rows = buf[2].len / 8;
    if (get_buffer(obj[0], &buf[0], 0, -1, FLOAT64, "h") < 0)
        goto done;
    got |= 1;
    const Py_ssize_t items = buf[0].len / 8;
    if ((rows == 0 && items != 0) || (rows > 0 && items % rows != 0)) {
        PyErr_Format(PyExc_ValueError, "h: %zd items, not a whole number of the %zd rows of r", items, rows);
        goto done;
    }
    for (int b = 1; b < N_BUF; b++) {
        if (b == 2)
            continue;
        if (get_buffer(obj[b], &buf[b], b >= 3, items, FLOAT64, names[b]) < 0)
            goto done;
        got |= 1 << b;
    }
    for (int out = 3; out < N_BUF; out++) /* an output may be an input exactly (each item is read before it is
                                             * written), never overlap one or another output otherwise */
        for (int b = 0; b < N_BUF; b++) {
            const char *o = buf[out].buf, *x = buf[b].buf;
            const int overlap = b != out && o < x + buf[b].len && x < o + buf[out].len;
            if (overlap && !(b < 3 && b != 2 && o == x)) {
                PyErr_Format(PyExc_ValueError, "%s overlaps %s", names[out], names[b]);
                goto done;
            }
        }
    Py_BEGIN_ALLOW_THREADS
    saddle_all(buf[0].buf, buf[1].buf, buf[2].buf, rows, rows ? items / rows : 0, buf[3].buf, buf[4].buf, buf[5].buf,
               buf[6].buf);
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    result = Py_None;
done:
    release_buffers(buf, got, N_BUF);
    return result;
}

static PyMethodDef methods[] = {
    {"saddle", saddle, METH_VARARGS, saddle_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_saddle",
    "The compiled saddle of tiltcal.images.corners: g(h, k; r) and its derivatives (see _saddle.c).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__saddle(void)
{
    return PyModule_Create(&module);
}
