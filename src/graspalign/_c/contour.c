/* Kernels of graspalign.contour: the line fit (_fit_line), the corner matches (_first_indices) and the
 * polygon's edges (extract_contour after its corner search).
 * Each kernel's comment names its numpy reference. */
#include "kernels.h"

/* lsq_line(points, n) -> (cx, cy, dx, dy): contour._fit_line of the C-ordered float64 (n >= 2, 2) points:
 * the centroid as center(), the centred scatter sums in row order, and the major axis at
 * theta = atan2(2 sxy, sxx - syy) / 2.
 * Reference: contour._fit_line_numpy; the wrapper contour._fit_line_c. */
static PyObject *lsq_line(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer pb;
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "y*n", &pb, &n))
        return NULL;
    if (n < 2 || check_len(&pb, n * 2 * 8, "points") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "lsq_line: need n >= 2");
        PyBuffer_Release(&pb);
        return NULL;
    }
    const double *p = (const double *)pb.buf;
    double cx, cy, theta;
    Py_BEGIN_ALLOW_THREADS
    /* The 3-D accumulators with z = 0: the x and y sums are the same additions. */
    Sums c = {{0.0}, 0}, q = {{0.0}, 0};
    for (Py_ssize_t i = 0; i < n; i++)
        sum3_add(&c, p[2 * i], p[2 * i + 1], 0.0);
    cx = c.v[0] / (double)n;
    cy = c.v[1] / (double)n;
    for (Py_ssize_t i = 0; i < n; i++)
        scatter_add(&q, p[2 * i] - cx, p[2 * i + 1] - cy, 0.0);
    theta = 0.5 * atan2(2.0 * q.v[1], q.v[0] - q.v[3]);  /* sxy, sxx - syy */
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&pb);
    return Py_BuildValue("(dddd)", cx, cy, cos(theta), sin(theta));
}

/* first_matches(boundary, m, approx, k, out) -> bool: per approx point (int32 (k, 2)), the first index of the
 * equal point of the int32 (m, 2) boundary into the int64 (k,) out; False when some point has none.
 * Reference: contour._first_indices_numpy; the wrapper contour._first_indices_c. */
static PyObject *first_matches(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer bb, ab, ob;
    Py_ssize_t m, k;
    if (!PyArg_ParseTuple(args, "y*ny*nw*", &bb, &m, &ab, &k, &ob))
        return NULL;
    PyObject *ret = NULL;
    if (m < 0 || k < 0 || check_len(&bb, m * 8, "boundary") < 0 || check_len(&ab, k * 8, "approx") < 0
        || check_len(&ob, k * 8, "out") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "first_matches: bad size");
        goto done;
    }
    {
        const int32_t *b = (const int32_t *)bb.buf, *a = (const int32_t *)ab.buf;
        int64_t *o = (int64_t *)ob.buf;
        int all = 1;
        for (Py_ssize_t i = 0; i < k && all; i++) {
            Py_ssize_t j = 0;
            while (j < m && !(b[2 * j] == a[2 * i] && b[2 * j + 1] == a[2 * i + 1]))
                j++;
            if (j == m)
                all = 0;
            else
                o[i] = j;
        }
        ret = PyBool_FromLong(all);
    }
done:
    PyBuffer_Release(&bb);
    PyBuffer_Release(&ab);
    PyBuffer_Release(&ob);
    return ret;
}

/* numpy's pairwise summation of a contiguous float64 array (np.add.reduce, as np.sum gives it): sequential
 * below 8 terms, eight interleaved partial sums up to 128, halves (a multiple of 8) above. */
static double np_pairwise_sum(const double *a, Py_ssize_t n)
{
    if (n < 8) {
        double res = 0.0;
        for (Py_ssize_t i = 0; i < n; i++)
            res += a[i];
        return res;
    }
    if (n <= 128) {
        double r[8];
        for (int j = 0; j < 8; j++)
            r[j] = a[j];
        Py_ssize_t i;
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++)
                r[j] += a[i + j];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++)
            res += a[i];
        return res;
    }
    Py_ssize_t n2 = n / 2;
    n2 -= n2 % 8;
    return np_pairwise_sum(a, n2) + np_pairwise_sum(a + n2, n - n2);
}

/* The 2-D line fit of lsq_line over the k points p[(a + t) % m], t = 0..k-1, of the (m, 2) boundary (a
 * wrapped segment, as contour.extract_contour stacks it); one point: itself and the direction (1, 0). */
static void seg_line(const double *p, Py_ssize_t m, Py_ssize_t a, Py_ssize_t k, double out[4])
{
    Sums c = {{0.0}, 0}, q = {{0.0}, 0};
    for (Py_ssize_t t = 0; t < k; t++) {
        Py_ssize_t i = (a + t) % m;
        sum3_add(&c, p[2 * i], p[2 * i + 1], 0.0);
    }
    double cx = c.v[0] / (double)k, cy = c.v[1] / (double)k;
    out[0] = cx;
    out[1] = cy;
    if (k < 2) {
        out[2] = 1.0;
        out[3] = 0.0;
        return;
    }
    for (Py_ssize_t t = 0; t < k; t++) {
        Py_ssize_t i = (a + t) % m;
        scatter_add(&q, p[2 * i] - cx, p[2 * i + 1] - cy, 0.0);
    }
    double theta = 0.5 * atan2(2.0 * q.v[1], q.v[0] - q.v[3]);
    out[2] = cos(theta);
    out[3] = sin(theta);
}

static double max_1e12(double x) { return x < 1e-12 ? 1e-12 : x; } /* np.maximum(x, 1e-12), NaN kept */

/* polygon(bpts, m, idx, n, eps, verts, normals, lengths): contour.extract_contour after its corner search,
 * for n >= 3 sorted corner indices idx (int64) into the C-ordered float64 (m, 2) boundary: each edge's
 * line fitted to its boundary points (corner neighbourhoods trimmed), neighbouring lines intersected (the
 * corner itself when they are nearly parallel or the intersection lies far from it), the polygon turned to
 * positive shoelace area, the outward normals, the vertices moved half a pixel outwards, and the edge
 * lengths: the same float64 operations in the same order as the Python, into verts (n, 2), normals (n, 2)
 * and lengths (n,).
 * Reference: contour._polygon_numpy; the wrapper contour._polygon_c. */
static PyObject *polygon(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer bb, ib, vb, nb, lb;
    Py_ssize_t m, n;
    double eps;
    if (!PyArg_ParseTuple(args, "y*ny*ndw*w*w*", &bb, &m, &ib, &n, &eps, &vb, &nb, &lb))
        return NULL;
    PyObject *ret = NULL;
    double *work = NULL;
    if (m < 1 || n < 3 || check_len(&bb, m * 16, "bpts") < 0 || check_len(&ib, n * 8, "idx") < 0
        || check_len(&vb, n * 16, "verts") < 0 || check_len(&nb, n * 16, "normals") < 0 || check_len(&lb, n * 8, "lengths") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "polygon: bad size");
        goto done;
    }
    {
        const int64_t *idx = (const int64_t *)ib.buf;
        for (Py_ssize_t i = 0; i < n; i++)
            if (idx[i] < 0 || idx[i] >= m || (i > 0 && idx[i] < idx[i - 1])) {
                PyErr_SetString(PyExc_ValueError, "polygon: corner indices must be sorted and in range");
                goto done;
            }
    }
    work = (double *)PyMem_RawMalloc((size_t)n * 7 * sizeof(double));
    if (!work) {
        PyErr_NoMemory();
        goto done;
    }
    {
        const double *b = (const double *)bb.buf;
        const int64_t *idx = (const int64_t *)ib.buf;
        double *v = (double *)vb.buf, *nrm = (double *)nb.buf, *len = (double *)lb.buf;
        double *lines = work, *terms = work + 4 * n, *tmp = work + 5 * n;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < n; i++) {
            Py_ssize_t a = idx[i], e = idx[(i + 1) % n];
            Py_ssize_t k = e > a ? e - a + 1 : (m - a) + e + 1;  /* bpts[a:e + 1] or its wrap */
            Py_ssize_t trim = k / 5 < 3 ? k / 5 : 3;
            if (k - 2 * trim >= 2)
                seg_line(b, m, a + trim, k - 2 * trim, lines + 4 * i);
            else
                seg_line(b, m, a, k, lines + 4 * i);
        }
        for (Py_ssize_t i = 0; i < n; i++) {
            const double *l1 = lines + 4 * (i == 0 ? n - 1 : i - 1), *l2 = lines + 4 * i;
            const double *bp = b + 2 * idx[i];
            double den = l1[2] * l2[3] - l1[3] * l2[2];
            int use = 0;
            double px = 0.0, py = 0.0;
            if (!(fabs(den) < 0.17)) {
                double t = ((l2[0] - l1[0]) * l2[3] - (l2[1] - l1[1]) * l2[2]) / den;
                px = l1[0] + t * l1[2];
                py = l1[1] + t * l1[3];
                double dx = px - bp[0], dy = py - bp[1];
                use = !(sqrt(dx * dx + dy * dy) > 3.0 * eps + 2.0);
            }
            v[2 * i] = use ? px : bp[0];
            v[2 * i + 1] = use ? py : bp[1];
        }
        for (Py_ssize_t i = 0; i < n; i++) {
            Py_ssize_t j = (i + 1) % n;
            terms[i] = v[2 * i] * v[2 * j + 1] - v[2 * j] * v[2 * i + 1];
        }
        if (0.5 * np_pairwise_sum(terms, n) < 0.0)
            for (Py_ssize_t i = 0; i < n / 2; i++)
                for (int c = 0; c < 2; c++) {
                    double t = v[2 * i + c];
                    v[2 * i + c] = v[2 * (n - 1 - i) + c];
                    v[2 * (n - 1 - i) + c] = t;
                }
        for (Py_ssize_t i = 0; i < n; i++) {
            Py_ssize_t j = (i + 1) % n;
            double dx = v[2 * j] - v[2 * i], dy = v[2 * j + 1] - v[2 * i + 1];
            double d = max_1e12(sqrt(dx * dx + dy * dy));
            dx = dx / d;
            dy = dy / d;
            nrm[2 * i] = dy;
            nrm[2 * i + 1] = -dx;
        }
        for (Py_ssize_t i = 0; i < n; i++) {
            const double *pn = nrm + 2 * (i == 0 ? n - 1 : i - 1), *tn = nrm + 2 * i;
            double sx = pn[0] + tn[0], sy = pn[1] + tn[1];
            double ns = sqrt(sx * sx + sy * sy);
            double ch = ns / 2.0;
            ch = ch < 0.3 ? 0.3 : ch;  /* np.maximum(., 0.3) */
            double dm = max_1e12(ns);
            tmp[2 * i] = v[2 * i] + 0.5 * sx / dm / ch;
            tmp[2 * i + 1] = v[2 * i + 1] + 0.5 * sy / dm / ch;
        }
        for (Py_ssize_t i = 0; i < 2 * n; i++)
            v[i] = tmp[i];
        for (Py_ssize_t i = 0; i < n; i++) {
            Py_ssize_t j = (i + 1) % n;
            double dx = v[2 * j] - v[2 * i], dy = v[2 * j + 1] - v[2 * i + 1];
            len[i] = sqrt(dx * dx + dy * dy);
        }
        Py_END_ALLOW_THREADS
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    PyMem_RawFree(work);
    PyBuffer_Release(&bb);
    PyBuffer_Release(&ib);
    PyBuffer_Release(&vb);
    PyBuffer_Release(&nb);
    PyBuffer_Release(&lb);
    return ret;
}

PyMethodDef graspalign_contour_methods[] = {
    {"first_matches", first_matches, METH_VARARGS, "first_matches(...) -> bool: contour._first_indices."},
    {"polygon", polygon, METH_VARARGS, "polygon(bpts, m, idx, n, eps, verts, normals, lengths): the contour's polygon."},
    {"lsq_line", lsq_line, METH_VARARGS, "lsq_line(points, n) -> (centroid, direction): contour._fit_line."},
    {NULL, NULL, 0, NULL},
};
