/* The renderer's checkerboard (tiltcal.sim.render.render_target): the grey of every fine pixel as the exact mean of
 * the board over its footprint. A checkerboard's edges are straight lines of its plane (x or y a multiple of the
 * pitch, and the printed board's extent), so the mean is a sum of polygon areas: the footprint, the quadrilateral
 * of the board points of the fine pixel's four corner rays, cut along each line that crosses it into pieces that
 * each lie in one square (Sutherland-Hodgman against one line at a time), each piece's area times its square's
 * grey (tiltcal.images.targets.Target.reflectance, the checkerboard, then render._shade).
 *
 * The corner rays are interpolated bilinearly between the exact rays of the pixel's corners, on their homogeneous
 * board points (render._board_homogeneous), as the point-sampling NumPy path does for every other target. Plain
 * C99 and CPython's buffer API.
 */
#include "../_buffers.h"
#include <math.h>

typedef struct {
    double pitch, x0, y0, x1, y1;
    long long cols, rows;
    double per_mm; /* 1 / pitch */
} Checkerboard;

typedef struct {
    double x, y;
} Point;

/* The loop built for AVX2 too (GCC target_clones, chosen at load; SSE4.1's rounding makes floor an instruction), its
 * helpers inlined into each build: the same numbers, as no operation is fused. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define TARGET_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#define INLINE static inline __attribute__((always_inline))
#else
#define TARGET_CLONES
#define INLINE static inline
#endif

enum { MAX_LINES = 16, MAX_VERTICES = 4 + 4 * MAX_LINES }; /* each cut adds at most two vertices to a piece */

/* Target.reflectance of a checkerboard, then _shade: black 0.08, white 0.92, off the board (or no hit) 0.45. */
INLINE double shade(const Checkerboard *b, double x, double y)
{
    if (!(x >= b->x0 && x < b->x1 && y >= b->y0 && y < b->y1))
        return 0.45;
    const double a = floor(x * b->per_mm), c = floor(y * b->per_mm);
    const int even = ((((long long)a) + ((long long)c)) & 1) == 0;
    const int black = even && a >= -1 && a < (double)b->cols && c >= -1 && c < (double)b->rows;
    return 0.08 + 0.84 * (black ? 0.0 : 1.0);
}

/* top + (bottom - top) fv with top = c00 + (c01 - c00) fu. */
INLINE double bilinear(double c00, double c01, double c10, double c11, double fu, double fv)
{
    const double top = fu * (c01 - c00) + c00;
    double out = fu * (c11 - c10) + c10;
    out -= top;
    out *= fv;
    return out + top;
}

INLINE double coord(Point p, int axis) { return axis ? p.y : p.x; }

/* The convex polygon p (n vertices) cut by the line coord(axis) = c into its parts below (lo) and at or above (hi). */
INLINE void split(const Point *p, int n, int axis, double c, Point *lo, int *n_lo, Point *hi, int *n_hi)
{
    *n_lo = *n_hi = 0;
    for (int i = 0; i < n; i++) {
        const Point a = p[i], b = p[(i + 1) % n];
        const double da = coord(a, axis) - c, db = coord(b, axis) - c;
        if (da < 0)
            lo[(*n_lo)++] = a;
        else
            hi[(*n_hi)++] = a;
        if ((da < 0) != (db < 0)) { /* the edge crosses: its point on the line belongs to both */
            const double t = da / (da - db);
            Point q = {a.x + t * (b.x - a.x), a.y + t * (b.y - a.y)};
            if (axis)
                q.y = c;
            else
                q.x = c;
            lo[(*n_lo)++] = q;
            hi[(*n_hi)++] = q;
        }
    }
}

/* The part of the convex polygon rest (*n_rest vertices) below line k of lines (n_lines, along axis) into piece, its
 * returned count; rest keeps the part above. Past the last line the whole of rest is the piece and rest is left
 * empty. */
INLINE int cut_off(Point *rest, int *n_rest, int axis, const double *lines, int k, int n_lines, Point *piece)
{
    if (k == n_lines) {
        const int n = *n_rest;
        memcpy(piece, rest, sizeof(Point) * (size_t)n);
        *n_rest = 0;
        return n;
    }
    Point above[MAX_VERTICES];
    int n_piece, n_above;
    split(rest, *n_rest, axis, lines[k], piece, &n_piece, above, &n_above);
    memcpy(rest, above, sizeof(Point) * (size_t)n_above);
    *n_rest = n_above;
    return n_piece;
}

/* Twice the signed area (the shoelace formula) and the vertices' mean, a point inside a convex polygon. */
INLINE double area2(const Point *p, int n, Point *mean)
{
    double a = 0.0, mx = 0.0, my = 0.0;
    for (int i = 0; i < n; i++) {
        const Point u = p[i], v = p[(i + 1) % n];
        a += u.x * v.y - v.x * u.y;
        mx += u.x;
        my += u.y;
    }
    mean->x = mx / n;
    mean->y = my / n;
    return a;
}

/* The lines x (axis 0) or y (axis 1) = const of the board strictly inside (lo, hi), sorted: the multiples of the
 * pitch, then the extent's two (merged in order); -1 when there are more than MAX_LINES. */
INLINE int lines_between(const Checkerboard *b, int axis, double lo, double hi, double *out)
{
    const double e0 = axis ? b->y0 : b->x0, e1 = axis ? b->y1 : b->x1;
    int n = 0;
    double k = floor(lo / b->pitch) + 1.0;
    for (double at = k * b->pitch; at < hi; k += 1.0, at = k * b->pitch) {
        if (at <= lo)
            continue;
        if (n == MAX_LINES)
            return -1;
        out[n++] = at;
    }
    const double extent[2] = {e0, e1};
    for (int e = 0; e < 2; e++) {
        const double at = extent[e];
        if (!(at > lo && at < hi))
            continue;
        int i = n, same = 0;
        for (int j = 0; j < n; j++)
            same |= out[j] == at;
        if (same)
            continue;
        if (n == MAX_LINES)
            return -1;
        while (i > 0 && out[i - 1] > at) {
            out[i] = out[i - 1];
            i--;
        }
        out[i] = at;
        n++;
    }
    return n;
}

/* The footprint's grey: the area-weighted shade of its pieces, each cut off along the x lines then the y lines. */
INLINE double footprint_grey(const Checkerboard *b, const Point *quad)
{
    double xmin = quad[0].x, xmax = quad[0].x, ymin = quad[0].y, ymax = quad[0].y;
    for (int i = 1; i < 4; i++) { /* not fmin and fmax: library calls */
        xmin = quad[i].x < xmin ? quad[i].x : xmin;
        xmax = quad[i].x > xmax ? quad[i].x : xmax;
        ymin = quad[i].y < ymin ? quad[i].y : ymin;
        ymax = quad[i].y > ymax ? quad[i].y : ymax;
    }
    const double cx = 0.25 * (quad[0].x + quad[1].x + quad[2].x + quad[3].x);
    const double cy = 0.25 * (quad[0].y + quad[1].y + quad[2].y + quad[3].y);
    const double per_mm = b->per_mm;
    if (floor(xmin * per_mm) == floor(xmax * per_mm) && floor(ymin * per_mm) == floor(ymax * per_mm) &&
        !(b->x0 > xmin && b->x0 < xmax) && !(b->x1 > xmin && b->x1 < xmax) && !(b->y0 > ymin && b->y0 < ymax) &&
        !(b->y1 > ymin && b->y1 < ymax))
        return shade(b, cx, cy); /* inside one square: no edge (most fine pixels) */
    double xs[MAX_LINES], ys[MAX_LINES];
    const int nx = lines_between(b, 0, xmin, xmax, xs), ny = lines_between(b, 1, ymin, ymax, ys);
    if (nx == 0 && ny == 0)
        return shade(b, cx, cy);
    /* the areas in coordinates about the footprint's first corner: far from the board's origin, a footprint of
     * 1e-9 mm lost its area to rounding (coverage -1.8 to 2.0 with the camera 1e-6 mm above the board) */
    const Point o = quad[0];
    Point rest[MAX_VERTICES], strip[MAX_VERTICES], piece[MAX_VERTICES];
    for (int i = 0; i < 4; i++) {
        rest[i].x = quad[i].x - o.x;
        rest[i].y = quad[i].y - o.y;
    }
    for (int i = 0; i < nx; i++)
        xs[i] -= o.x;
    for (int j = 0; j < ny; j++)
        ys[j] -= o.y;
    Point centre;
    const double total = area2(rest, 4, &centre);
    if (nx < 0 || ny < 0 || !(fabs(total) > 0.0))
        return shade(b, cx, cy); /* squares smaller than a fine pixel (or no area): its centre */
    int n_rest = 4;
    double sum = 0.0;
    for (int i = 0; i <= nx && n_rest >= 3; i++) { /* strips between the x lines, each cut along the y lines */
        int n_strip = cut_off(rest, &n_rest, 0, xs, i, nx, strip);
        for (int j = 0; j <= ny && n_strip >= 3; j++) {
            const int n_piece = cut_off(strip, &n_strip, 1, ys, j, ny, piece);
            Point inside;
            const double a = n_piece >= 3 ? area2(piece, n_piece, &inside) : 0.0;
            if (a != 0.0)
                sum += a * shade(b, inside.x + o.x, inside.y + o.y);
        }
    }
    return sum / total;
}

/* The grey of every fine pixel of every pixel (checker_coverage's docstring); -1 when out of memory. */
TARGET_CLONES static int coverage_all(const double *hom, Py_ssize_t height, Py_ssize_t width, Py_ssize_t f, double depth_sign,
                         const Checkerboard *b, double *out)
{
    const Py_ssize_t row = (width + 1) * 3, per = f * f, side = f + 1;
    Point *grid = (Point *)PyMem_RawMalloc(sizeof(Point) * side * side);
    unsigned char *front = (unsigned char *)PyMem_RawMalloc(side * side);
    if (!grid || !front) {
        PyMem_RawFree(grid);
        PyMem_RawFree(front);
        return -1;
    }
    for (Py_ssize_t v = 0; v < height; v++)
        for (Py_ssize_t u = 0; u < width; u++) {
            const double *c00 = hom + v * row + u * 3, *c01 = c00 + 3, *c10 = c00 + row, *c11 = c10 + 3;
            for (Py_ssize_t i = 0; i <= f; i++) /* the fine pixels' corners: (f + 1)^2 board points */
                for (Py_ssize_t j = 0; j <= f; j++) {
                    const double fu = (double)j / (double)f, fv = (double)i / (double)f;
                    const double x = bilinear(c00[0], c01[0], c10[0], c11[0], fu, fv);
                    const double y = bilinear(c00[1], c01[1], c10[1], c11[1], fu, fv);
                    const double w = bilinear(c00[2], c01[2], c10[2], c11[2], fu, fv);
                    front[i * side + j] = w * depth_sign > 0; /* the ray meets the board in front of the camera */
                    const double per_w = 1.0 / w;
                    grid[i * side + j].x = x * per_w;
                    grid[i * side + j].y = y * per_w;
                }
            double *o = out + (v * width + u) * per;
            for (Py_ssize_t i = 0; i < f; i++)
                for (Py_ssize_t j = 0; j < f; j++) {
                    const Py_ssize_t a = i * side + j;
                    const Point quad[4] = {grid[a], grid[a + 1], grid[a + side + 1], grid[a + side]};
                    if (front[a] && front[a + 1] && front[a + side] && front[a + side + 1]) {
                        o[i * f + j] = footprint_grey(b, quad);
                        continue;
                    }
                    /* a fine pixel on the horizon: its centre's ray, as a point sample */
                    const double fu = ((double)j + 0.5) / (double)f, fv = ((double)i + 0.5) / (double)f;
                    const double x = bilinear(c00[0], c01[0], c10[0], c11[0], fu, fv);
                    const double y = bilinear(c00[1], c01[1], c10[1], c11[1], fu, fv);
                    const double w = bilinear(c00[2], c01[2], c10[2], c11[2], fu, fv);
                    o[i * f + j] = w * depth_sign > 0 ? shade(b, x / w, y / w) : 0.45;
                }
        }
    PyMem_RawFree(grid);
    PyMem_RawFree(front);
    return 0;
}

PyDoc_STRVAR(checker_coverage_doc,
"checker_coverage(hom, height, width, f, depth_sign, board, out)\n\n"
"hom (height + 1, width + 1, 3) float64: the homogeneous board points of the pixels' corner rays; f fine pixels a\n"
"pixel side (1 to 64); depth_sign: z_mm minus the camera centre's z (a ray meets the board when w times it is\n"
"positive); board: (pitch, x0, y0, x1, y1, cols, rows). Writes into out (height width, f f) the grey of each fine\n"
"pixel, the board's exact mean over its footprint: pixel (u, v) at row v width + u, fine pixel (i, j) (row i,\n"
"column j) at column i f + j.");

enum { N_BUF = 2, MAX_FINE = 64 };

static PyObject *checker_coverage(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o_hom, *o_out;
    Py_ssize_t height, width, f;
    double depth_sign;
    Checkerboard b;
    if (!PyArg_ParseTuple(args, "Onnnd(dddddLL)O", &o_hom, &height, &width, &f, &depth_sign, &b.pitch, &b.x0, &b.y0,
                          &b.x1, &b.y1, &b.cols, &b.rows, &o_out))
        return NULL;
    if (height < 1 || width < 1 || height > 1 << 20 || width > 1 << 20 || f < 1 || f > MAX_FINE || !(b.pitch > 0.0)) {
        PyErr_SetString(PyExc_ValueError,
                        "the image 1 to 2^20 pixels a side, 1 to 64 fine pixels a pixel side, the pitch positive");
        return NULL;
    }
    Py_buffer buf[N_BUF];
    int got = 0, status = 0;
    PyObject *result = NULL;
    if (get_buffer(o_hom, &buf[0], 0, (height + 1) * (width + 1) * 3, FLOAT64, "hom") < 0) goto done;
    got |= 1;
    if (get_buffer(o_out, &buf[1], 1, height * width * f * f, FLOAT64, "out") < 0) goto done;
    got |= 2;
    const double *hom = buf[0].buf;
    double *out = buf[1].buf;
    b.per_mm = 1.0 / b.pitch;
    Py_BEGIN_ALLOW_THREADS
    status = coverage_all(hom, height, width, f, depth_sign, &b, out);
    Py_END_ALLOW_THREADS
    if (status < 0) {
        PyErr_NoMemory();
        goto done;
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    release_buffers(buf, got, N_BUF);
    return result;
}

static PyMethodDef methods[] = {
    {"checker_coverage", checker_coverage, METH_VARARGS, checker_coverage_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_render",
    "The compiled checkerboard of tiltcal.sim.render: exact area coverage (see _render.c).", -1, methods, NULL, NULL,
    NULL, NULL,
};

PyMODINIT_FUNC PyInit__render(void)
{
    return PyModule_Create(&module);
}
