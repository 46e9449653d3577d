/* Kernels of graspalign.depthprep: depth validation and hole filling (prepare_depth, fill_holes).
 * Each kernel's comment names its numpy reference. */
#include "kernels.h"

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
 * filled = 1. src and dst may alias (h, w) float32 buffers.
 * Reference: depthprep._clean_numpy (with depthprep.fill_holes); the wrapper depthprep._clean_c. */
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

PyMethodDef graspalign_depthprep_methods[] = {
    {"clean", clean, METH_VARARGS, "clean(src, dst, h, w, r, max_holes) -> (valid, holes, filled)."},
    {NULL, NULL, 0, NULL},
};
