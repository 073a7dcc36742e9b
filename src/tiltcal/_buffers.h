/* The checked buffers of tiltcal's compiled kernels (solve/_reprojection.c, solve/_schur.c, sim/_render.c,
 * images/_saddle.c).
 *
 * get_buffer: a C-contiguous buffer of `obj` of 8-byte items, float64 ('d') or int64 ('q', 'l'), holding `items`
 * of them (any number when `items` < 0), writable when asked; else a Python exception naming the argument, -1.
 * A caller computing `items` from sizes it was given bounds those first (MAX_ITEMS), so the product cannot wrap.
 * release_buffers: releases those a call got, by the bits of a mask.
 */
#ifndef TILTCAL_BUFFERS_H
#define TILTCAL_BUFFERS_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

typedef enum { FLOAT64, INT64 } ItemKind;

#define MAX_ITEMS ((Py_ssize_t)1 << 40) /* a bound on any count a kernel is given: products of two stay finite */

static int get_buffer(PyObject *obj, Py_buffer *view, int writable, Py_ssize_t items, ItemKind kind,
                      const char *name)
{
    const int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0)
        return -1;
    const char *f = view->format ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@')
        f++;
    const int ok_kind = kind == FLOAT64 ? strcmp(f, "d") == 0 : (strcmp(f, "q") == 0 || strcmp(f, "l") == 0);
    if (!ok_kind || view->itemsize != 8) {
        PyErr_Format(PyExc_TypeError, "%s: expected %s items, got format '%s'", name,
                     kind == FLOAT64 ? "float64" : "int64", view->format ? view->format : "B");
        PyBuffer_Release(view);
        return -1;
    }
    if (items > PY_SSIZE_T_MAX / 8) {
        PyErr_Format(PyExc_ValueError, "%s: %zd items, more than any buffer holds", name, items);
        PyBuffer_Release(view);
        return -1;
    }
    if (items >= 0 && view->len != items * 8) {
        PyErr_Format(PyExc_ValueError, "%s: %zd items, expected %zd", name, view->len / 8, items);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* Release the buffers of `b` (n of them) whose bit is set in `got`: the ones get_buffer gave. */
static void release_buffers(Py_buffer *b, int got, int n)
{
    for (int k = 0; k < n; k++)
        if (got & (1 << k))
            PyBuffer_Release(&b[k]);
}

#endif
