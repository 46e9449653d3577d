/* Kernels of graspalign._linalg: the centred copy (centred) and the least-squares plane (plane_lsq).
 * Each kernel's comment names its numpy reference. */
#include "kernels.h"

/* center(src, n, k, dst, c) : c = column means of the C-ordered float64 (n, k) src, each the running sum
 * down the column (np.cumsum(src, axis=0)[-1]) divided by n; dst = src - c. n >= 1, k <= 16.
 * Reference: _linalg._centred_numpy; the wrapper _linalg._centred_c. */
static PyObject *center(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer sb, db, cb;
    Py_ssize_t n, k;
    if (!PyArg_ParseTuple(args, "y*nnw*w*", &sb, &n, &k, &db, &cb))
        return NULL;
    PyObject *ret = NULL;
    if (n < 1 || k < 1 || k > 16) {
        PyErr_SetString(PyExc_ValueError, "center: need n >= 1 and 1 <= k <= 16");
        goto done;
    }
    if (check_len(&sb, n * k * 8, "src") < 0 || check_len(&db, n * k * 8, "dst") < 0 || check_len(&cb, k * 8, "c") < 0)
        goto done;
    {
        const double *s = (const double *)sb.buf;
        double *d = (double *)db.buf, *c = (double *)cb.buf;
        double acc[16];
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t j = 0; j < k; j++)
            acc[j] = s[j];
        for (Py_ssize_t i = 1; i < n; i++)
            for (Py_ssize_t j = 0; j < k; j++)
                acc[j] = acc[j] + s[i * k + j];
        for (Py_ssize_t j = 0; j < k; j++)
            c[j] = acc[j] / (double)n;
        for (Py_ssize_t i = 0; i < n; i++)
            for (Py_ssize_t j = 0; j < k; j++)
                d[i * k + j] = s[i * k + j] - c[j];
        Py_END_ALLOW_THREADS
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    PyBuffer_Release(&sb);
    PyBuffer_Release(&db);
    PyBuffer_Release(&cb);
    return ret;
}

/* lsq_plane(points, n) -> (nx, ny, nz, cx, cy, cz) | None: _linalg.plane_lsq of the C-ordered float64
 * (n, 3) points (n >= 1): the centroid as center(), the centred scatter sums in row order, and the smallest
 * eigenvector in closed form; None when that needs LAPACK (then the Python code runs).
 * Reference: _linalg._plane_lsq_numpy; the wrapper _linalg._plane_lsq_c. */
static PyObject *lsq_plane(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer pb;
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "y*n", &pb, &n))
        return NULL;
    if (n < 1 || check_len(&pb, n * 3 * 8, "points") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "lsq_plane: need n >= 1");
        PyBuffer_Release(&pb);
        return NULL;
    }
    const double *p = (const double *)pb.buf;
    double nv[3];
    int ok;
    PlaneFit f = PLANE_FIT_INIT;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++)
        plane_fit_point(&f, p[3 * i], p[3 * i + 1], p[3 * i + 2]);
    plane_fit_centre(&f);
    for (Py_ssize_t i = 0; i < n; i++)
        plane_fit_scatter(&f, p[3 * i], p[3 * i + 1], p[3 * i + 2]);
    ok = plane_fit_solve(&f, nv);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&pb);
    if (!ok)
        Py_RETURN_NONE;
    return Py_BuildValue("(dddddd)", nv[0], nv[1], nv[2], f.c[0], f.c[1], f.c[2]);
}

PyMethodDef graspalign_linalg_methods[] = {
    {"center", center, METH_VARARGS, "center(src, n, k, dst, c): column means and centred copy."},
    {"lsq_plane", lsq_plane, METH_VARARGS, "lsq_plane(points, n) -> (normal, centroid) | None: _linalg.plane_lsq."},
    {NULL, NULL, 0, NULL},
};
