/* Kernels of graspalign.target: support-plane points and fit, the robust medians and percentiles of the
 * target selection, the heights above the support plane.
 * Each kernel's comment names its numpy reference. */
#include "kernels.h"

/* support_points(z, allowed, h, w, s, gx, gy, out) -> count: the points (gx[j] zz, gy[i] zz, zz),
 * zz = double(z[i s, j s]), of the stride-s pixels with z > 0 and allowed, in raster order, into the
 * float64 (count, 3) out (room for every subsampled pixel). z float32 (h, w), allowed uint8 (h, w) or
 * empty (every pixel allowed).
 * Reference: target._support_points_numpy; the wrapper target._support_points_c. */
static PyObject *support_points(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, ab, gxb, gyb, ob;
    Py_ssize_t h, w, s;
    if (!PyArg_ParseTuple(args, "y*y*nnny*y*w*", &zb, &ab, &h, &w, &s, &gxb, &gyb, &ob))
        return NULL;
    PyObject *ret = NULL;
    if (h < 1 || w < 1 || s < 1) {
        PyErr_SetString(PyExc_ValueError, "support_points: bad size");
        goto done;
    }
    {
        Py_ssize_t hs = (h + s - 1) / s, ws = (w + s - 1) / s;
        if (check_len(&zb, h * w * 4, "z") < 0 || (ab.len != 0 && check_len(&ab, h * w, "allowed") < 0)
            || check_len(&gxb, ws * 8, "gx") < 0 || check_len(&gyb, hs * 8, "gy") < 0
            || check_len(&ob, hs * ws * 24, "out") < 0)
            goto done;
        const float *z = (const float *)zb.buf;
        const unsigned char *al = ab.len != 0 ? (const unsigned char *)ab.buf : NULL;  /* NULL: all allowed */
        const double *gx = (const double *)gxb.buf, *gy = (const double *)gyb.buf;
        double *o = (double *)ob.buf;
        Py_ssize_t cnt = 0;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < hs; i++) {
            const float *zr = z + i * s * w;
            const unsigned char *ar = al ? al + i * s * w : NULL;
            for (Py_ssize_t j = 0; j < ws; j++) {
                float v = zr[j * s];
                if (v > 0.0f && (!ar || ar[j * s])) {
                    double zz = (double)v;
                    o[3 * cnt] = gx[j] * zz;
                    o[3 * cnt + 1] = gy[i] * zz;
                    o[3 * cnt + 2] = zz;
                    cnt++;
                }
            }
        }
        Py_END_ALLOW_THREADS
        ret = PyLong_FromSsize_t(cnt);
    }
done:
    PyBuffer_Release(&zb);
    PyBuffer_Release(&ab);
    PyBuffer_Release(&gxb);
    PyBuffer_Release(&gyb);
    PyBuffer_Release(&ob);
    return ret;
}

/* height_above(z, allowed, w, x0, y0, hs, ws, s, ax, ay, off, min_h, heights, above): for the (hs, ws)
 * pixels (y0 + i s, x0 + j s) of the float32 image z (row length w) and its uint8 allowed mask:
 * heights = ((ax[j] + ay[i]) * z + off) in float32 (NaN where z <= 0), above = heights > min_h and
 * allowed (0/1 uint8); an empty allowed buffer allows every pixel.
 * Reference: target._height_above_numpy; the wrapper target._height_above_c. */
static PyObject *height_above(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, ab, axb, ayb, hb, ub;
    Py_ssize_t w, x0, y0, hs, ws, s;
    float off, mh;
    if (!PyArg_ParseTuple(args, "y*y*nnnnnny*y*ffw*w*", &zb, &ab, &w, &x0, &y0, &hs, &ws, &s, &axb, &ayb, &off,
                          &mh, &hb, &ub))
        return NULL;
    PyObject *ret = NULL;
    if (hs < 0 || ws < 0 || s < 1 || x0 < 0 || y0 < 0 || w < 1 || (ws > 0 && x0 + (ws - 1) * s >= w)) {
        PyErr_SetString(PyExc_ValueError, "height_above: bad size");
        goto done;
    }
    if (hs > 0 && ws > 0) {
        Py_ssize_t last = (y0 + (hs - 1) * s) * w + x0 + (ws - 1) * s + 1;
        if (check_len(&zb, last * 4, "z") < 0 || (ab.len != 0 && check_len(&ab, last, "allowed") < 0) || check_len(&axb, ws * 4, "ax") < 0
            || check_len(&ayb, hs * 4, "ay") < 0 || check_len(&hb, hs * ws * 4, "heights") < 0
            || check_len(&ub, hs * ws, "above") < 0)
            goto done;
        const float *z = (const float *)zb.buf, *ax = (const float *)axb.buf, *ay = (const float *)ayb.buf;
        const unsigned char *al = ab.len != 0 ? (const unsigned char *)ab.buf : NULL;  /* NULL: all allowed */
        float *ho = (float *)hb.buf;
        unsigned char *uo = (unsigned char *)ub.buf;
        uint32_t nan_bits = 0x7fc00000u; /* float32(np.nan) */
        float qnan;
        memcpy(&qnan, &nan_bits, sizeof qnan);
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < hs; i++) {
            Py_ssize_t base = (y0 + i * s) * w + x0;
            const float *zr = z + base;
            const unsigned char *ar = al ? al + base : NULL;
            float ayi = ay[i];
            float *hr = ho + i * ws;
            unsigned char *ur = uo + i * ws;
            Py_ssize_t j = 0;
#if defined(__SSE2__)
            if (s <= 2) {
                /* Four outputs at a time (for stride 2 the even lanes of eight loaded values): the same float32
                 * operations per pixel, NaN and 0 selected by masks. */
                const __m128 vay = _mm_set1_ps(ayi), voff = _mm_set1_ps(off), vmh = _mm_set1_ps(mh);
                const __m128 vnan = _mm_set1_ps(qnan), zero = _mm_setzero_ps();
                for (; j + 4 <= ws && (s == 1 || x0 + (j + 3) * 2 + 1 < w); j += 4) {
                    __m128 v;
                    if (s == 1)
                        v = _mm_loadu_ps(zr + j);
                    else
                        v = _mm_shuffle_ps(_mm_loadu_ps(zr + 2 * j), _mm_loadu_ps(zr + 2 * j + 4), _MM_SHUFFLE(2, 0, 2, 0));
                    __m128 ok = _mm_cmpgt_ps(v, zero);
                    __m128 a = _mm_add_ps(_mm_loadu_ps(ax + j), vay);
                    a = _mm_mul_ps(a, v);
                    a = _mm_add_ps(a, voff);
                    _mm_storeu_ps(hr + j, _mm_or_ps(_mm_and_ps(ok, a), _mm_andnot_ps(ok, vnan)));
                    int up = _mm_movemask_ps(_mm_and_ps(ok, _mm_cmpgt_ps(a, vmh)));
                    for (int t = 0; t < 4; t++)
                        ur[j + t] = (unsigned char)(((up >> t) & 1) & (!ar || ar[(j + t) * s] != 0));
                }
            }
#endif
            for (; j < ws; j++) {
                float v = zr[j * s];
                if (v > 0.0f) {
                    float a = ax[j] + ayi;
                    a = a * v;
                    a = a + off;
                    hr[j] = a;
                    ur[j] = (a > mh) & (!ar || ar[j * s] != 0);
                } else {
                    hr[j] = qnan;
                    ur[j] = 0;
                }
            }
        }
        Py_END_ALLOW_THREADS
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    PyBuffer_Release(&zb);
    PyBuffer_Release(&ab);
    PyBuffer_Release(&axb);
    PyBuffer_Release(&ayb);
    PyBuffer_Release(&hb);
    PyBuffer_Release(&ub);
    return ret;
}

/* |((p0 nx + p1 ny) + p2 nz) + off|: target._plane_distance's order. */
static double plane_dist(const double *p, double nx, double ny, double nz, double off)
{
    double d = p[0] * nx + p[1] * ny;
    d = d + p[2] * nz;
    return fabs(d + off);
}

/* support_fit(pts, n, idx, nh, probe, nprobe, thr) -> (found, nx, ny, nz, off, inliers) | None:
 * target.fit_support_plane after its random draws: the nh hypotheses through the C-ordered float64 (n, 3)
 * points idx[3 h .. 3 h + 2] (int64), scored on the nprobe points probe[] (int64 indices), the best one
 * (first maximum of the inlier count) refined by least squares twice at most. found = 0 when no hypothesis
 * has a normal (the Python returns None); None when a fit needs LAPACK or has no inlier (the Python runs).
 * Reference: target._support_fit_numpy; the wrapper target._support_fit_c. */
static PyObject *support_fit(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer pb, ib, qb;
    Py_ssize_t n, nh, nq;
    double thr;
    if (!PyArg_ParseTuple(args, "y*ny*ny*nd", &pb, &n, &ib, &nh, &qb, &nq, &thr))
        return NULL;
    PyObject *ret = NULL;
    double *hyp = NULL;
    unsigned char *inl = NULL, *nw = NULL;
    if (n < 1 || nh < 1 || nq < 1 || check_len(&pb, n * 24, "pts") < 0 || check_len(&ib, nh * 24, "idx") < 0
        || check_len(&qb, nq * 8, "probe") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "support_fit: bad size");
        goto done;
    }
    hyp = (double *)PyMem_RawMalloc((size_t)(nh * 4 + nq * 3) * sizeof(double));
    inl = (unsigned char *)PyMem_RawMalloc((size_t)n);
    nw = (unsigned char *)PyMem_RawMalloc((size_t)n);
    if (!hyp || !inl || !nw) {
        PyErr_NoMemory();
        goto done;
    }
    {
        const double *p = (const double *)pb.buf;
        const int64_t *idx = (const int64_t *)ib.buf, *q = (const int64_t *)qb.buf;
        for (Py_ssize_t t = 0; t < 3 * nh; t++)
            if (idx[t] < 0 || idx[t] >= n) {
                PyErr_SetString(PyExc_ValueError, "support_fit: index out of range");
                goto done;
            }
        for (Py_ssize_t t = 0; t < nq; t++)
            if (q[t] < 0 || q[t] >= n) {
                PyErr_SetString(PyExc_ValueError, "support_fit: index out of range");
                goto done;
            }
        int status = 1; /* 1 plane, 0 no hypothesis, -1 Python fallback */
        double nv[3] = {0.0, 0.0, 0.0}, off = 0.0;
        Py_ssize_t count = 0;
        Py_BEGIN_ALLOW_THREADS
        Py_ssize_t ng = 0;
        for (Py_ssize_t h = 0; h < nh; h++) {
            const double *a = p + 3 * idx[3 * h], *b = p + 3 * idx[3 * h + 1], *c = p + 3 * idx[3 * h + 2];
            double u0 = b[0] - a[0], u1 = b[1] - a[1], u2 = b[2] - a[2];
            double v0 = c[0] - a[0], v1 = c[1] - a[1], v2 = c[2] - a[2];
            double x = u1 * v2 - u2 * v1, y = u2 * v0 - u0 * v2, z = u0 * v1 - u1 * v0;
            double nn = x * x + y * y;
            nn = sqrt(nn + z * z);
            if (nn > 1e-9) {
                double nx = x / nn, ny = y / nn, nz = z / nn;
                double o = nx * a[0] + ny * a[1];
                o = -(o + nz * a[2]);
                hyp[4 * ng] = nx;
                hyp[4 * ng + 1] = ny;
                hyp[4 * ng + 2] = nz;
                hyp[4 * ng + 3] = o;
                ng++;
            }
        }
        if (ng == 0) {
            status = 0;
        } else {
            /* The probe points gathered once into columns: the scoring loop then reads them in order (and
             * the compiler vectorises it; each distance is still the same operations in the same order). */
            double *qx = hyp + 4 * nh, *qy = qx + nq, *qz = qy + nq;
            for (Py_ssize_t t = 0; t < nq; t++) {
                qx[t] = p[3 * q[t]];
                qy[t] = p[3 * q[t] + 1];
                qz[t] = p[3 * q[t] + 2];
            }
            Py_ssize_t best = 0, best_c = -1;
            for (Py_ssize_t h = 0; h < ng; h++) {
                const double *hh = hyp + 4 * h;
                const double nx = hh[0], ny = hh[1], nz = hh[2], o = hh[3];
                Py_ssize_t cnt = 0, t = 0;
#if defined(__SSE2__)
                {
                    const __m128d vx = _mm_set1_pd(nx), vy = _mm_set1_pd(ny), vz = _mm_set1_pd(nz);
                    const __m128d vo = _mm_set1_pd(o), vt = _mm_set1_pd(thr), sign = _mm_set1_pd(-0.0);
                    __m128i acc = _mm_setzero_si128();  /* minus the count per lane: a true compare is -1 */
                    for (; t + 2 <= nq; t += 2) {
                        __m128d d = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(qx + t), vx), _mm_mul_pd(_mm_loadu_pd(qy + t), vy));
                        d = _mm_add_pd(d, _mm_mul_pd(_mm_loadu_pd(qz + t), vz));
                        d = _mm_andnot_pd(sign, _mm_add_pd(d, vo)); /* fabs */
                        acc = _mm_add_epi64(acc, _mm_castpd_si128(_mm_cmplt_pd(d, vt)));
                    }
                    int64_t lanes[2];
                    _mm_storeu_si128((__m128i *)lanes, acc);
                    cnt -= (Py_ssize_t)(lanes[0] + lanes[1]);
                }
#endif
                for (; t < nq; t++) {
                    double d = qx[t] * nx + qy[t] * ny;
                    d = d + qz[t] * nz;
                    cnt += fabs(d + o) < thr;
                }
                if (cnt > best_c) {
                    best_c = cnt;
                    best = h;
                }
            }
            const double *hb = hyp + 4 * best;
            Py_ssize_t k = 0;
            for (Py_ssize_t i = 0; i < n; i++) {
                inl[i] = plane_dist(p + 3 * i, hb[0], hb[1], hb[2], hb[3]) < thr;
                k += inl[i];
            }
            for (int it = 0; it < 2; it++) {
                double cc[3];
                if (k == 0 || !lsq_plane_sel(p, inl, n, nv, cc)) {
                    status = -1;
                    break;
                }
                if (nv[2] > 0.0) {
                    nv[0] = -nv[0];
                    nv[1] = -nv[1];
                    nv[2] = -nv[2];
                }
                off = nv[0] * cc[0] + nv[1] * cc[1];
                off = -(off + nv[2] * cc[2]);
                Py_ssize_t k2 = 0;
                int same = 1;
                for (Py_ssize_t i = 0; i < n; i++) {
                    nw[i] = plane_dist(p + 3 * i, nv[0], nv[1], nv[2], off) < thr;
                    k2 += nw[i];
                    same &= nw[i] == inl[i];
                }
                unsigned char *tmp = inl;
                inl = nw;
                nw = tmp;
                k = k2;
                if (same)
                    break;
            }
            count = k;
        }
        Py_END_ALLOW_THREADS
        if (status < 0) {
            ret = Py_None;
            Py_INCREF(ret);
        } else {
            ret = Py_BuildValue("(iddddn)", status, nv[0], nv[1], nv[2], off, count);
        }
    }
done:
    PyMem_RawFree(hyp);
    PyMem_RawFree(inl);
    PyMem_RawFree(nw);
    PyBuffer_Release(&pb);
    PyBuffer_Release(&ib);
    PyBuffer_Release(&qb);
    return ret;
}

/* The k-th smallest of v[0..n) (0 <= k < n), partially reordering v: Hoare quickselect with a
 * median-of-three pivot. NaN-free input. */
static double select_kth(double *v, Py_ssize_t n, Py_ssize_t k)
{
    Py_ssize_t lo = 0, hi = n - 1;
    while (hi > lo) {
        Py_ssize_t mid = lo + (hi - lo) / 2;
        double a = v[lo], b = v[mid], c = v[hi];
        double piv = a < b ? (b < c ? b : (a < c ? c : a)) : (a < c ? a : (b < c ? c : b));
        Py_ssize_t i = lo, j = hi;
        while (i <= j) {
            while (v[i] < piv)
                i++;
            while (v[j] > piv)
                j--;
            if (i <= j) {
                double t = v[i];
                v[i] = v[j];
                v[j] = t;
                i++;
                j--;
            }
        }
        if (k <= j)
            hi = j;
        else if (k >= i)
            lo = i;
        else
            return v[k];
    }
    return v[k];
}

/* The median of v[0..n) (n >= 1) as target._median computes it in the given precision: the middle order
 * statistic, or the mean of the two middle ones (their sum and the halving rounded to float32 when f32). */
static double median_of(double *v, Py_ssize_t n, int f32)
{
    Py_ssize_t h = n / 2;
    double hi = select_kth(v, n, h);
    if (n % 2)
        return hi;
    double lo = v[0];  /* the largest of the h values left of position h */
    for (Py_ssize_t i = 1; i < h; i++)
        lo = v[i] > lo ? v[i] : lo;
    if (f32) {
        float sum = (float)lo + (float)hi;
        return (double)(sum / 2.0f);
    }
    return (lo + hi) / 2.0;
}

/* valid_median(z, h, w, s) -> float | None: target._median of the positive values of the float32 (h, w)
 * z[::s, ::s] (float32 arithmetic), None when there is none.
 * Reference: target._typical_depth_numpy; the wrapper target._typical_depth_c. */
static PyObject *valid_median(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb;
    Py_ssize_t h, w, s;
    if (!PyArg_ParseTuple(args, "y*nnn", &zb, &h, &w, &s))
        return NULL;
    if (h < 1 || w < 1 || s < 1 || check_len(&zb, h * w * 4, "z") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "valid_median: bad size");
        PyBuffer_Release(&zb);
        return NULL;
    }
    const float *z = (const float *)zb.buf;
    Py_ssize_t hs = (h + s - 1) / s, ws = (w + s - 1) / s, n = 0;
    double *v = (double *)PyMem_RawMalloc((size_t)(hs * ws) * sizeof(double));
    if (!v) {
        PyBuffer_Release(&zb);
        return PyErr_NoMemory();
    }
    double m = 0.0;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < h; i += s)
        for (Py_ssize_t j = 0; j < w; j += s) {
            float x = z[i * w + j];
            if (x > 0.0f)
                v[n++] = (double)x;
        }
    if (n > 0)
        m = median_of(v, n, 1);
    Py_END_ALLOW_THREADS
    PyMem_RawFree(v);
    PyBuffer_Release(&zb);
    if (n == 0)
        Py_RETURN_NONE;
    return PyFloat_FromDouble(m);
}

/* strided_median(x, n, start, step) -> float: target._median of the float64 x[start::step] (n values,
 * NaN-free, n >= 1).
 * Reference: target._points_median_z_numpy; the wrapper target._points_median_z_c. */
static PyObject *strided_median(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer xb;
    Py_ssize_t n, start, step;
    if (!PyArg_ParseTuple(args, "y*nnn", &xb, &n, &start, &step))
        return NULL;
    if (n < 1 || start < 0 || step < 1 || check_len(&xb, (start + (n - 1) * step + 1) * 8, "x") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "strided_median: bad size");
        PyBuffer_Release(&xb);
        return NULL;
    }
    const double *x = (const double *)xb.buf;
    double *v = (double *)PyMem_RawMalloc((size_t)n * sizeof(double));
    if (!v) {
        PyBuffer_Release(&xb);
        return PyErr_NoMemory();
    }
    double m;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++)
        v[i] = x[start + i * step];
    m = median_of(v, n, 0);
    Py_END_ALLOW_THREADS
    PyMem_RawFree(v);
    PyBuffer_Release(&xb);
    return PyFloat_FromDouble(m);
}

/* label_percentile(hs, labels, w, x, y, bw, bh, lab, q[, lw, lx, ly]) -> (count, value): target._percentile(q)
 * of the finite float32 heights hs[i, j] with labels[i - ly, j - lx] == lab in the box [y, y + bh) x
 * [x, x + bw) of the (., w) hs (labels int32, rows of lw, its origin at column lx, row ly of hs; default
 * w, 0, 0), and how many there are; value is NaN when there is none. The same order statistics and float32
 * lerp as the Python.
 * Reference: target._label_top_numpy; the wrapper target._label_top_c. */
static PyObject *label_percentile(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer hb, lb;
    Py_ssize_t w, x, y, bw, bh, lw = -1, lx = 0, ly = 0;
    int lab;
    double q;
    if (!PyArg_ParseTuple(args, "y*y*nnnnnid|nnn", &hb, &lb, &w, &x, &y, &bw, &bh, &lab, &q, &lw, &lx, &ly))
        return NULL;
    lw = lw < 0 ? w : lw;
    PyObject *ret = NULL;
    double *v = NULL;
    if (w < 1 || x < 0 || y < 0 || bw < 0 || bh < 0 || x + bw > w || lw < 1 || x < lx || y < ly || x + bw - lx > lw) {
        PyErr_SetString(PyExc_ValueError, "label_percentile: bad box");
        goto done;
    }
    if (check_len(&hb, (y + bh) * w * 4, "hs") < 0 || check_len(&lb, (y + bh - ly) * lw * 4, "labels") < 0)
        goto done;
    v = (double *)PyMem_RawMalloc((size_t)(bw * bh > 0 ? bw * bh : 1) * sizeof(double));
    if (!v) {
        PyErr_NoMemory();
        goto done;
    }
    {
        const float *hs = (const float *)hb.buf;
        const int32_t *lb_ = (const int32_t *)lb.buf;
        Py_ssize_t n = 0;
        double res = NAN;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = y; i < y + bh; i++)
            for (Py_ssize_t j = x; j < x + bw; j++) {
                float hv = hs[i * w + j];
                if (lb_[(i - ly) * lw + (j - lx)] == lab && isfinite(hv))
                    v[n++] = (double)hv;
            }
        if (n > 0) {
            double virt = (double)(n - 1) * (q / 100.0);
            if (virt >= (double)(n - 1)) {
                double m = v[0];
                for (Py_ssize_t t = 1; t < n; t++)
                    m = v[t] > m ? v[t] : m;
                res = m;
            } else {
                Py_ssize_t lo = (Py_ssize_t)floor(virt);
                double t = virt - (double)lo;
                float a = (float)select_kth(v, n, lo);
                double bmin = v[lo + 1];
                for (Py_ssize_t u = lo + 2; u < n; u++)
                    bmin = v[u] < bmin ? v[u] : bmin;
                float b = (float)bmin, d = b - a;
                res = t >= 0.5 ? (double)(b - d * (float)(1.0 - t)) : (double)(a + d * (float)t);
            }
        }
        Py_END_ALLOW_THREADS
        ret = Py_BuildValue("(nd)", n, res);
    }
done:
    PyMem_RawFree(v);
    PyBuffer_Release(&hb);
    PyBuffer_Release(&lb);
    return ret;
}

PyMethodDef graspalign_target_methods[] = {
    {"support_points", support_points, METH_VARARGS, "support_points(...) -> count: subsampled points."},
    {"height_above", height_above, METH_VARARGS, "height_above(...): heights and above-support mask."},
    {"support_fit", support_fit, METH_VARARGS, "support_fit(...) -> (found, normal, offset, inliers) | None."},
    {"valid_median", valid_median, METH_VARARGS, "valid_median(z, h, w, s) -> float | None: target's zref."},
    {"strided_median", strided_median, METH_VARARGS, "strided_median(x, n, start, step) -> float: _median."},
    {"label_percentile", label_percentile, METH_VARARGS, "label_percentile(...) -> (count, value): a label's top."},
    {NULL, NULL, 0, NULL},
};
