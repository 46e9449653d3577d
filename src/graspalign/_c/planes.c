/* Kernels of graspalign.planes: the plane window's moments, the eight-triangle planes, the moment fit
 * (_fit), and the consensus plane search (_extract, _reassign).
 * Each kernel's comment names its numpy reference. */
#include "kernels.h"

/* window_usable(z, valid, h, w, za, lim, usable) -> count: usable = valid and |z - za| < lim (float64,
 * as planes._window; lim = inf keeps every valid pixel), uint8 0/1 of the (h, w) window.
 * Reference: planes._window_points_numpy (with window_moments); the wrapper planes._window_points_c. */
static PyObject *window_usable(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, vb, ub;
    Py_ssize_t h, w;
    double za, lim;
    if (!PyArg_ParseTuple(args, "y*y*nnddw*", &zb, &vb, &h, &w, &za, &lim, &ub))
        return NULL;
    PyObject *ret = NULL;
    if (h < 0 || w < 0 || check_len(&zb, h * w * 8, "z") < 0 || check_len(&vb, h * w, "valid") < 0
        || check_len(&ub, h * w, "usable") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "window_usable: bad size");
        goto done;
    }
    {
        const double *z = (const double *)zb.buf;
        const unsigned char *v = (const unsigned char *)vb.buf;
        unsigned char *u = (unsigned char *)ub.buf;
        Py_ssize_t cnt = 0;
        for (Py_ssize_t i = 0; i < h * w; i++) {
            unsigned char ok = v[i] && fabs(z[i] - za) < lim;
            u[i] = ok;
            cnt += ok;
        }
        ret = PyLong_FromSsize_t(cnt);
    }
done:
    PyBuffer_Release(&zb);
    PyBuffer_Release(&vb);
    PyBuffer_Release(&ub);
    return ret;
}

/* window_moments(z, usable, h, w, xs, ys, ax, ay, za, inv, ai, aj, step, rows, cols, mom, lattice)
 * -> a_pos: for the N usable pixels of the (h, w) float64 window in raster order, their rows and
 * columns (int64), the (10, N) moment rows of planes._window (q = ((z xs - ax) inv, (z ys - ay) inv,
 * (z - za) inv), 1, then the products qx qx, qx qy, qx qz, qy qy, qy qz, qz qz), whether they lie on
 * the step lattice through (ai, aj) (uint8), and the number of usable pixels before (ai, aj).
 * Reference: planes._window_points_numpy (with window_usable); the wrapper planes._window_points_c. */
static PyObject *window_moments(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, ub, xb, yb, rb, cb, mb, lb;
    Py_ssize_t h, w, ai, aj, step;
    double ax, ay, za, inv;
    if (!PyArg_ParseTuple(args, "y*y*nny*y*ddddnnnw*w*w*w*", &zb, &ub, &h, &w, &xb, &yb, &ax, &ay, &za, &inv, &ai,
                          &aj, &step, &rb, &cb, &mb, &lb))
        return NULL;
    PyObject *ret = NULL;
    Py_ssize_t n = 0;
    if (h < 0 || w < 0 || step < 1 || check_len(&zb, h * w * 8, "z") < 0 || check_len(&ub, h * w, "usable") < 0
        || check_len(&xb, w * 8, "xs") < 0 || check_len(&yb, h * 8, "ys") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "window_moments: bad size");
        goto done;
    }
    n = rb.len / 8;
    if (check_len(&cb, n * 8, "cols") < 0 || check_len(&mb, 10 * n * 8, "mom") < 0 || check_len(&lb, n, "lattice") < 0)
        goto done;
    {
        const double *z = (const double *)zb.buf, *xs = (const double *)xb.buf, *ys = (const double *)yb.buf;
        const unsigned char *u = (const unsigned char *)ub.buf;
        int64_t *rows = (int64_t *)rb.buf, *cols = (int64_t *)cb.buf;
        double *m = (double *)mb.buf;
        unsigned char *lat = (unsigned char *)lb.buf;
        Py_ssize_t k = 0, a_pos = 0, a_flat = ai * w + aj, ri = ai % step, rj = aj % step;
        for (Py_ssize_t i = 0; i < h; i++) {
            for (Py_ssize_t j = 0; j < w; j++) {
                Py_ssize_t f = i * w + j;
                if (!u[f])
                    continue;
                if (k >= n) {
                    PyErr_SetString(PyExc_ValueError, "window_moments: more usable pixels than room");
                    goto done;
                }
                if (f < a_flat)
                    a_pos++;
                double zu = z[f];
                double qx = zu * xs[j];
                qx = qx - ax;
                double qy = zu * ys[i];
                qy = qy - ay;
                double qz = zu - za;
                qx = qx * inv;
                qy = qy * inv;
                qz = qz * inv;
                rows[k] = i;
                cols[k] = j;
                m[k] = qx;
                m[n + k] = qy;
                m[2 * n + k] = qz;
                m[3 * n + k] = 1.0;
                m[4 * n + k] = qx * qx;
                m[5 * n + k] = qx * qy;
                m[6 * n + k] = qx * qz;
                m[7 * n + k] = qy * qy;
                m[8 * n + k] = qy * qz;
                m[9 * n + k] = qz * qz;
                lat[k] = (i % step == ri) && (j % step == rj);
                k++;
            }
        }
        if (k != n) {
            PyErr_SetString(PyExc_ValueError, "window_moments: fewer usable pixels than room");
            goto done;
        }
        ret = PyLong_FromSsize_t(a_pos);
    }
done:
    PyBuffer_Release(&zb);
    PyBuffer_Release(&ub);
    PyBuffer_Release(&xb);
    PyBuffer_Release(&yb);
    PyBuffer_Release(&rb);
    PyBuffer_Release(&cb);
    PyBuffer_Release(&mb);
    PyBuffer_Release(&lb);
    return ret;
}

/* triangle_planes(z, valid, h, w, xs, ys, ax, ay, az, inv, off_i, off_j, m, n_fan, a_pos, k, rows, cols,
 * hyp): planes._triangle_planes of the m triangles whose vertex r has slice row off_i[r, t] + rows[c]
 * and column off_j[r, t] + cols[c] (int64 (3, m) and (N,)), c = a_pos for t < n_fan, else k[t - n_fan]
 * (int64): the (4, m) float64 hyp columns [unit normal, offset] in window units, all NaN for a
 * degenerate triangle. z float64 and valid uint8 are the (h, w) slice, xs (w,) and ys (h,) its rays.
 * Reference: planes._centred_triangle_planes_numpy; the wrapper planes._centred_triangle_planes_c. */
static PyObject *triangle_planes(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, vb, xb, yb, oib, ojb, kb, rb, cb, hb;
    Py_ssize_t h, w, m, n_fan, a_pos;
    double ax, ay, az, inv;
    if (!PyArg_ParseTuple(args, "y*y*nny*y*ddddy*y*nnny*y*y*w*", &zb, &vb, &h, &w, &xb, &yb, &ax, &ay, &az, &inv,
                          &oib, &ojb, &m, &n_fan, &a_pos, &kb, &rb, &cb, &hb))
        return NULL;
    PyObject *ret = NULL;
    Py_ssize_t n = rb.len / 8;
    if (h < 1 || w < 1 || m < 0 || n_fan < 0 || n_fan > m || check_len(&zb, h * w * 8, "z") < 0
        || check_len(&vb, h * w, "valid") < 0 || check_len(&xb, w * 8, "xs") < 0 || check_len(&yb, h * 8, "ys") < 0
        || check_len(&oib, 3 * m * 8, "off_i") < 0 || check_len(&ojb, 3 * m * 8, "off_j") < 0
        || check_len(&kb, (m - n_fan) * 8, "k") < 0 || check_len(&cb, n * 8, "cols") < 0
        || check_len(&hb, 4 * m * 8, "hyp") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "triangle_planes: bad size");
        goto done;
    }
    {
        const double *z = (const double *)zb.buf, *xs = (const double *)xb.buf, *ys = (const double *)yb.buf;
        const unsigned char *valid = (const unsigned char *)vb.buf;
        const int64_t *oi = (const int64_t *)oib.buf, *oj = (const int64_t *)ojb.buf, *kk = (const int64_t *)kb.buf;
        const int64_t *rows = (const int64_t *)rb.buf, *cols = (const int64_t *)cb.buf;
        double *hyp = (double *)hb.buf;
        for (Py_ssize_t t = 0; t < m; t++) {
            int64_t c = t < n_fan ? (int64_t)a_pos : kk[t - n_fan];
            if (c < 0 || c >= n) {
                PyErr_SetString(PyExc_IndexError, "triangle_planes: centre index out of range");
                goto done;
            }
            double v[3][3];  /* v[vertex][axis]: the vertices as window points */
            for (int r = 0; r < 3; r++) {
                int64_t ti = oi[r * m + t] + rows[c], tj = oj[r * m + t] + cols[c];
                int inside = (uint64_t)ti < (uint64_t)h && (uint64_t)tj < (uint64_t)w;
                double zt = NAN;
                if (inside && valid[ti * w + tj])
                    zt = z[ti * w + tj];
                /* xs.take(tj, mode="clip"): the ray of a clipped index (its product with NaN is NaN). */
                int64_t cj = tj < 0 ? 0 : (tj >= w ? w - 1 : tj), ci = ti < 0 ? 0 : (ti >= h ? h - 1 : ti);
                double px = zt * xs[cj], py = zt * ys[ci], pz = zt - az;
                px = px - ax;
                py = py - ay;
                v[r][0] = px * inv;
                v[r][1] = py * inv;
                v[r][2] = pz * inv;
            }
            double e1[3], e2[3], nv[3];
            for (int a = 0; a < 3; a++) {
                e1[a] = v[1][a] - v[0][a];
                e2[a] = v[2][a] - v[0][a];
            }
            nv[0] = e1[1] * e2[2] - e1[2] * e2[1];
            nv[1] = e1[2] * e2[0] - e1[0] * e2[2];
            nv[2] = e1[0] * e2[1] - e1[1] * e2[0];
            double nn = nv[0] * nv[0] + nv[1] * nv[1];
            nn = nn + nv[2] * nv[2];
            double s1 = e1[0] * e1[0] + e1[1] * e1[1];
            s1 = s1 + e1[2] * e1[2];
            double s2 = e2[0] * e2[0] + e2[1] * e2[1];
            s2 = s2 + e2[2] * e2[2];
            double lim = 1e-24 * s1;
            lim = lim * s2;
            double d = sqrt(nn > lim ? nn : NAN);
            for (int a = 0; a < 3; a++)
                hyp[a * m + t] = nv[a] / d;
            /* np.add.reduce starts from its identity +0.0: a sum of -0.0 terms is +0.0 */
            double off = 0.0 + hyp[t] * v[0][0];
            off = off + hyp[m + t] * v[0][1];
            off = off + hyp[2 * m + t] * v[0][2];
            hyp[3 * m + t] = -off;
        }
        ret = Py_None;
        Py_INCREF(ret);
    }
done:
    PyBuffer_Release(&zb);
    PyBuffer_Release(&vb);
    PyBuffer_Release(&xb);
    PyBuffer_Release(&yb);
    PyBuffer_Release(&oib);
    PyBuffer_Release(&ojb);
    PyBuffer_Release(&kb);
    PyBuffer_Release(&rb);
    PyBuffer_Release(&cb);
    PyBuffer_Release(&hb);
    return ret;
}

/* planes._fit of the moment sums s[10] (anchor ax, ay, az, unit): 1 and out = (nx, ny, nz, offset, px, py, pz,
 * rms, count), or 0 when k == 0 or the eigenvector needs LAPACK. */
static int fit_core(const double *s, double ax, double ay, double az, double unit, double out[9])
{
    double k = s[3];
    if (k == 0.0)
        return 0;
    double cx = s[0] / k, cy = s[1] / k, cz = s[2] / k;
    double a00 = s[4] / k - cx * cx, a01 = s[5] / k - cx * cy, a02 = s[6] / k - cx * cz;
    double a11 = s[7] / k - cy * cy, a12 = s[8] / k - cy * cz, a22 = s[9] / k - cz * cz;
    double nv[3];
    if (!smallest_eigvec(a00, a01, a02, a11, a12, a22, nv))
        return 0;
    double nx = nv[0], ny = nv[1], nz = nv[2];
    double px = cx * unit + ax, py = cy * unit + ay, pz = cz * unit + az;
    double side = nx * px + ny * py;
    if (side + nz * pz > 0.0) {  /* face the camera centre */
        nx = -nx;
        ny = -ny;
        nz = -nz;
    }
    double r0 = a00 * nx + a01 * ny, r1 = a01 * nx + a11 * ny, r2 = a02 * nx + a12 * ny;
    r0 = r0 + a02 * nz;
    r1 = r1 + a12 * nz;
    r2 = r2 + a22 * nz;
    double var = nx * r0 + ny * r1;
    var = var + nz * r2;
    double off = nx * cx + ny * cy;
    off = -(off + nz * cz);
    out[0] = nx;
    out[1] = ny;
    out[2] = nz;
    out[3] = off;
    out[4] = px;
    out[5] = py;
    out[6] = pz;
    out[7] = sqrt(0.0 > var ? 0.0 : var) * unit;  /* Python's max(var, 0.0) */
    out[8] = rint(k);
    return 1;
}

/* fit(s, ax, ay, az, unit) -> (nx, ny, nz, offset, px, py, pz, rms, count) | None: planes._fit of the
 * moment sums s (10 float64) of a window's point subset, anchor (ax, ay, az) and unit; None when its
 * eigenvector needs LAPACK (then the Python code runs).
 * Reference: planes._fit_numpy; the wrapper planes._fit_c. */
static PyObject *fit(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer sb;
    double ax, ay, az, unit;
    if (!PyArg_ParseTuple(args, "y*dddd", &sb, &ax, &ay, &az, &unit))
        return NULL;
    if (check_len(&sb, 10 * 8, "s") < 0) {
        PyBuffer_Release(&sb);
        return NULL;
    }
    double sv[10], o[9];
    memcpy(sv, sb.buf, sizeof sv);
    PyBuffer_Release(&sb);
    if (!fit_core(sv, ax, ay, az, unit, o))  /* k == 0: Python raises ZeroDivisionError; LAPACK: Python */
        Py_RETURN_NONE;
    return Py_BuildValue("(ddddddddN)", o[0], o[1], o[2], o[3], o[4], o[5], o[6], o[7], PyLong_FromDouble(o[8]));
}

/* |((h0 q0 + h1 q1) + h2 q2) + h3 w| of window point i (the plane search's homogeneous distance, as the
 * Python references sum it). */
static double hom_dist(const double h[4], const double *q0, const double *q1, const double *q2, const double *w,
                       Py_ssize_t i)
{
    double d = h[0] * q0[i] + h[1] * q1[i];
    d = d + h[2] * q2[i];
    return fabs(d + h[3] * w[i]);
}

/* sel[i] = hom_dist(h, ., i) < thr for the n window points; the count, and (when prev is given) whether sel
 * equals prev in *same. */
static Py_ssize_t select_within(const double h[4], const double *q0, const double *q1, const double *q2,
                                const double *w, Py_ssize_t n, double thr, unsigned char *sel,
                                const unsigned char *prev, int *same)
{
    Py_ssize_t cnt = 0, i = 0;
    int eq = prev != NULL;
#if defined(__SSE2__)
    {
        /* Two points at a time: hom_dist's operations per lane. */
        const __m128d v0 = _mm_set1_pd(h[0]), v1 = _mm_set1_pd(h[1]), v2 = _mm_set1_pd(h[2]), v3 = _mm_set1_pd(h[3]);
        const __m128d vt = _mm_set1_pd(thr), sign = _mm_set1_pd(-0.0);
        for (; i + 2 <= n; i += 2) {
            __m128d d = _mm_add_pd(_mm_mul_pd(v0, _mm_loadu_pd(q0 + i)), _mm_mul_pd(v1, _mm_loadu_pd(q1 + i)));
            d = _mm_add_pd(d, _mm_mul_pd(v2, _mm_loadu_pd(q2 + i)));
            d = _mm_add_pd(d, _mm_mul_pd(v3, _mm_loadu_pd(w + i)));
            int bits = _mm_movemask_pd(_mm_cmplt_pd(_mm_andnot_pd(sign, d), vt));
            unsigned char s0 = (unsigned char)(bits & 1), s1 = (unsigned char)(bits >> 1);
            sel[i] = s0;
            sel[i + 1] = s1;
            cnt += s0 + s1;
            if (eq && (s0 != prev[i] || s1 != prev[i + 1]))
                eq = 0;
        }
    }
#endif
    for (; i < n; i++) {
        sel[i] = hom_dist(h, q0, q1, q2, w, i) < thr;
        cnt += sel[i];
        if (eq && sel[i] != prev[i])
            eq = 0;
    }
    if (same)
        *same = eq;
    return cnt;
}

/* The moment sums of the selected columns of the C-ordered (rows, n) mom (rows <= 16), each row's in column
 * order from the first selected (planes._sel_sums); at least one column selected. */
static void sel_sums(const double *mom, Py_ssize_t rows, Py_ssize_t n, const unsigned char *sel, double *out)
{
    Py_ssize_t i = 0;
    while (i < n && !sel[i])
        i++;
    double acc[16];
    for (Py_ssize_t r = 0; r < rows; r++)
        acc[r] = i < n ? mom[r * n + i] : 0.0;
    for (i = i + 1; i < n; i++) {
        if (!sel[i])
            continue;
        for (Py_ssize_t r = 0; r < rows; r++)
            acc[r] = acc[r] + mom[r * n + i];
    }
    for (Py_ssize_t r = 0; r < rows; r++)
        out[r] = acc[r];
}

/* column_sums(mom, rows, n, sel, out): planes._sel_sums of the C-ordered float64 (rows <= 16, n) mom and the
 * uint8 (n,) sel (at least one set) into the float64 (rows,) out.
 * Reference: planes._selected_sums_numpy; the wrapper planes._selected_sums_c. */
static PyObject *column_sums(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer mb, sb, ob;
    Py_ssize_t rows, n;
    if (!PyArg_ParseTuple(args, "y*nny*w*", &mb, &rows, &n, &sb, &ob))
        return NULL;
    PyObject *ret = NULL;
    if (rows < 1 || rows > 16 || n < 1 || check_len(&mb, rows * n * 8, "mom") < 0 || check_len(&sb, n, "sel") < 0
        || check_len(&ob, rows * 8, "out") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "column_sums: bad size");
        goto done;
    }
    sel_sums((const double *)mb.buf, rows, n, (const unsigned char *)sb.buf, (double *)ob.buf);
    ret = Py_None;
    Py_INCREF(ret);
done:
    PyBuffer_Release(&mb);
    PyBuffer_Release(&sb);
    PyBuffer_Release(&ob);
    return ret;
}

static const double RAD_TO_DEG = 180.0 / 3.141592653589793;  /* CPython's math.degrees factor */

/* extract(mom, n, lattice, hyp, m, thr, thr32, sub_min, min_count, max_planes, refine, merge_deg, ax, ay, az,
 * unit) -> [(mask bytes, fit 9-tuple, exact)] | None: planes._extract on the window moments (10, n), the
 * lattice flags (n,) uint8 and the hypotheses (4, m); None when a fit needs LAPACK (the Python runs).
 * Reference: planes._extract_numpy; the wrapper planes._extract_c. */
static PyObject *extract(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer mb, lb, hb;
    Py_ssize_t n, m, sub_min, min_count, max_planes, refine;
    double thr, merge_deg, ax, ay, az, unit;
    float thr32;
    if (!PyArg_ParseTuple(args, "y*ny*y*ndfnnnnddddd", &mb, &n, &lb, &hb, &m, &thr, &thr32, &sub_min, &min_count,
                          &max_planes, &refine, &merge_deg, &ax, &ay, &az, &unit))
        return NULL;
    PyObject *ret = NULL;
    unsigned char *hits = NULL, *fre = NULL, *sel = NULL, *prev = NULL, *masks = NULL;
    Py_ssize_t *lat = NULL, *counts = NULL;
    double *qw = NULL, *fits = NULL;
    float *qf = NULL;
    int *exact = NULL;
    if (n < 1 || m < 0 || max_planes < 0 || refine < 0 || check_len(&mb, 10 * n * 8, "mom") < 0
        || check_len(&lb, n, "lattice") < 0 || check_len(&hb, 4 * m * 8, "hyp") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "extract: bad size");
        goto done;
    }
    const double *mom = (const double *)mb.buf, *hyp = (const double *)hb.buf;
    const unsigned char *lattice = (const unsigned char *)lb.buf;
    Py_ssize_t ns = 0;
    for (Py_ssize_t i = 0; i < n; i++)
        ns += lattice[i] != 0;
    size_t mp = (size_t)(max_planes > 0 ? max_planes : 1);
    hits = (unsigned char *)PyMem_RawMalloc((size_t)(m * ns > 0 ? m * ns : 1));
    fre = (unsigned char *)PyMem_RawMalloc((size_t)(ns > 0 ? ns : 1));
    sel = (unsigned char *)PyMem_RawMalloc((size_t)n);
    prev = (unsigned char *)PyMem_RawMalloc((size_t)n);
    masks = (unsigned char *)PyMem_RawMalloc(mp * (size_t)n);
    lat = (Py_ssize_t *)PyMem_RawMalloc((size_t)(ns > 0 ? ns : 1) * sizeof(Py_ssize_t));
    qw = (double *)PyMem_RawMalloc((size_t)n * sizeof(double));
    fits = (double *)PyMem_RawMalloc(mp * 9 * sizeof(double));
    exact = (int *)PyMem_RawMalloc(mp * sizeof(int));
    counts = (Py_ssize_t *)PyMem_RawMalloc((size_t)(m > 0 ? m : 1) * sizeof(Py_ssize_t));
    qf = (float *)PyMem_RawMalloc((size_t)(ns > 0 ? ns : 1) * 4 * sizeof(float));
    if (!hits || !fre || !sel || !prev || !masks || !lat || !qw || !fits || !exact || !counts || !qf) {
        PyErr_NoMemory();
        goto done;
    }
    int fallback = 0;
    Py_ssize_t np_ = 0;
    const Py_ssize_t M = m;  /* a copy the stores below cannot alias (m's address went to PyArg_ParseTuple) */
    Py_BEGIN_ALLOW_THREADS
    const double *q0 = mom, *q1 = mom + n, *q2 = mom + 2 * n, *q3 = mom + 3 * n;
    for (Py_ssize_t i = 0, t = 0; i < n; i++)
        if (lattice[i])
            lat[t++] = i;
    /* float32 scores of every hypothesis on the lattice points, whose coordinates are converted to float32
     * once (columns qf[0..3]); four points at a time with SSE (the same float32 operations per point). */
    {
        const float t32 = thr32;
        float *qf0 = qf, *qf1 = qf + ns, *qf2 = qf + 2 * ns, *qf3 = qf + 3 * ns;
        for (Py_ssize_t t = 0; t < ns; t++) {
            Py_ssize_t i = lat[t];
            qf0[t] = (float)q0[i];
            qf1[t] = (float)q1[i];
            qf2[t] = (float)q2[i];
            qf3[t] = (float)q3[i];
        }
        for (Py_ssize_t k = 0; k < m; k++) {
            float h0 = (float)hyp[k], h1 = (float)hyp[m + k], h2 = (float)hyp[2 * m + k], h3 = (float)hyp[3 * m + k];
            unsigned char *hr = hits + k * ns;
            Py_ssize_t t = 0;
#if defined(__SSE2__)
            const __m128 v0 = _mm_set1_ps(h0), v1 = _mm_set1_ps(h1), v2 = _mm_set1_ps(h2), v3 = _mm_set1_ps(h3);
            const __m128 vt = _mm_set1_ps(t32), sign = _mm_set1_ps(-0.0f);
            for (; t + 4 <= ns; t += 4) {
                __m128 d = _mm_add_ps(_mm_mul_ps(v0, _mm_loadu_ps(qf0 + t)), _mm_mul_ps(v1, _mm_loadu_ps(qf1 + t)));
                d = _mm_add_ps(d, _mm_mul_ps(v2, _mm_loadu_ps(qf2 + t)));
                d = _mm_add_ps(d, _mm_mul_ps(v3, _mm_loadu_ps(qf3 + t)));
                int bits = _mm_movemask_ps(_mm_cmplt_ps(_mm_andnot_ps(sign, d), vt));
                hr[t] = (unsigned char)(bits & 1);
                hr[t + 1] = (unsigned char)((bits >> 1) & 1);
                hr[t + 2] = (unsigned char)((bits >> 2) & 1);
                hr[t + 3] = (unsigned char)((bits >> 3) & 1);
            }
#endif
            for (; t < ns; t++) {
                float d = h0 * qf0[t] + h1 * qf1[t];
                d = d + h2 * qf2[t];
                d = d + h3 * qf3[t];
                hr[t] = fabsf(d) < t32;
            }
        }
    }
    for (Py_ssize_t t = 0; t < ns; t++)
        fre[t] = 1;
    for (Py_ssize_t i = 0; i < n; i++)
        qw[i] = q3[i];
    /* Inlier counts on the free lattice points (all free now; recounted after each plane takes some). */
    for (Py_ssize_t k = 0; k < m; k++) {
        const unsigned char *hr = hits + k * ns;
        Py_ssize_t c = 0;
        for (Py_ssize_t t = 0; t < ns; t++)
            c += hr[t];
        counts[k] = c;
    }
    for (Py_ssize_t round_ = 0; round_ < 2 * max_planes && !fallback; round_++) {
        if (np_ >= max_planes)
            break;
        Py_ssize_t best = 0, best_c = -1;
        for (Py_ssize_t k = 0; k < m; k++)
            if (counts[k] > best_c) {
                best_c = counts[k];
                best = k;
            }
        if (m == 0 || best_c < sub_min)
            break;
        double h[4] = {hyp[best], hyp[m + best], hyp[2 * m + best], hyp[3 * m + best]}, fv[9], sums[10];
        int have_fit = 0, have_prev = 0, ex = 0, broke = 0;
        Py_ssize_t cnt = 0;
        for (Py_ssize_t it = 0; it < refine; it++) {
            int same;
            cnt = select_within(h, q0, q1, q2, qw, n, thr, sel, have_prev ? prev : NULL, &same);
            if (same) {
                ex = 1;
                broke = 1;
                break;
            }
            if (cnt < 3) {
                broke = 1;
                break;
            }
            memcpy(prev, sel, (size_t)n);
            have_prev = 1;
            sel_sums(mom, 10, n, sel, sums);
            if (!fit_core(sums, ax, ay, az, unit, fv)) {
                fallback = 1;
                break;
            }
            have_fit = 1;
            h[0] = fv[0];
            h[1] = fv[1];
            h[2] = fv[2];
            h[3] = fv[3];
        }
        if (fallback)
            break;
        if (!broke)  /* what the last fit selects */
            cnt = select_within(h, q0, q1, q2, qw, n, thr, sel, NULL, NULL);
        if (!have_fit || cnt < min_count) {
            memset(hits + best * ns, 0, (size_t)ns);
            counts[best] = 0;
            continue;
        }
        int merged = 0;
        for (Py_ssize_t j = 0; j < np_; j++) {
            const double *fj = fits + 9 * j;
            double dot = h[0] * fj[0] + h[1] * fj[1];
            dot = fabs(dot + h[2] * fj[2]);
            double ang = acos(dot < 1.0 ? dot : 1.0) * RAD_TO_DEG;
            if (ang < merge_deg) {
                unsigned char *mj = masks + j * n;
                double sj[10];
                sel_sums(mom, 4, n, mj, sj);
                double t = sj[0] * h[0] + sj[1] * h[1];
                t = t + sj[2] * h[2];
                if (fabs(t / sj[3] + h[3]) < thr) {
                    for (Py_ssize_t i = 0; i < n; i++)
                        mj[i] = (unsigned char)(sel[i] | mj[i]);
                    memcpy(sel, mj, (size_t)n);
                    sel_sums(mom, 10, n, sel, sums);
                    if (!fit_core(sums, ax, ay, az, unit, fits + 9 * j)) {
                        fallback = 1;
                        break;
                    }
                    exact[j] = 1;
                    merged = 1;
                    break;
                }
            }
        }
        if (fallback)
            break;
        if (!merged) {
            memcpy(masks + np_ * n, sel, (size_t)n);
            memcpy(fits + 9 * np_, fv, 9 * sizeof(double));
            exact[np_] = ex;
            np_++;
        }
        for (Py_ssize_t i = 0; i < n; i++)
            if (sel[i])
                qw[i] = NAN;
        /* Take this plane's lattice points, then count each hypothesis' hits among the free ones again (the
         * same integers as decrementing; a contiguous row of hits at a time, which the compiler vectorises). */
        Py_ssize_t ntk = 0;
        for (Py_ssize_t t = 0; t < ns; t++)
            if (fre[t] && sel[lat[t]]) {
                fre[t] = 0;
                ntk++;
            }
        for (Py_ssize_t k = 0; k < M && ntk > 0; k++) {
            const unsigned char *hr = hits + k * ns;
            unsigned int c = 0;
            for (Py_ssize_t t = 0; t < ns; t++)
                c += (unsigned int)(hr[t] & fre[t]);
            counts[k] = (Py_ssize_t)c;
        }
    }
    Py_END_ALLOW_THREADS
    if (fallback) {
        ret = Py_None;
        Py_INCREF(ret);
        goto done;
    }
    ret = PyList_New(np_);
    if (!ret)
        goto done;
    for (Py_ssize_t j = 0; j < np_; j++) {
        const double *f = fits + 9 * j;
        PyObject *item = Py_BuildValue("(y#(ddddddddd)i)", (const char *)(masks + j * n), n, f[0], f[1], f[2], f[3],
                                       f[4], f[5], f[6], f[7], f[8], exact[j]);
        if (!item) {
            Py_DECREF(ret);
            ret = NULL;
            goto done;
        }
        PyList_SET_ITEM(ret, j, item);
    }
done:
    PyMem_RawFree(hits);
    PyMem_RawFree(fre);
    PyMem_RawFree(sel);
    PyMem_RawFree(prev);
    PyMem_RawFree(masks);
    PyMem_RawFree(lat);
    PyMem_RawFree(qw);
    PyMem_RawFree(fits);
    PyMem_RawFree(exact);
    PyMem_RawFree(counts);
    PyMem_RawFree(qf);
    PyBuffer_Release(&mb);
    PyBuffer_Release(&lb);
    PyBuffer_Release(&hb);
    return ret;
}

/* reassign(mom, n, sets, k, fits, exact, thr, min_count, refine, ax, ay, az, unit) -> [(mask bytes, fit 9-tuple)]
 * | None: planes._reassign of k >= 2 greedy planes: their (k, n) uint8 inlier sets, (k, 9) float64 fits
 * (h, centroid, rms, count) and int32 exact flags; None when a fit needs LAPACK (the Python runs).
 * Reference: planes._reassign_numpy; the wrapper planes._reassign_c. */
static PyObject *reassign(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer mb, sb, fb, eb;
    Py_ssize_t n, k, min_count, refine;
    double thr, ax, ay, az, unit;
    if (!PyArg_ParseTuple(args, "y*ny*ny*y*dnndddd", &mb, &n, &sb, &k, &fb, &eb, &thr, &min_count, &refine, &ax, &ay,
                          &az, &unit))
        return NULL;
    PyObject *ret = NULL;
    unsigned char *sets = NULL, *nw = NULL;
    double *sums = NULL, *ph = NULL, *fv = NULL, *best = NULL;
    int *valid = NULL;
    Py_ssize_t *near = NULL, *cnt = NULL;
    if (n < 1 || k < 2 || refine < 0 || check_len(&mb, 10 * n * 8, "mom") < 0 || check_len(&sb, k * n, "sets") < 0
        || check_len(&fb, k * 9 * 8, "fits") < 0 || check_len(&eb, k * 4, "exact") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "reassign: bad size");
        goto done;
    }
    sets = (unsigned char *)PyMem_RawMalloc((size_t)(k * n));
    nw = (unsigned char *)PyMem_RawMalloc((size_t)(k * n));
    sums = (double *)PyMem_RawMalloc((size_t)k * 10 * sizeof(double));
    ph = (double *)PyMem_RawMalloc((size_t)k * 4 * sizeof(double));
    fv = (double *)PyMem_RawMalloc((size_t)k * 9 * sizeof(double));
    best = (double *)PyMem_RawMalloc((size_t)n * sizeof(double));
    valid = (int *)PyMem_RawMalloc((size_t)k * sizeof(int));
    near = (Py_ssize_t *)PyMem_RawMalloc((size_t)n * sizeof(Py_ssize_t));
    cnt = (Py_ssize_t *)PyMem_RawMalloc((size_t)k * sizeof(Py_ssize_t));
    if (!sets || !nw || !sums || !ph || !fv || !best || !valid || !near || !cnt) {
        PyErr_NoMemory();
        goto done;
    }
    const double *mom = (const double *)mb.buf, *fin = (const double *)fb.buf;
    const int32_t *ex = (const int32_t *)eb.buf;
    memcpy(sets, sb.buf, (size_t)(k * n));
    memcpy(fv, fin, (size_t)k * 9 * sizeof(double));
    int fallback = 0;
    Py_BEGIN_ALLOW_THREADS
    const double *q0 = mom, *q1 = mom + n, *q2 = mom + 2 * n, *q3 = mom + 3 * n;
    for (Py_ssize_t j = 0; j < k; j++) {
        sel_sums(mom, 10, n, sets + j * n, sums + 10 * j);
        valid[j] = ex[j] != 0;
        for (int c = 0; c < 4; c++)
            ph[4 * j + c] = fin[9 * j + c];
        if (!valid[j]) {  /* through the set's centroid */
            const double *sj = sums + 10 * j;
            double c0 = sj[0] / sj[3], c1 = sj[1] / sj[3], c2 = sj[2] / sj[3];
            double d = ph[4 * j] * c0 + ph[4 * j + 1] * c1;
            ph[4 * j + 3] = -(d + ph[4 * j + 2] * c2);
        }
    }
    for (Py_ssize_t it = 0; it < refine; it++) {
        if (k < 2)
            break;
        for (Py_ssize_t j = 0; j < k; j++) {
            const double *h = ph + 4 * j;
            for (Py_ssize_t i = 0; i < n; i++) {
                double d = hom_dist(h, q0, q1, q2, q3, i);
                if (j == 0) {
                    best[i] = d;
                    near[i] = 0;
                } else {
                    if (d < best[i])
                        near[i] = j;
                    best[i] = best[i] < d ? best[i] : d;  /* np.minimum (no NaN here) */
                }
            }
        }
        int same = 1;
        for (Py_ssize_t j = 0; j < k; j++) {
            Py_ssize_t c = 0;
            unsigned char *row = nw + j * n;
            const unsigned char *old = sets + j * n;
            for (Py_ssize_t i = 0; i < n; i++) {
                row[i] = (unsigned char)((near[i] == j) & (best[i] < thr));
                c += row[i];
                if (row[i] != (old[i] != 0))
                    same = 0;
            }
            cnt[j] = c;
        }
        if (same)
            break;
        Py_ssize_t kk = 0;
        for (Py_ssize_t j = 0; j < k; j++)
            if (cnt[j] >= min_count) {
                memcpy(sets + kk * n, nw + j * n, (size_t)n);
                kk++;
            }
        k = kk;
        for (Py_ssize_t j = 0; j < k; j++) {
            sel_sums(mom, 10, n, sets + j * n, sums + 10 * j);
            if (!fit_core(sums + 10 * j, ax, ay, az, unit, fv + 9 * j)) {
                fallback = 1;
                break;
            }
            valid[j] = 1;
            for (int c = 0; c < 4; c++)
                ph[4 * j + c] = fv[9 * j + c];
        }
        if (fallback)
            break;
    }
    if (!fallback)
        for (Py_ssize_t j = 0; j < k; j++)
            if (!valid[j] && !fit_core(sums + 10 * j, ax, ay, az, unit, fv + 9 * j)) {
                fallback = 1;
                break;
            }
    Py_END_ALLOW_THREADS
    if (fallback) {
        ret = Py_None;
        Py_INCREF(ret);
        goto done;
    }
    ret = PyList_New(k);
    if (!ret)
        goto done;
    for (Py_ssize_t j = 0; j < k; j++) {
        const double *f = fv + 9 * j;
        PyObject *item = Py_BuildValue("(y#(ddddddddd))", (const char *)(sets + j * n), n, f[0], f[1], f[2], f[3], f[4],
                                       f[5], f[6], f[7], f[8]);
        if (!item) {
            Py_DECREF(ret);
            ret = NULL;
            goto done;
        }
        PyList_SET_ITEM(ret, j, item);
    }
done:
    PyMem_RawFree(sets);
    PyMem_RawFree(nw);
    PyMem_RawFree(sums);
    PyMem_RawFree(ph);
    PyMem_RawFree(fv);
    PyMem_RawFree(best);
    PyMem_RawFree(valid);
    PyMem_RawFree(near);
    PyMem_RawFree(cnt);
    PyBuffer_Release(&mb);
    PyBuffer_Release(&sb);
    PyBuffer_Release(&fb);
    PyBuffer_Release(&eb);
    return ret;
}

PyMethodDef graspalign_planes_methods[] = {
    {"window_usable", window_usable, METH_VARARGS, "window_usable(...) -> count: planes._window's usable mask."},
    {"window_moments", window_moments, METH_VARARGS, "window_moments(...) -> a_pos: planes._window's moments."},
    {"triangle_planes", triangle_planes, METH_VARARGS, "triangle_planes(...): planes._triangle_planes."},
    {"fit", fit, METH_VARARGS, "fit(s, ax, ay, az, unit) -> fit tuple | None: planes._fit."},
    {"column_sums", column_sums, METH_VARARGS, "column_sums(mom, rows, n, sel, out): planes._sel_sums."},
    {"reassign", reassign, METH_VARARGS, "reassign(...) -> [(mask, fit)] | None: planes._reassign."},
    {"extract", extract, METH_VARARGS, "extract(...) -> [(mask, fit, exact)] | None: planes._extract."},
    {NULL, NULL, 0, NULL},
};
