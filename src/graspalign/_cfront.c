/* Optional C kernels of the front end (graspalign._cfront): single passes over the depth image for what
 * the numpy/OpenCV reference code does in several. Every kernel repeats the reference's IEEE operations
 * in the same order (no reassociation, no contraction: build with -ffp-contract=off), so the results are
 * bit-identical; the Python callers check dtypes, shapes and contiguity and fall back to numpy otherwise.
 * Plain CPython C API with the buffer protocol: no numpy headers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>
#include <math.h>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

static int check_len(Py_buffer *b, Py_ssize_t want, const char *name)
{
    if (b->len < want) {
        PyErr_Format(PyExc_ValueError, "%s: buffer of %zd bytes, need %zd", name, b->len, want);
        return -1;
    }
    return 0;
}

/* Largest value of the float32 window rows [ya, yb) x columns [xa, xb) of z (row length w), values >= 0
 * and NaN-free, so max is exact in any order (the only zero is +0.0); 0 for an all-zero window. */
static float window_max(const float *z, Py_ssize_t w, Py_ssize_t ya, Py_ssize_t yb, Py_ssize_t xa, Py_ssize_t xb)
{
    float m = 0.0f;
#if defined(__SSE2__)
    __m128 m4 = _mm_setzero_ps();
    for (Py_ssize_t yy = ya; yy < yb; yy++) {
        const float *p = z + yy * w;
        Py_ssize_t xx = xa;
        for (; xx + 4 <= xb; xx += 4)
            m4 = _mm_max_ps(m4, _mm_loadu_ps(p + xx));
        for (; xx < xb; xx++)
            m = p[xx] > m ? p[xx] : m;
    }
    float t[4];
    _mm_storeu_ps(t, m4);
    for (int j = 0; j < 4; j++)
        m = t[j] > m ? t[j] : m;
#else
    for (Py_ssize_t yy = ya; yy < yb; yy++) {
        const float *p = z + yy * w;
        for (Py_ssize_t xx = xa; xx < xb; xx++)
            m = p[xx] > m ? p[xx] : m;
    }
#endif
    return m;
}

/* clean(src, dst, h, w, r, max_holes) -> (valid, holes, filled):
 * dst[i] = src[i] if 0 < src[i] < 100 else +0.0 (float32 comparisons, false for NaN): prepare_depth's
 * three OpenCV passes. Then, when r > 0 and 0 < holes <= max_holes, every 0 pixel becomes the largest
 * cleaned value within its (2r + 1)^2 window clipped to the image (cv2.dilate with a box kernel and the
 * default border, which ignores outside pixels, then the valid pixels copied back: _fill_holes), and
 * filled = 1. src and dst may alias (h, w) float32 buffers. */
static PyObject *clean(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer sb, db;
    Py_ssize_t h, w, r, max_holes;
    if (!PyArg_ParseTuple(args, "y*w*nnnn", &sb, &db, &h, &w, &r, &max_holes))
        return NULL;
    Py_ssize_t n = h * w;
    if (h < 1 || w < 1 || r < 0 || max_holes < 0 || check_len(&sb, n * 4, "src") < 0 || check_len(&db, n * 4, "dst") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "clean: bad size");
        PyBuffer_Release(&sb);
        PyBuffer_Release(&db);
        return NULL;
    }
    if (r == 0)
        max_holes = 0;
    Py_ssize_t *idx = NULL;
    if (max_holes > 0) {
        idx = (Py_ssize_t *)PyMem_RawMalloc((size_t)max_holes * sizeof(Py_ssize_t));
        if (!idx) {
            PyBuffer_Release(&sb);
            PyBuffer_Release(&db);
            return PyErr_NoMemory();
        }
    }
    const float *s = (const float *)sb.buf;
    float *d = (float *)db.buf;
    Py_ssize_t holes = 0, i = 0;
    int filled = 0;
    Py_BEGIN_ALLOW_THREADS
#if defined(__SSE2__)
    const __m128 lo = _mm_setzero_ps(), hi = _mm_set1_ps(100.0f);
    for (; i + 8 <= n; i += 8) {
        __m128 v0 = _mm_loadu_ps(s + i), v1 = _mm_loadu_ps(s + i + 4);
        /* ordered comparisons: false for NaN */
        __m128 m0 = _mm_and_ps(_mm_cmpgt_ps(v0, lo), _mm_cmplt_ps(v0, hi));
        __m128 m1 = _mm_and_ps(_mm_cmpgt_ps(v1, lo), _mm_cmplt_ps(v1, hi));
        _mm_storeu_ps(d + i, _mm_and_ps(v0, m0)); /* v or all-zero bits (+0.0) */
        _mm_storeu_ps(d + i + 4, _mm_and_ps(v1, m1));
        int bits = _mm_movemask_ps(m0) | (_mm_movemask_ps(m1) << 4);
        if (bits != 0xFF) {
            for (int j = 0; j < 8; j++) {
                if (!((bits >> j) & 1)) {
                    if (holes < max_holes)
                        idx[holes] = i + j;
                    holes++;
                }
            }
        }
    }
#endif
    for (; i < n; i++) {
        float v = s[i];
        if (v > 0.0f && v < 100.0f) {
            d[i] = v;
        } else {
            d[i] = 0.0f;
            if (holes < max_holes)
                idx[holes] = i;
            holes++;
        }
    }
    if (holes > 0 && holes <= max_holes && holes < n) {
        /* Two phases, so that every window sees the unfilled values (as the dilation does). */
        float *val = (float *)PyMem_RawMalloc((size_t)holes * sizeof(float));
        if (val) {
            for (Py_ssize_t k = 0; k < holes; k++) {
                Py_ssize_t y = idx[k] / w, x = idx[k] - y * w;
                Py_ssize_t ya = y - r < 0 ? 0 : y - r, yb = y + r + 1 > h ? h : y + r + 1;
                Py_ssize_t xa = x - r < 0 ? 0 : x - r, xb = x + r + 1 > w ? w : x + r + 1;
                val[k] = window_max(d, w, ya, yb, xa, xb);
            }
            for (Py_ssize_t k = 0; k < holes; k++)
                d[idx[k]] = val[k];
            PyMem_RawFree(val);
            filled = 1;
        }
    }
    Py_END_ALLOW_THREADS
    PyMem_RawFree(idx);
    PyBuffer_Release(&sb);
    PyBuffer_Release(&db);
    return Py_BuildValue("nni", n - holes, holes, filled);
}

/* center(src, n, k, dst, c) : c = column means of the C-ordered float64 (n, k) src, each the running sum
 * down the column (np.cumsum(src, axis=0)[-1]) divided by n; dst = src - c. n >= 1, k <= 16. */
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

/* support_points(z, allowed, h, w, s, gx, gy, out) -> count: the points (gx[j] zz, gy[i] zz, zz),
 * zz = double(z[i s, j s]), of the stride-s pixels with z > 0 and allowed, in raster order, into the
 * float64 (count, 3) out (room for every subsampled pixel). z float32 (h, w), allowed uint8 (h, w). */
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
        if (check_len(&zb, h * w * 4, "z") < 0 || check_len(&ab, h * w, "allowed") < 0
            || check_len(&gxb, ws * 8, "gx") < 0 || check_len(&gyb, hs * 8, "gy") < 0
            || check_len(&ob, hs * ws * 24, "out") < 0)
            goto done;
        const float *z = (const float *)zb.buf;
        const unsigned char *al = (const unsigned char *)ab.buf;
        const double *gx = (const double *)gxb.buf, *gy = (const double *)gyb.buf;
        double *o = (double *)ob.buf;
        Py_ssize_t cnt = 0;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < hs; i++) {
            const float *zr = z + i * s * w;
            const unsigned char *ar = al + i * s * w;
            for (Py_ssize_t j = 0; j < ws; j++) {
                float v = zr[j * s];
                if (v > 0.0f && ar[j * s]) {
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

/* count_inliers(dist, m, k, off, thr, counts): counts[j] = #{i : |dist[i, j] + off[j]| < thr} of the
 * C-ordered float64 (m, k) dist, into int32 counts (k,). */
static PyObject *count_inliers(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer db, ob, cb;
    Py_ssize_t m, k;
    double thr;
    if (!PyArg_ParseTuple(args, "y*nny*dw*", &db, &m, &k, &ob, &thr, &cb))
        return NULL;
    PyObject *ret = NULL;
    if (m < 0 || k < 0) {
        PyErr_SetString(PyExc_ValueError, "count_inliers: bad size");
        goto done;
    }
    if (check_len(&db, m * k * 8, "dist") < 0 || check_len(&ob, k * 8, "off") < 0 || check_len(&cb, k * 4, "counts") < 0)
        goto done;
    {
        const double *d = (const double *)db.buf, *off = (const double *)ob.buf;
        int32_t *c = (int32_t *)cb.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t j = 0; j < k; j++)
            c[j] = 0;
        for (Py_ssize_t i = 0; i < m; i++) {
            const double *row = d + i * k;
            for (Py_ssize_t j = 0; j < k; j++)
                c[j] += fabs(row[j] + off[j]) < thr;
        }
        Py_END_ALLOW_THREADS
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    PyBuffer_Release(&db);
    PyBuffer_Release(&ob);
    PyBuffer_Release(&cb);
    return ret;
}

/* height_above(z, allowed, w, x0, y0, hs, ws, s, ax, ay, off, min_h, heights, above): for the (hs, ws)
 * pixels (y0 + i s, x0 + j s) of the float32 image z (row length w) and its uint8 allowed mask:
 * heights = ((ax[j] + ay[i]) * z + off) in float32 (NaN where z <= 0), above = heights > min_h and
 * allowed (0/1 uint8). */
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
        if (check_len(&zb, last * 4, "z") < 0 || check_len(&ab, last, "allowed") < 0 || check_len(&axb, ws * 4, "ax") < 0
            || check_len(&ayb, hs * 4, "ay") < 0 || check_len(&hb, hs * ws * 4, "heights") < 0
            || check_len(&ub, hs * ws, "above") < 0)
            goto done;
        const float *z = (const float *)zb.buf, *ax = (const float *)axb.buf, *ay = (const float *)ayb.buf;
        const unsigned char *al = (const unsigned char *)ab.buf;
        float *ho = (float *)hb.buf;
        unsigned char *uo = (unsigned char *)ub.buf;
        uint32_t nan_bits = 0x7fc00000u; /* float32(np.nan) */
        float qnan;
        memcpy(&qnan, &nan_bits, sizeof qnan);
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < hs; i++) {
            Py_ssize_t base = (y0 + i * s) * w + x0;
            const float *zr = z + base;
            const unsigned char *ar = al + base;
            float ayi = ay[i];
            float *hr = ho + i * ws;
            unsigned char *ur = uo + i * ws;
            for (Py_ssize_t j = 0; j < ws; j++) {
                float v = zr[j * s];
                if (v > 0.0f) {
                    float a = ax[j] + ayi;
                    a = a * v;
                    a = a + off;
                    hr[j] = a;
                    ur[j] = (a > mh) & (ar[j * s] != 0);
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

/* window_usable(z, valid, h, w, za, lim, usable) -> count: usable = valid and |z - za| < lim (float64,
 * as planes._window; lim = inf keeps every valid pixel), uint8 0/1 of the (h, w) window. */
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
 * the step lattice through (ai, aj) (uint8), and the number of usable pixels before (ai, aj). */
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

static PyMethodDef methods[] = {
    {"clean", clean, METH_VARARGS, "clean(src, dst, h, w, r, max_holes) -> (valid, holes, filled)."},
    {"center", center, METH_VARARGS, "center(src, n, k, dst, c): column means and centred copy."},
    {"support_points", support_points, METH_VARARGS, "support_points(...) -> count: subsampled points."},
    {"count_inliers", count_inliers, METH_VARARGS, "count_inliers(dist, m, k, off, thr, counts)."},
    {"height_above", height_above, METH_VARARGS, "height_above(...): heights and above-support mask."},
    {"window_usable", window_usable, METH_VARARGS, "window_usable(...) -> count: planes._window's usable mask."},
    {"window_moments", window_moments, METH_VARARGS, "window_moments(...) -> a_pos: planes._window's moments."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef moddef = {.m_base = PyModuleDef_HEAD_INIT, .m_name = "_cfront",
                                    .m_doc = "Optional C kernels of the front end.", .m_size = -1, .m_methods = methods};

PyMODINIT_FUNC PyInit__cfront(void) { return PyModule_Create(&moddef); }
