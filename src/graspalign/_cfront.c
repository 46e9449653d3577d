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
        unsigned bad = ~(unsigned)(_mm_movemask_ps(m0) | (_mm_movemask_ps(m1) << 4)) & 0xFFu;
        while (bad) {  /* the invalid lanes, lowest first */
#if defined(__GNUC__)
            int j = __builtin_ctz(bad);
#else
            int j = 0;
            while (!((bad >> j) & 1u))
                j++;
#endif
            bad &= bad - 1u;
            if (holes < max_holes)
                idx[holes] = i + j;
            holes++;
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
#if defined(__SSE2__)
                if (r == 2 && xb - xa == 5 && yb - ya == 5) {
                    /* The default radius away from the border: four columns by vector, the fifth by scalar
                     * (the values are >= 0 and NaN-free, so the max is exact in any order). */
                    const float *p = d + ya * w + xa;
                    __m128 m4 = _mm_loadu_ps(p);
                    float m = p[4];
                    for (int t = 1; t < 5; t++) {
                        const float *q = p + t * w;
                        m4 = _mm_max_ps(m4, _mm_loadu_ps(q));
                        m = q[4] > m ? q[4] : m;
                    }
                    m4 = _mm_max_ps(m4, _mm_shuffle_ps(m4, m4, _MM_SHUFFLE(1, 0, 3, 2)));
                    m4 = _mm_max_ps(m4, _mm_shuffle_ps(m4, m4, _MM_SHUFFLE(2, 3, 0, 1)));
                    float v4 = _mm_cvtss_f32(m4);
                    val[k] = v4 > m ? v4 : m;
                    continue;
                }
#endif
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
 * float64 (count, 3) out (room for every subsampled pixel). z float32 (h, w), allowed uint8 (h, w) or
 * empty (every pixel allowed). */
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
 * allowed (0/1 uint8); an empty allowed buffer allows every pixel. */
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

/* triangle_planes(z, valid, h, w, xs, ys, ax, ay, az, inv, off_i, off_j, m, n_fan, a_pos, k, rows, cols,
 * hyp): planes._triangle_planes of the m triangles whose vertex r has slice row off_i[r, t] + rows[c]
 * and column off_j[r, t] + cols[c] (int64 (3, m) and (N,)), c = a_pos for t < n_fan, else k[t - n_fan]
 * (int64): the (4, m) float64 hyp columns [unit normal, offset] in window units, all NaN for a
 * degenerate triangle. z float64 and valid uint8 are the (h, w) slice, xs (w,) and ys (h,) its rays. */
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

/* Unit vector orthogonal to the rows of the symmetric [[c00, a01, a02], [a01, c11, a12], [a02, a12, c22]]:
 * planes._rows_null_vector (their longest cross product); 0 if all vanish. */
static int rows_null_vector(double c00, double a01, double a02, double c11, double a12, double c22, double out[3])
{
    double cand[3][3] = {
        {a01 * a12 - a02 * c11, a02 * a01 - c00 * a12, c00 * c11 - a01 * a01},
        {a01 * c22 - a02 * a12, a02 * a02 - c00 * c22, c00 * a12 - a01 * a02},
        {c11 * c22 - a12 * a12, a12 * a02 - a01 * c22, a01 * a12 - c11 * a02},
    };
    double bx = 0.0, by = 0.0, bz = 0.0, bn = 0.0;
    for (int i = 0; i < 3; i++) {
        double x = cand[i][0], y = cand[i][1], zz = cand[i][2];
        double nn = x * x + y * y;
        nn = nn + zz * zz;
        if (nn > bn) {
            bx = x;
            by = y;
            bz = zz;
            bn = nn;
        }
    }
    if (!(bn > 0.0 && isfinite(bn)))
        return 0;
    double norm = sqrt(bn);
    out[0] = bx / norm;
    out[1] = by / norm;
    out[2] = bz / norm;
    return 1;
}

/* planes._smallest_eigvec without its LAPACK fallback: 1 and the unit eigenvector in out, or 0 when the
 * fallback is needed. The same double operations in the same order as the Python (Python's math
 * functions are the C library's). */
static const double PI = 3.141592653589793;  /* math.pi (M_PI is not C99) */

static int smallest_eigvec(double a00, double a01, double a02, double a11, double a12, double a22, double out[3])
{
    double q = a00 + a11;
    q = (q + a22) / 3.0;
    double b00 = a00 - q, b11 = a11 - q, b22 = a22 - q;
    double p2 = b00 * b00 + b11 * b11;
    p2 = p2 + b22 * b22;
    double off2 = a01 * a01 + a02 * a02;
    off2 = off2 + a12 * a12;
    p2 = (p2 + 2.0 * off2) / 6.0;
    if (!(p2 > 0.0 && isfinite(p2)))
        return 0;
    double pp = sqrt(p2);
    double det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02);
    det = det + a02 * (a01 * a12 - b11 * a02);
    double den = 2.0 * p2 * pp;
    if (den == 0.0)  /* underflow: Python raises ZeroDivisionError, so let it */
        return 0;
    double r = det / den;
    r = r < 1.0 ? r : 1.0;  /* Python's min(1.0, r) and max(-1.0, .): NaN becomes 1.0 */
    r = r > -1.0 ? r : -1.0;
    double phi = acos(r) / 3.0;
    double hi = q + 2.0 * pp * cos(phi);
    double lo = q + 2.0 * pp * cos(phi + 2.0 * PI / 3.0);
    double mid = 3.0 * q - hi;
    mid = mid - lo;
    if (mid - lo >= hi - mid)
        return rows_null_vector(a00 - lo, a01, a02, a11 - lo, a12, a22 - lo, out);
    double wv[3];
    if (!rows_null_vector(a00 - hi, a01, a02, a11 - hi, a12, a22 - hi, wv))
        return 0;
    double wx = wv[0], wy = wv[1], wz = wv[2], ux, uy, uz;
    if (fabs(wx) > fabs(wy)) {
        double inv = 1.0 / sqrt(wx * wx + wz * wz);
        ux = -wz * inv;
        uy = 0.0;
        uz = wx * inv;
    } else {
        double inv = 1.0 / sqrt(wy * wy + wz * wz);
        ux = 0.0;
        uy = wz * inv;
        uz = -wy * inv;
    }
    double tx = wy * uz - wz * uy, ty = wz * ux - wx * uz, tz = wx * uy - wy * ux;
    double aux = a00 * ux + a01 * uy, auy = a01 * ux + a11 * uy, auz = a02 * ux + a12 * uy;
    aux = aux + a02 * uz;
    auy = auy + a12 * uz;
    auz = auz + a22 * uz;
    double atx = a00 * tx + a01 * ty, aty = a01 * tx + a11 * ty, atz = a02 * tx + a12 * ty;
    atx = atx + a02 * tz;
    aty = aty + a12 * tz;
    atz = atz + a22 * tz;
    double buu = ux * aux + uy * auy, but = tx * aux + ty * auy, btt = tx * atx + ty * aty;
    buu = buu + uz * auz;
    but = but + tz * auz;
    btt = btt + tz * atz;
    double theta = 0.5 * atan2(2.0 * but, buu - btt);
    double c = -sin(theta), s = cos(theta);
    out[0] = c * ux + s * tx;
    out[1] = c * uy + s * ty;
    out[2] = c * uz + s * tz;
    return 1;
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
 * eigenvector needs LAPACK (then the Python code runs). */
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

/* Running sums in index order from the first term (np.cumsum(x)[-1], as the Python references sum): of a
 * point set's coordinates (v[0..2]) or of its centred scatter (v[0..5]: xx, xy, xz, yy, yz, zz). */
typedef struct {
    double v[6];
    Py_ssize_t n;
} Sums;

static void sum3_add(Sums *s, double x, double y, double z)
{
    if (s->n++ == 0) {
        s->v[0] = x;
        s->v[1] = y;
        s->v[2] = z;
    } else {
        s->v[0] = s->v[0] + x;
        s->v[1] = s->v[1] + y;
        s->v[2] = s->v[2] + z;
    }
}

static void scatter_add(Sums *s, double dx, double dy, double dz)
{
    if (s->n++ == 0) {
        s->v[0] = dx * dx;
        s->v[1] = dx * dy;
        s->v[2] = dx * dz;
        s->v[3] = dy * dy;
        s->v[4] = dy * dz;
        s->v[5] = dz * dz;
    } else {
        s->v[0] = s->v[0] + dx * dx;
        s->v[1] = s->v[1] + dx * dy;
        s->v[2] = s->v[2] + dx * dz;
        s->v[3] = s->v[3] + dy * dy;
        s->v[4] = s->v[4] + dy * dz;
        s->v[5] = s->v[5] + dz * dz;
    }
}

/* lsq_plane(points, n) -> (nx, ny, nz, cx, cy, cz) | None: _linalg.plane_lsq of the C-ordered float64
 * (n, 3) points (n >= 1): the centroid as center(), the centred scatter sums in row order, and the smallest
 * eigenvector in closed form; None when that needs LAPACK (then the Python code runs). */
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
    double cx, cy, cz, nv[3];
    int ok;
    Py_BEGIN_ALLOW_THREADS
    Sums c = {{0.0}, 0}, q = {{0.0}, 0};
    for (Py_ssize_t i = 0; i < n; i++)
        sum3_add(&c, p[3 * i], p[3 * i + 1], p[3 * i + 2]);
    cx = c.v[0] / (double)n;
    cy = c.v[1] / (double)n;
    cz = c.v[2] / (double)n;
    for (Py_ssize_t i = 0; i < n; i++)
        scatter_add(&q, p[3 * i] - cx, p[3 * i + 1] - cy, p[3 * i + 2] - cz);
    ok = smallest_eigvec(q.v[0], q.v[1], q.v[2], q.v[3], q.v[4], q.v[5], nv);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&pb);
    if (!ok)
        Py_RETURN_NONE;
    return Py_BuildValue("(dddddd)", nv[0], nv[1], nv[2], cx, cy, cz);
}

/* lsq_line(points, n) -> (cx, cy, dx, dy): contour._fit_line of the C-ordered float64 (n >= 2, 2) points:
 * the centroid as center(), the centred scatter sums in row order, and the major axis at
 * theta = atan2(2 sxy, sxx - syy) / 2. */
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

/* |((p0 nx + p1 ny) + p2 nz) + off|: target._plane_distance's order. */
static double plane_dist(const double *p, double nx, double ny, double nz, double off)
{
    double d = p[0] * nx + p[1] * ny;
    d = d + p[2] * nz;
    return fabs(d + off);
}

/* Least-squares plane of the points p[i] with sel[i] != 0 (k of them, k >= 1), as lsq_plane on those rows:
 * 1 and normal + centroid, or 0 when the eigenvector needs LAPACK. */
static int lsq_plane_sel(const double *p, const unsigned char *sel, Py_ssize_t n, Py_ssize_t k, double nv[3], double c[3])
{
    Sums t = {{0.0}, 0}, q = {{0.0}, 0};
    for (Py_ssize_t i = 0; i < n; i++)
        if (sel[i])
            sum3_add(&t, p[3 * i], p[3 * i + 1], p[3 * i + 2]);
    double cx = t.v[0] / (double)k, cy = t.v[1] / (double)k, cz = t.v[2] / (double)k;
    for (Py_ssize_t i = 0; i < n; i++)
        if (sel[i])
            scatter_add(&q, p[3 * i] - cx, p[3 * i + 1] - cy, p[3 * i + 2] - cz);
    c[0] = cx;
    c[1] = cy;
    c[2] = cz;
    return smallest_eigvec(q.v[0], q.v[1], q.v[2], q.v[3], q.v[4], q.v[5], nv);
}

/* support_fit(pts, n, idx, nh, probe, nprobe, thr) -> (found, nx, ny, nz, off, inliers) | None:
 * target.fit_support_plane after its random draws: the nh hypotheses through the C-ordered float64 (n, 3)
 * points idx[3 h .. 3 h + 2] (int64), scored on the nprobe points probe[] (int64 indices), the best one
 * (first maximum of the inlier count) refined by least squares twice at most. found = 0 when no hypothesis
 * has a normal (the Python returns None); None when a fit needs LAPACK or has no inlier (the Python runs). */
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
                if (k == 0 || !lsq_plane_sel(p, inl, n, k, nv, cc)) {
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
 * z[::s, ::s] (float32 arithmetic), None when there is none. */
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
 * NaN-free, n >= 1). */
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

/* surface_below(z, valid, h, w, ax, ay, nc, tol, out): surface.segment_surface's membership test
 * out = valid & (|(ax[j] + ay[i]) z - nc| < tol) in float32 operations, z float32 (h, w), valid and out
 * uint8 (h, w), ax float32 (w,), ay float32 (h,). */
static PyObject *surface_below(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, vb, axb, ayb, ob;
    Py_ssize_t h, w;
    float nc, tol;
    if (!PyArg_ParseTuple(args, "y*y*nny*y*ffw*", &zb, &vb, &h, &w, &axb, &ayb, &nc, &tol, &ob))
        return NULL;
    PyObject *ret = NULL;
    if (h < 1 || w < 1 || check_len(&zb, h * w * 4, "z") < 0 || check_len(&vb, h * w, "valid") < 0
        || check_len(&axb, w * 4, "ax") < 0 || check_len(&ayb, h * 4, "ay") < 0 || check_len(&ob, h * w, "out") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "surface_below: bad size");
        goto done;
    }
    {
        const float *z = (const float *)zb.buf, *ax = (const float *)axb.buf, *ay = (const float *)ayb.buf;
        const unsigned char *v = (const unsigned char *)vb.buf;
        unsigned char *o = (unsigned char *)ob.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < h; i++) {
            float ayi = ay[i];
            const float *zr = z + i * w;
            const unsigned char *vr = v + i * w;
            unsigned char *orow = o + i * w;
            for (Py_ssize_t j = 0; j < w; j++) {
                float a = ax[j] + ayi;
                a = a * zr[j];
                a = a - nc;
                orow[j] = (unsigned char)((vr[j] != 0) & (fabsf(a) < tol));
            }
        }
        Py_END_ALLOW_THREADS
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    PyBuffer_Release(&zb);
    PyBuffer_Release(&vb);
    PyBuffer_Release(&axb);
    PyBuffer_Release(&ayb);
    PyBuffer_Release(&ob);
    return ret;
}

/* grid_plane's fit: 1 and (nx, ny, nz, cx, cy, cz) in out, or 0 (no pixel set, or LAPACK needed). */
static int grid_fit(const float *z, const unsigned char *m, Py_ssize_t w, const double *gx, const double *gy,
                    Py_ssize_t i0, Py_ssize_t i1, Py_ssize_t j0, Py_ssize_t j1, double out[6])
{
    Sums t = {{0.0}, 0}, q = {{0.0}, 0};
    for (Py_ssize_t i = i0; i < i1; i++)
        for (Py_ssize_t j = j0; j < j1; j++)
            if (m[i * w + j]) {
                double zz = (double)z[i * w + j];
                sum3_add(&t, zz * gx[j], zz * gy[i], zz);
            }
    if (t.n == 0)
        return 0;
    double cx = t.v[0] / (double)t.n, cy = t.v[1] / (double)t.n, cz = t.v[2] / (double)t.n;
    for (Py_ssize_t i = i0; i < i1; i++)
        for (Py_ssize_t j = j0; j < j1; j++)
            if (m[i * w + j]) {
                double zz = (double)z[i * w + j];
                scatter_add(&q, zz * gx[j] - cx, zz * gy[i] - cy, zz - cz);
            }
    out[3] = cx;
    out[4] = cy;
    out[5] = cz;
    return smallest_eigvec(q.v[0], q.v[1], q.v[2], q.v[3], q.v[4], q.v[5], out);
}

/* grid_plane(z, mask, h, w, gx, gy[, i0, i1, j0, j1]) -> (nx, ny, nz, cx, cy, cz) | None: _linalg.plane_lsq of
 * the points (z gx[j], z gy[i], z) of the float32 (h, w) z (in float64) where the uint8 mask is set, in raster order (as
 * segment_surface gathers them); None when no pixel is set or the eigenvector needs LAPACK. Only rows
 * i0..i1 and columns j0..j1 (inclusive-exclusive, default all) are read: the same result when they hold
 * every set pixel. */
static PyObject *grid_plane(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, mb, gxb, gyb;
    Py_ssize_t h, w, i0 = 0, i1 = -1, j0 = 0, j1 = -1;
    if (!PyArg_ParseTuple(args, "y*y*nny*y*|nnnn", &zb, &mb, &h, &w, &gxb, &gyb, &i0, &i1, &j0, &j1))
        return NULL;
    i1 = i1 < 0 ? h : i1;
    j1 = j1 < 0 ? w : j1;
    if (h < 1 || w < 1 || i0 < 0 || i1 > h || i0 > i1 || j0 < 0 || j1 > w || j0 > j1
        || check_len(&zb, h * w * 4, "z") < 0 || check_len(&mb, h * w, "mask") < 0
        || check_len(&gxb, w * 8, "gx") < 0 || check_len(&gyb, h * 8, "gy") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "grid_plane: bad size");
        PyBuffer_Release(&zb);
        PyBuffer_Release(&mb);
        PyBuffer_Release(&gxb);
        PyBuffer_Release(&gyb);
        return NULL;
    }
    double out[6];
    int ok;
    Py_BEGIN_ALLOW_THREADS
    ok = grid_fit((const float *)zb.buf, (const unsigned char *)mb.buf, w, (const double *)gxb.buf,
                  (const double *)gyb.buf, i0, i1, j0, j1, out);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&zb);
    PyBuffer_Release(&mb);
    PyBuffer_Release(&gxb);
    PyBuffer_Release(&gyb);
    if (!ok)
        Py_RETURN_NONE;
    return Py_BuildValue("(dddddd)", out[0], out[1], out[2], out[3], out[4], out[5]);
}

/* label_percentile(hs, labels, w, x, y, bw, bh, lab, q[, lw, lx, ly]) -> (count, value): target._percentile(q)
 * of the finite float32 heights hs[i, j] with labels[i - ly, j - lx] == lab in the box [y, y + bh) x
 * [x, x + bw) of the (., w) hs (labels int32, rows of lw, its origin at column lx, row ly of hs; default
 * w, 0, 0), and how many there are; value is NaN when there is none. The same order statistics and float32
 * lerp as the Python. */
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
 * uint8 (n,) sel (at least one set) into the float64 (rows,) out. */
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
 * lattice flags (n,) uint8 and the hypotheses (4, m); None when a fit needs LAPACK (the Python runs). */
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
 * (h, centroid, rms, count) and int32 exact flags; None when a fit needs LAPACK (the Python runs). */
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

/* first_matches(boundary, m, approx, k, out) -> bool: per approx point (int32 (k, 2)), the first index of the
 * equal point of the int32 (m, 2) boundary into the int64 (k,) out; False when some point has none. */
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

/* The depth-edge cut of segment_surface for a whole (h, w) box: out = v & (max - min < edge), with max over
 * each pixel's 3x3 neighbourhood (clipped to the box) of z where v else 0, and min of z where v else 10
 * (cv2.dilate / cv2.erode with their default border); separable, a row then a column pass (exact in any
 * order: no NaN, the zeros are +0.0). f: 4 h w floats of scratch. */
static void edge_free(const float *z, const unsigned char *v, Py_ssize_t h, Py_ssize_t w, float edge, float *f,
                      unsigned char *out)
{
    const Py_ssize_t n = h * w;
    float *hv = f, *lv = f + n, *hx = f + 2 * n, *lx = f + 3 * n;
    for (Py_ssize_t p = 0; p < n; p++) {
        hv[p] = v[p] ? z[p] : 0.0f;
        lv[p] = v[p] ? z[p] : 10.0f;
    }
    for (Py_ssize_t i = 0; i < h; i++) {
        const float *a = hv + i * w, *b = lv + i * w;
        float *ho = hx + i * w, *lo = lx + i * w;
        if (w == 1) {
            ho[0] = a[0];
            lo[0] = b[0];
            continue;
        }
        ho[0] = a[1] > a[0] ? a[1] : a[0];
        lo[0] = b[1] < b[0] ? b[1] : b[0];
        Py_ssize_t j = 1;
#if defined(__SSE2__)
        for (; j + 4 <= w - 1; j += 4) {
            _mm_storeu_ps(ho + j, _mm_max_ps(_mm_max_ps(_mm_loadu_ps(a + j - 1), _mm_loadu_ps(a + j)), _mm_loadu_ps(a + j + 1)));
            _mm_storeu_ps(lo + j, _mm_min_ps(_mm_min_ps(_mm_loadu_ps(b + j - 1), _mm_loadu_ps(b + j)), _mm_loadu_ps(b + j + 1)));
        }
#endif
        for (; j < w - 1; j++) {
            float m = a[j - 1] > a[j] ? a[j - 1] : a[j];
            ho[j] = a[j + 1] > m ? a[j + 1] : m;
            float l = b[j - 1] < b[j] ? b[j - 1] : b[j];
            lo[j] = b[j + 1] < l ? b[j + 1] : l;
        }
        ho[w - 1] = a[w - 2] > a[w - 1] ? a[w - 2] : a[w - 1];
        lo[w - 1] = b[w - 2] < b[w - 1] ? b[w - 2] : b[w - 1];
    }
    for (Py_ssize_t i = 0; i < h; i++) {
        const float *h0 = hx + (i > 0 ? i - 1 : i) * w, *h1 = hx + i * w, *h2 = hx + (i + 1 < h ? i + 1 : i) * w;
        const float *l0 = lx + (i > 0 ? i - 1 : i) * w, *l1 = lx + i * w, *l2 = lx + (i + 1 < h ? i + 1 : i) * w;
        const unsigned char *vr = v + i * w;
        unsigned char *orow = out + i * w;
        for (Py_ssize_t j = 0; j < w; j++) {
            float mx = h0[j] > h1[j] ? h0[j] : h1[j];
            mx = h2[j] > mx ? h2[j] : mx;
            float mn = l0[j] < l1[j] ? l0[j] : l1[j];
            mn = l2[j] < mn ? l2[j] : mn;
            float step = mx - mn;
            orow[j] = (unsigned char)((vr[j] != 0) & (step < edge));
        }
    }
}

/* step_free(z, valid, h, w, edge, out): surface.segment_surface's depth-edge cut: out = valid & (max - min <
 * edge) per pixel of the float32 (h, w) z, with max over its 3x3 neighbourhood (clipped to the box) of z
 * where valid else 0, and min of z where valid else 10 (cv2.dilate / cv2.erode with their default border,
 * which ignores outside pixels); float32 arithmetic. valid, out uint8 (h, w). */
static PyObject *step_free(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, vb, ob;
    Py_ssize_t h, w;
    float edge;
    if (!PyArg_ParseTuple(args, "y*y*nnfw*", &zb, &vb, &h, &w, &edge, &ob))
        return NULL;
    PyObject *ret = NULL;
    float *f = NULL;
    if (h < 1 || w < 1 || check_len(&zb, h * w * 4, "z") < 0 || check_len(&vb, h * w, "valid") < 0
        || check_len(&ob, h * w, "out") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "step_free: bad size");
        goto done;
    }
    f = (float *)PyMem_RawMalloc((size_t)(h * w) * 4 * sizeof(float));
    if (!f) {
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    edge_free((const float *)zb.buf, (const unsigned char *)vb.buf, h, w, edge, f, (unsigned char *)ob.buf);
    Py_END_ALLOW_THREADS
    ret = Py_None;
    Py_INCREF(ret);
done:
    PyMem_RawFree(f);
    PyBuffer_Release(&zb);
    PyBuffer_Release(&vb);
    PyBuffer_Release(&ob);
    return ret;
}

/* grow_surface(z, valid, reg, h, w, ax, ay, nc, tol, edge, r0, c0, surf, sp) -> (count, sp_count, i0, i1, j0,
 * j1) | None: one growth step of surface.segment_surface, evaluated lazily from the seed (r0, c0) outwards, so
 * its cost follows the surface, not the box. It is the numpy code's
 *     stepped = valid & step_free(z, valid, edge)               (the depth-edge cut, as step_free)
 *     cand = stepped & (|(ax[j] + ay[i]) z - nc| < tol)          (as surface_below, float32)
 *     closed = cv2.morphologyEx(cand, MORPH_CLOSE, 3x3) & reg    (dilate then erode, outside pixels ignored)
 *     surf = the 4-connected component of closed through the seed (cv2.connectedComponents, connectivity 4)
 * with sp = surf & stepped; each pixel's cand, dilation, closing and cut is computed once, when the fill
 * first needs it. surf and sp are uint8 (h, w) outputs (zeroed here); i0..i1, j0..j1 the rows and columns
 * (inclusive-exclusive) holding surf. None when the seed pixel is not in closed (the caller's full-box code
 * then picks a component). z float32, valid, reg uint8, all (h, w); ax float32 (w,), ay float32 (h,).
 * With (prev, gx, gy) (prev uint8 (h, w) or empty, gx, gy float64 (w,), (h,)) the result also holds
 * whether sp equals prev, and grid_plane's fit of sp: (..., same, ok, (nx, ny, nz, cx, cy, cz)), ok = 0
 * when grid_plane would give None. Once the fill passes budget pixels (default a sixteenth of the box; 0: at
 * once) every pixel's bits are computed by whole-box passes instead (g_all) and the fill restarts: the
 * same result at the lower cost for large surfaces. */
enum { G_SK = 1, G_SV = 2, G_CK = 4, G_CV = 8, G_DK = 16, G_DV = 32, G_EK = 64, G_EV = 128 };

typedef struct {
    const float *z, *ax, *ay;
    const unsigned char *v, *reg;
    unsigned char *st;
    Py_ssize_t h, w;
    float nc, tol, edge;
} Grow;

static inline int g_stepped(const Grow *g, Py_ssize_t i, Py_ssize_t j)
{
    Py_ssize_t p = i * g->w + j;
    unsigned char s = g->st[p];
    if (!(s & G_SK)) {
        s |= G_SK;
        if (g->v[p]) {
            /* max of z where valid else 0, min of z where valid else 10, over the clipped 3x3 neighbourhood
             * (which holds this valid pixel; max and min are exact in any order) */
            float mx = g->z[p], mn = mx;
            Py_ssize_t ra = i > 0 ? i - 1 : 0, rb = i + 1 < g->h ? i + 1 : i;
            Py_ssize_t ca = j > 0 ? j - 1 : 0, cb = j + 1 < g->w ? j + 1 : j;
            for (Py_ssize_t a = ra; a <= rb; a++) {
                const float *zr = g->z + a * g->w;
                const unsigned char *vr = g->v + a * g->w;
                for (Py_ssize_t b = ca; b <= cb; b++) {
                    float hi = vr[b] ? zr[b] : 0.0f, lo = vr[b] ? zr[b] : 10.0f;
                    mx = hi > mx ? hi : mx;
                    mn = lo < mn ? lo : mn;
                }
            }
            float step = mx - mn;
            if (step < g->edge)
                s |= G_SV;
        }
        g->st[p] = s;
    }
    return (s & G_SV) != 0;
}

static inline int g_cand(const Grow *g, Py_ssize_t i, Py_ssize_t j)
{
    Py_ssize_t p = i * g->w + j;
    if (!(g->st[p] & G_CK)) {
        int c = 0;
        if (g_stepped(g, i, j)) {
            float a = g->ax[j] + g->ay[i];
            a = a * g->z[p];
            a = a - g->nc;
            c = fabsf(a) < g->tol;
        }
        g->st[p] |= (unsigned char)(G_CK | (c ? G_CV : 0));
    }
    return (g->st[p] & G_CV) != 0;
}

static inline int g_dilated(const Grow *g, Py_ssize_t i, Py_ssize_t j)
{
    Py_ssize_t p = i * g->w + j;
    if (!(g->st[p] & G_DK)) {
        int d = 0;
        for (Py_ssize_t a = (i > 0 ? i - 1 : 0); a <= (i + 1 < g->h ? i + 1 : i) && !d; a++)
            for (Py_ssize_t b = (j > 0 ? j - 1 : 0); b <= (j + 1 < g->w ? j + 1 : j) && !d; b++)
                d = g_cand(g, a, b);
        g->st[p] |= (unsigned char)(G_DK | (d ? G_DV : 0));
    }
    return (g->st[p] & G_DV) != 0;
}

static inline int g_closed(const Grow *g, Py_ssize_t i, Py_ssize_t j)
{
    Py_ssize_t p = i * g->w + j;
    if (!(g->st[p] & G_EK)) {
        int e = g->reg[p] != 0;
        /* A candidate pixel lies in every neighbour's dilation (the neighbourhood is symmetric), so only
         * the other pixels need the dilations checked. */
        if (e && g_cand(g, i, j)) {
            g->st[p] |= (unsigned char)(G_EK | G_EV);
            return 1;
        }
        for (Py_ssize_t a = (i > 0 ? i - 1 : 0); a <= (i + 1 < g->h ? i + 1 : i) && e; a++)
            for (Py_ssize_t b = (j > 0 ? j - 1 : 0); b <= (j + 1 < g->w ? j + 1 : j) && e; b++)
                e = g_dilated(g, a, b);
        g->st[p] |= (unsigned char)(G_EK | (e ? G_EV : 0));
    }
    return (g->st[p] & G_EV) != 0;
}

/* Every pixel's bits of the lazy evaluation at once (for a surface that turns out large, where the
 * per-pixel evaluation costs more than whole-box passes): the edge cut (edge_free), the band test, the 3x3 dilation and erosion by separable
 * ORs and ANDs over the neighbours inside the box (what the clipped 3x3 windows of g_dilated and g_closed
 * see). f: 4 h w floats, t: 3 h w bytes of scratch. */
static void g_all(Grow *g, float *f, unsigned char *t)
{
    const Py_ssize_t h = g->h, w = g->w, n = h * w;
    const float *z = g->z;
    const unsigned char *reg = g->reg;
    unsigned char *st = g->st;
    unsigned char *cand = t, *t2 = t + n, *dil = t + 2 * n;
    edge_free(z, g->v, h, w, g->edge, f, dil);  /* the cut into dil, which is free until the dilation */
    for (Py_ssize_t i = 0; i < h; i++) {
        const float ayi = g->ay[i], nc = g->nc, tol = g->tol;
        const float *zr = z + i * w, *ax = g->ax;
        const unsigned char *er = dil + i * w;
        unsigned char *sr = st + i * w, *cr = cand + i * w;
        for (Py_ssize_t j = 0; j < w; j++) {
            float d = ax[j] + ayi;
            d = d * zr[j];
            d = d - nc;
            int sv = er[j];
            int cv = sv & (fabsf(d) < tol);
            sr[j] = (unsigned char)(G_SK | G_CK | (sv ? G_SV : 0) | (cv ? G_CV : 0));
            cr[j] = (unsigned char)cv;
        }
    }
    /* dilation: along the row into t2, then along the column into dil */
    for (Py_ssize_t i = 0; i < h; i++) {
        const unsigned char *c = cand + i * w;
        unsigned char *o = t2 + i * w;
        if (w == 1) {
            o[0] = c[0];
            continue;
        }
        o[0] = c[0] | c[1];
        for (Py_ssize_t j = 1; j < w - 1; j++)
            o[j] = c[j - 1] | c[j] | c[j + 1];
        o[w - 1] = c[w - 2] | c[w - 1];
    }
    for (Py_ssize_t i = 0; i < h; i++) {
        const unsigned char *a0 = t2 + (i > 0 ? i - 1 : i) * w, *a1 = t2 + i * w, *a2 = t2 + (i + 1 < h ? i + 1 : i) * w;
        unsigned char *o = dil + i * w;
        for (Py_ssize_t j = 0; j < w; j++)
            o[j] = a0[j] | a1[j] | a2[j];
    }
    /* erosion of the dilation, cut by the region: along the row into t2, then along the column */
    for (Py_ssize_t i = 0; i < h; i++) {
        const unsigned char *c = dil + i * w;
        unsigned char *o = t2 + i * w;
        if (w == 1) {
            o[0] = c[0];
            continue;
        }
        o[0] = c[0] & c[1];
        for (Py_ssize_t j = 1; j < w - 1; j++)
            o[j] = c[j - 1] & c[j] & c[j + 1];
        o[w - 1] = c[w - 2] & c[w - 1];
    }
    for (Py_ssize_t i = 0; i < h; i++) {
        const unsigned char *a0 = t2 + (i > 0 ? i - 1 : i) * w, *a1 = t2 + i * w, *a2 = t2 + (i + 1 < h ? i + 1 : i) * w;
        const unsigned char *dr = dil + i * w, *rr = reg + i * w;
        unsigned char *sr = st + i * w;
        for (Py_ssize_t j = 0; j < w; j++) {
            unsigned char e = (unsigned char)((rr[j] != 0) & a0[j] & a1[j] & a2[j]);
            sr[j] = (unsigned char)(sr[j] | G_DK | G_EK | (dr[j] ? G_DV : 0) | (e ? G_EV : 0));
        }
    }
}

/* The 4-connected component through (r0, c0) of the pixels whose closed bit g_all set, by spans along the
 * rows (the same set as grow_surface's fill): into o, sp (with the edge-cut bit) and the bounds; returns its
 * size. stack: room for 3 h w + 4 pixel indices. */
static Py_ssize_t span_fill(const Grow *g, Py_ssize_t r0, Py_ssize_t c0, unsigned char *o, unsigned char *op,
                            int32_t *stack, Py_ssize_t *nsp, Py_ssize_t *i0, Py_ssize_t *i1, Py_ssize_t *j0,
                            Py_ssize_t *j1)
{
    const Py_ssize_t h = g->h, w = g->w;
    const unsigned char *st = g->st;
    Py_ssize_t top = 0, count = 0, ns = 0, a0 = r0, a1 = r0, b0 = c0, b1 = c0;
    stack[top++] = (int32_t)(r0 * w + c0);
    while (top > 0) {
        Py_ssize_t p = stack[--top], r = p / w, c = p - r * w;
        if (o[p])
            continue;
        const unsigned char *sr = st + r * w;
        unsigned char *orow = o + r * w, *prow = op + r * w;
        Py_ssize_t xl = c, xr = c;
        while (xl > 0 && (sr[xl - 1] & G_EV) && !orow[xl - 1])
            xl--;
        while (xr + 1 < w && (sr[xr + 1] & G_EV) && !orow[xr + 1])
            xr++;
        for (Py_ssize_t x = xl; x <= xr; x++) {
            orow[x] = 1;
            unsigned char sv = (sr[x] & G_SV) != 0;
            prow[x] = sv;
            ns += sv;
        }
        count += xr - xl + 1;
        a0 = r < a0 ? r : a0;
        a1 = r > a1 ? r : a1;
        b0 = xl < b0 ? xl : b0;
        b1 = xr > b1 ? xr : b1;
        for (int d = -1; d <= 1; d += 2) {
            Py_ssize_t rr = r + d;
            if (rr < 0 || rr >= h)
                continue;
            const unsigned char *s2 = st + rr * w, *o2 = o + rr * w;
            Py_ssize_t x = xl;
            while (x <= xr) {
                if ((s2[x] & G_EV) && !o2[x]) {
                    stack[top++] = (int32_t)(rr * w + x);  /* one seed per run of fillable pixels */
                    while (x <= xr && (s2[x] & G_EV) && !o2[x])
                        x++;
                } else {
                    x++;
                }
            }
        }
    }
    *nsp = ns;
    *i0 = a0;
    *i1 = a1;
    *j0 = b0;
    *j1 = b1;
    return count;
}

static PyObject *grow_surface(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, vb, rb, axb, ayb, sb, pb, qb = {0}, gxb = {0}, gyb = {0};
    Py_ssize_t h, w, r0, c0, budget = -1;
    float nc, tol, edge;
    if (!PyArg_ParseTuple(args, "y*y*y*nny*y*fffnnw*w*|y*y*y*n", &zb, &vb, &rb, &h, &w, &axb, &ayb, &nc, &tol, &edge,
                          &r0, &c0, &sb, &pb, &qb, &gxb, &gyb, &budget))
        return NULL;
    const int fit = gxb.buf != NULL;
    PyObject *ret = NULL;
    int32_t *queue = NULL;  /* pixel indices (a box has fewer than 2^31 pixels) */
    unsigned char *st = NULL;
    if (h < 1 || w < 1 || r0 < 0 || r0 >= h || c0 < 0 || c0 >= w || h * w > INT32_MAX
        || check_len(&zb, h * w * 4, "z") < 0
        || check_len(&vb, h * w, "valid") < 0 || check_len(&rb, h * w, "reg") < 0 || check_len(&axb, w * 4, "ax") < 0
        || check_len(&ayb, h * 4, "ay") < 0 || check_len(&sb, h * w, "surf") < 0 || check_len(&pb, h * w, "sp") < 0
        || (fit && ((qb.len != 0 && check_len(&qb, h * w, "prev") < 0) || gyb.buf == NULL
                    || check_len(&gxb, w * 8, "gx") < 0 || check_len(&gyb, h * 8, "gy") < 0))) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "grow_surface: bad size");
        goto done;
    }
    st = (unsigned char *)PyMem_RawCalloc((size_t)(h * w), 1);
    queue = (int32_t *)PyMem_RawMalloc((size_t)(h * w) * sizeof(int32_t));
    if (!st || !queue) {
        PyErr_NoMemory();
        goto done;
    }
    {
        Grow g = {(const float *)zb.buf, (const float *)axb.buf, (const float *)ayb.buf,
                  (const unsigned char *)vb.buf, (const unsigned char *)rb.buf, st, h, w, nc, tol, edge};
        unsigned char *o = (unsigned char *)sb.buf, *op = (unsigned char *)pb.buf;
        Py_ssize_t tail = 0, nsp = 0, i0 = r0, i1 = r0, j0 = c0, j1 = c0;
        int seeded, same = 0, ok = 0;
        double pl[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
        Py_BEGIN_ALLOW_THREADS
        memset(o, 0, (size_t)(h * w));
        memset(op, 0, (size_t)(h * w));
        /* Past budget pixels the surface is large: every pixel's bits by whole-box passes (g_all), then the
         * fill again by spans (the same bits, so the same result). */
        budget = budget < 0 ? h * w / 16 : budget;
        int eager = 0;
        float *fs = NULL;
        unsigned char *ts = NULL;
        int32_t *stack = NULL;
        if (budget == 0) {
            fs = (float *)PyMem_RawMalloc((size_t)(h * w) * 4 * sizeof(float));
            ts = (unsigned char *)PyMem_RawMalloc((size_t)(h * w) * 3);
            stack = (int32_t *)PyMem_RawMalloc((size_t)(3 * h * w + 4) * sizeof(int32_t));
            if (fs && ts && stack) {
                g_all(&g, fs, ts);
                eager = 1;
            }
        }
        seeded = g_closed(&g, r0, c0);
    restart:
        if (seeded && eager) {
            tail = span_fill(&g, r0, c0, o, op, stack, &nsp, &i0, &i1, &j0, &j1);
        } else if (seeded) {
            Py_ssize_t head = 0;
            queue[tail++] = (int32_t)(r0 * w + c0);
            o[r0 * w + c0] = 1;
            while (head < tail) {
                if (tail > budget && budget > 0) {
                    fs = (float *)PyMem_RawMalloc((size_t)(h * w) * 4 * sizeof(float));
                    ts = (unsigned char *)PyMem_RawMalloc((size_t)(h * w) * 3);
                    stack = (int32_t *)PyMem_RawMalloc((size_t)(3 * h * w + 4) * sizeof(int32_t));
                    budget = 0;  /* no second switch */
                    if (fs && ts && stack) {
                        g_all(&g, fs, ts);
                        memset(o, 0, (size_t)(h * w));
                        memset(op, 0, (size_t)(h * w));
                        tail = nsp = 0;
                        i0 = i1 = r0;
                        j0 = j1 = c0;
                        eager = 1;
                        goto restart;
                    }
                }
                Py_ssize_t p = queue[head++], r = p / w, c = p - r * w;
                i0 = r < i0 ? r : i0;
                i1 = r > i1 ? r : i1;
                j0 = c < j0 ? c : j0;
                j1 = c > j1 ? c : j1;
                if (g_stepped(&g, r, c)) {
                    op[p] = 1;
                    nsp++;
                }
                if (r > 0 && !o[p - w] && g_closed(&g, r - 1, c)) {
                    o[p - w] = 1;
                    queue[tail++] = (int32_t)(p - w);
                }
                if (r + 1 < h && !o[p + w] && g_closed(&g, r + 1, c)) {
                    o[p + w] = 1;
                    queue[tail++] = (int32_t)(p + w);
                }
                if (c > 0 && !o[p - 1] && g_closed(&g, r, c - 1)) {
                    o[p - 1] = 1;
                    queue[tail++] = (int32_t)(p - 1);
                }
                if (c + 1 < w && !o[p + 1] && g_closed(&g, r, c + 1)) {
                    o[p + 1] = 1;
                    queue[tail++] = (int32_t)(p + 1);
                }
            }
        }
        PyMem_RawFree(fs);
        PyMem_RawFree(ts);
        PyMem_RawFree(stack);
        if (seeded && fit) {
            same = qb.len != 0 && memcmp(op, qb.buf, (size_t)(h * w)) == 0;
            ok = grid_fit(g.z, op, w, (const double *)gxb.buf, (const double *)gyb.buf, i0, i1 + 1, j0, j1 + 1, pl);
        }
        Py_END_ALLOW_THREADS
        if (seeded && fit)
            ret = Py_BuildValue("(nnnnnnii(dddddd))", tail, nsp, i0, i1 + 1, j0, j1 + 1, same, ok, pl[0], pl[1], pl[2],
                                pl[3], pl[4], pl[5]);
        else if (seeded)
            ret = Py_BuildValue("(nnnnnn)", tail, nsp, i0, i1 + 1, j0, j1 + 1);
        else {
            ret = Py_None;
            Py_INCREF(ret);
        }
    }
done:
    PyMem_RawFree(queue);
    PyMem_RawFree(st);
    PyBuffer_Release(&zb);
    PyBuffer_Release(&vb);
    PyBuffer_Release(&rb);
    PyBuffer_Release(&axb);
    PyBuffer_Release(&ayb);
    PyBuffer_Release(&sb);
    PyBuffer_Release(&pb);
    if (qb.buf)
        PyBuffer_Release(&qb);
    if (gxb.buf)
        PyBuffer_Release(&gxb);
    if (gyb.buf)
        PyBuffer_Release(&gyb);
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
 * and lengths (n,). */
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

/* window_plane(z, mask, h, w, gx, gy, i0, i1, j0, j1, tol) -> (nx, ny, nz, cx, cy, cz) | None:
 * surface.segment_surface's seed-window plane. The points (z gx[j], z gy[i], z) of the float32 (h, w) z
 * (in float64) where the uint8 mask is set in rows i0..i1 and columns j0..j1 (inclusive-exclusive), in raster
 * order, are fitted (lsq_plane, the normal turned towards the camera), then refitted at most twice to the
 * points within tol of the plane (|((dx nx + dy ny) + dz nz) + 0|, d = p - c) while those are at least 6
 * and change. None when a fit needs LAPACK or the window holds fewer than 6 points (the Python then runs). */
static PyObject *window_plane(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, mb, gxb, gyb;
    Py_ssize_t h, w, i0, i1, j0, j1;
    double tol;
    if (!PyArg_ParseTuple(args, "y*y*nny*y*nnnnd", &zb, &mb, &h, &w, &gxb, &gyb, &i0, &i1, &j0, &j1, &tol))
        return NULL;
    PyObject *ret = NULL;
    double *pts = NULL;
    unsigned char *keep = NULL, *prev = NULL;
    if (h < 1 || w < 1 || i0 < 0 || i1 > h || i0 > i1 || j0 < 0 || j1 > w || j0 > j1
        || check_len(&zb, h * w * 4, "z") < 0 || check_len(&mb, h * w, "mask") < 0
        || check_len(&gxb, w * 8, "gx") < 0 || check_len(&gyb, h * 8, "gy") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "window_plane: bad size");
        goto done;
    }
    Py_ssize_t cap = (i1 - i0) * (j1 - j0);
    pts = (double *)PyMem_RawMalloc((size_t)(cap > 0 ? cap : 1) * 3 * sizeof(double));
    keep = (unsigned char *)PyMem_RawMalloc((size_t)(cap > 0 ? cap : 1));
    prev = (unsigned char *)PyMem_RawMalloc((size_t)(cap > 0 ? cap : 1));
    if (!pts || !keep || !prev) {
        PyErr_NoMemory();
        goto done;
    }
    {
        const float *z = (const float *)zb.buf;
        const double *gx = (const double *)gxb.buf, *gy = (const double *)gyb.buf;
        const unsigned char *m = (const unsigned char *)mb.buf;
        double nv[3], c[3];
        int ok = 1;
        Py_ssize_t k = 0;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = i0; i < i1; i++)
            for (Py_ssize_t j = j0; j < j1; j++)
                if (m[i * w + j]) {
                    double zz = (double)z[i * w + j];
                    pts[3 * k] = zz * gx[j];
                    pts[3 * k + 1] = zz * gy[i];
                    pts[3 * k + 2] = zz;
                    keep[k++] = 1;
                }
        if (k < 6) {
            ok = 0;
        } else {
            int fitted = 0;  /* whether prev holds the selection of the last refit */
            Py_ssize_t nk = k;
            for (int it = -1; it < 2 && ok; it++) {
                if (it >= 0) {  /* the selection within tol of the current plane */
                    Py_ssize_t cnt = 0;
                    int same = 1;
                    for (Py_ssize_t t = 0; t < k; t++) {
                        double dx = pts[3 * t] - c[0], dy = pts[3 * t + 1] - c[1], dz = pts[3 * t + 2] - c[2];
                        double d = dx * nv[0] + dy * nv[1];
                        d = d + dz * nv[2];
                        keep[t] = fabs(d + 0.0) < tol;
                        cnt += keep[t];
                        same &= keep[t] == (fitted ? prev[t] : 1);
                    }
                    if (cnt < 6 || same)
                        break;
                    memcpy(prev, keep, (size_t)k);
                    fitted = 1;
                    nk = cnt;
                }
                if (!lsq_plane_sel(pts, keep, k, nk, nv, c)) {
                    ok = 0;
                    break;
                }
                double dc = nv[0] * c[0] + nv[1] * c[1];  /* _linalg.dot3 */
                if (dc + nv[2] * c[2] > 0.0) {
                    nv[0] = -nv[0];
                    nv[1] = -nv[1];
                    nv[2] = -nv[2];
                }
            }
        }
        Py_END_ALLOW_THREADS
        if (ok)
            ret = Py_BuildValue("(dddddd)", nv[0], nv[1], nv[2], c[0], c[1], c[2]);
        else {
            ret = Py_None;
            Py_INCREF(ret);
        }
    }
done:
    PyMem_RawFree(pts);
    PyMem_RawFree(keep);
    PyMem_RawFree(prev);
    PyBuffer_Release(&zb);
    PyBuffer_Release(&mb);
    PyBuffer_Release(&gxb);
    PyBuffer_Release(&gyb);
    return ret;
}

/* side_windows(z, comp, w, x0, y0, bw, bh, xs, ys, planes, k, thr, u0, v0, u1, v1, r, au, av, near, need, sat)
 * -> bool: pipeline._realign_target's test of its edge windows, without the (bh, bw) count image. The side mask
 * of _new_side_counts (z > 0, comp, |z (n0 xs[j] + (n1 ys[i] + n2)) - nc| >= thr for each of the k planes,
 * float64 (k, 4) rows n0, n1, n2, nc; none inside the image window [v0, v1) x [u0, u1)) goes into the int32
 * (bh + 1, bw + 1) summed-area table sat (sat[i][j]: the side pixels in box rows < i and columns < j), whose
 * window sums are _new_side_counts' counts (windows clipped to the box).
 * True when some comp pixel of the box at least near from (au, av) along a row or a column has at least need
 * side pixels in its (2 r + 1)^2 window. */
static PyObject *side_windows(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, cb, xb, yb, pb, sb;
    Py_ssize_t w, x0, y0, bw, bh, k, u0, v0, u1, v1, r, au, av, need;
    double thr, near;
    if (!PyArg_ParseTuple(args, "y*y*nnnnny*y*y*ndnnnnnnndnw*", &zb, &cb, &w, &x0, &y0, &bw, &bh, &xb, &yb, &pb, &k,
                          &thr, &u0, &v0, &u1, &v1, &r, &au, &av, &near, &need, &sb))
        return NULL;
    PyObject *ret = NULL;
    if (w < 1 || x0 < 0 || y0 < 0 || bw < 1 || bh < 1 || k < 0 || r < 0 || x0 + bw > w
        || check_len(&zb, (y0 + bh) * w * 4, "z") < 0 || check_len(&cb, (y0 + bh) * w, "comp") < 0
        || check_len(&xb, bw * 8, "xs") < 0 || check_len(&yb, bh * 8, "ys") < 0 || check_len(&pb, k * 32, "planes") < 0
        || check_len(&sb, (bw + 1) * (bh + 1) * 4, "sat") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "side_windows: bad size");
        goto done;
    }
    {
        const float *z = (const float *)zb.buf;
        const unsigned char *c = (const unsigned char *)cb.buf;
        const double *xs = (const double *)xb.buf, *ys = (const double *)yb.buf, *pl = (const double *)pb.buf;
        int32_t *S = (int32_t *)sb.buf;
        const Py_ssize_t BW = bw, BH = bh, W = w, X0 = x0, Y0 = y0, K = k, R = r;
        const Py_ssize_t SW = BW + 1;
        int any = 0;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t j = 0; j <= BW; j++)
            S[j] = 0;
        for (Py_ssize_t i = 0; i < BH; i++) {
            Py_ssize_t v = Y0 + i;
            const float *zr = z + v * W + X0;
            const unsigned char *cr = c + v * W + X0;
            int32_t run = 0;
            S[(i + 1) * SW] = 0;
            for (Py_ssize_t j = 0; j < BW; j++) {
                Py_ssize_t u = X0 + j;
                int on = zr[j] > 0.0f && cr[j] != 0;
                if (on && v >= v0 && v < v1 && u >= u0 && u < u1)
                    on = 0;
                double zz = (double)zr[j];
                for (Py_ssize_t q = 0; q < K && on; q++) {
                    const double *pq = pl + 4 * q;
                    double ray = pq[0] * xs[j] + (pq[1] * ys[i] + pq[2]);
                    on = fabs(zz * ray - pq[3]) >= thr;
                }
                run += on;
                S[(i + 1) * SW + j + 1] = S[i * SW + j + 1] + run;
            }
        }
        for (Py_ssize_t i = 0; i < BH && !any; i++) {
            Py_ssize_t v = Y0 + i, ia = i - R < 0 ? 0 : i - R, ib = i + R + 1 > BH ? BH : i + R + 1;
            int row_far = (double)(v > av ? v - av : av - v) >= near;
            const unsigned char *cr = c + v * W + X0;
            for (Py_ssize_t j = 0; j < BW; j++) {
                Py_ssize_t u = X0 + j;
                if (!cr[j] || !(row_far || (double)(u > au ? u - au : au - u) >= near))
                    continue;
                Py_ssize_t ja = j - R < 0 ? 0 : j - R, jb = j + R + 1 > BW ? BW : j + R + 1;
                int32_t cnt = S[ib * SW + jb] - S[ia * SW + jb] - S[ib * SW + ja] + S[ia * SW + ja];
                if (cnt >= need) {
                    any = 1;
                    break;
                }
            }
        }
        Py_END_ALLOW_THREADS
        ret = PyBool_FromLong(any);
    }
done:
    PyBuffer_Release(&zb);
    PyBuffer_Release(&cb);
    PyBuffer_Release(&xb);
    PyBuffer_Release(&yb);
    PyBuffer_Release(&pb);
    PyBuffer_Release(&sb);
    return ret;
}

/* surface_rim(z, valid, h, w, ax, ay, nc, tol, surf, b0, b1, a0, a1, out): segment_surface's rim step on the
 * rows b0..b1 and columns a0..a1 (inclusive-exclusive) of the (h, w) box: out (uint8, (b1 - b0, a1 - a0)) =
 * surf | (3x3 dilation of surf within those rows and columns & valid & |(ax[j] + ay[i]) z - nc| < tol), the
 * membership test in float32 as surface_below. z float32, valid and surf uint8, all (h, w). */
static PyObject *surface_rim(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, vb, axb, ayb, sb, ob;
    Py_ssize_t h, w, b0, b1, a0, a1;
    float nc, tol;
    if (!PyArg_ParseTuple(args, "y*y*nny*y*ffy*nnnnw*", &zb, &vb, &h, &w, &axb, &ayb, &nc, &tol, &sb, &b0, &b1, &a0, &a1,
                          &ob))
        return NULL;
    PyObject *ret = NULL;
    if (h < 1 || w < 1 || b0 < 0 || b1 > h || b0 >= b1 || a0 < 0 || a1 > w || a0 >= a1
        || check_len(&zb, h * w * 4, "z") < 0 || check_len(&vb, h * w, "valid") < 0 || check_len(&axb, w * 4, "ax") < 0
        || check_len(&ayb, h * 4, "ay") < 0 || check_len(&sb, h * w, "surf") < 0
        || check_len(&ob, (b1 - b0) * (a1 - a0), "out") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "surface_rim: bad size");
        goto done;
    }
    {
        const float *z = (const float *)zb.buf, *ax = (const float *)axb.buf, *ay = (const float *)ayb.buf;
        const unsigned char *v = (const unsigned char *)vb.buf, *sf = (const unsigned char *)sb.buf;
        unsigned char *o = (unsigned char *)ob.buf;
        const Py_ssize_t W = w, B0 = b0, B1 = b1, A0 = a0, A1 = a1, OW = a1 - a0;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = B0; i < B1; i++)
            for (Py_ssize_t j = A0; j < A1; j++) {
                Py_ssize_t p = i * W + j;
                int on = sf[p] != 0;
                if (!on && v[p]) {
                    float a = ax[j] + ay[i];
                    a = a * z[p];
                    a = a - nc;
                    if (fabsf(a) < tol) {
                        Py_ssize_t ia = i > B0 ? i - 1 : B0, ib = i + 1 < B1 ? i + 1 : i;
                        Py_ssize_t ja = j > A0 ? j - 1 : A0, jb = j + 1 < A1 ? j + 1 : j;
                        for (Py_ssize_t q = ia; q <= ib && !on; q++)
                            for (Py_ssize_t r = ja; r <= jb && !on; r++)
                                on = sf[q * W + r] != 0;
                    }
                }
                o[(i - B0) * OW + (j - A0)] = (unsigned char)on;
            }
        Py_END_ALLOW_THREADS
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    PyBuffer_Release(&zb);
    PyBuffer_Release(&vb);
    PyBuffer_Release(&axb);
    PyBuffer_Release(&ayb);
    PyBuffer_Release(&sb);
    PyBuffer_Release(&ob);
    return ret;
}

static PyMethodDef methods[] = {
    {"clean", clean, METH_VARARGS, "clean(src, dst, h, w, r, max_holes) -> (valid, holes, filled)."},
    {"center", center, METH_VARARGS, "center(src, n, k, dst, c): column means and centred copy."},
    {"support_points", support_points, METH_VARARGS, "support_points(...) -> count: subsampled points."},
    {"height_above", height_above, METH_VARARGS, "height_above(...): heights and above-support mask."},
    {"window_usable", window_usable, METH_VARARGS, "window_usable(...) -> count: planes._window's usable mask."},
    {"window_moments", window_moments, METH_VARARGS, "window_moments(...) -> a_pos: planes._window's moments."},
    {"triangle_planes", triangle_planes, METH_VARARGS, "triangle_planes(...): planes._triangle_planes."},
    {"fit", fit, METH_VARARGS, "fit(s, ax, ay, az, unit) -> fit tuple | None: planes._fit."},
    {"lsq_plane", lsq_plane, METH_VARARGS, "lsq_plane(points, n) -> (normal, centroid) | None: _linalg.plane_lsq."},
    {"support_fit", support_fit, METH_VARARGS, "support_fit(...) -> (found, normal, offset, inliers) | None."},
    {"valid_median", valid_median, METH_VARARGS, "valid_median(z, h, w, s) -> float | None: target's zref."},
    {"strided_median", strided_median, METH_VARARGS, "strided_median(x, n, start, step) -> float: _median."},
    {"surface_below", surface_below, METH_VARARGS, "surface_below(...): segment_surface's membership test."},
    {"grid_plane", grid_plane, METH_VARARGS, "grid_plane(z, mask, h, w, gx, gy[, i0, i1, j0, j1]) -> plane | None."},
    {"label_percentile", label_percentile, METH_VARARGS, "label_percentile(...) -> (count, value): a label's top."},
    {"column_sums", column_sums, METH_VARARGS, "column_sums(mom, rows, n, sel, out): planes._sel_sums."},
    {"reassign", reassign, METH_VARARGS, "reassign(...) -> [(mask, fit)] | None: planes._reassign."},
    {"extract", extract, METH_VARARGS, "extract(...) -> [(mask, fit, exact)] | None: planes._extract."},
    {"first_matches", first_matches, METH_VARARGS, "first_matches(...) -> bool: contour._first_indices."},
    {"step_free", step_free, METH_VARARGS, "step_free(z, valid, h, w, edge, out): the depth-edge cut."},
    {"grow_surface", grow_surface, METH_VARARGS, "grow_surface(...) -> (count, sp_count, i0, i1, j0, j1) | None."},
    {"polygon", polygon, METH_VARARGS, "polygon(bpts, m, idx, n, eps, verts, normals, lengths): the contour's polygon."},
    {"window_plane", window_plane, METH_VARARGS, "window_plane(...) -> plane | None: segment_surface's seed plane."},
    {"side_windows", side_windows, METH_VARARGS, "side_windows(...) -> bool: the edge windows' side-pixel test."},
    {"surface_rim", surface_rim, METH_VARARGS, "surface_rim(...): segment_surface's rim step."},
    {"lsq_line", lsq_line, METH_VARARGS, "lsq_line(points, n) -> (centroid, direction): contour._fit_line."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef moddef = {.m_base = PyModuleDef_HEAD_INIT, .m_name = "_cfront",
                                    .m_doc = "Optional C kernels of the front end.", .m_size = -1, .m_methods = methods};

PyMODINIT_FUNC PyInit__cfront(void) { return PyModule_Create(&moddef); }
