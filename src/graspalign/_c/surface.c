/* Kernels of graspalign.surface (segment_surface): the band test, the depth-edge cut, the seed-window
 * plane, the lazy and the whole-box surface growth and the rim step.
 * Each kernel's comment names its numpy reference. */
#include "kernels.h"

/* The band test of segment_surface (its below(); the reference of every kernel here that tests surface
 * membership): |(ax[j] + ay[i]) z - nc| < tol in float32 operations, ax = n0 gx, ay = n1 gy + n2, nc = n . c. */
static inline int in_band(float axj, float ayi, float z, float nc, float tol)
{
    float a = axj + ayi;
    a = a * z;
    a = a - nc;
    return fabsf(a) < tol;
}

/* The depth-edge cut of segment_surface (its step_cut()): over each pixel's 3x3 neighbourhood clipped to
 * the box, mx = max of z where valid else EDGE_FILL_HI, mn = min of z where valid else EDGE_FILL_LO (the
 * cv2.dilate / cv2.erode inputs); the pixel stays when it is valid and edge_keeps(mx, mn, edge). Max and
 * min are exact in any order (no NaN, the zeros are +0.0). */
#define EDGE_FILL_HI 0.0f
#define EDGE_FILL_LO 10.0f

static inline int edge_keeps(float mx, float mn, float edge)
{
    float step = mx - mn;
    return step < edge;
}

/* surface_below(z, valid, h, w, ax, ay, nc, tol, out): surface.segment_surface's membership test
 * out = valid & (|(ax[j] + ay[i]) z - nc| < tol) in float32 operations, z float32 (h, w), valid and out
 * uint8 (h, w), ax float32 (w,), ay float32 (h,).
 * Reference: surface._below_numpy; the wrapper surface._below_c. */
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
            for (Py_ssize_t j = 0; j < w; j++)
                orow[j] = (unsigned char)((vr[j] != 0) & in_band(ax[j], ayi, zr[j], nc, tol));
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
    PlaneFit f = PLANE_FIT_INIT;
    for (Py_ssize_t i = i0; i < i1; i++)
        for (Py_ssize_t j = j0; j < j1; j++)
            if (m[i * w + j]) {
                double zz = (double)z[i * w + j];
                plane_fit_point(&f, zz * gx[j], zz * gy[i], zz);
            }
    if (f.sum.n == 0)
        return 0;
    plane_fit_centre(&f);
    for (Py_ssize_t i = i0; i < i1; i++)
        for (Py_ssize_t j = j0; j < j1; j++)
            if (m[i * w + j]) {
                double zz = (double)z[i * w + j];
                plane_fit_scatter(&f, zz * gx[j], zz * gy[i], zz);
            }
    memcpy(out + 3, f.c, sizeof f.c);
    return plane_fit_solve(&f, out);
}

/* grid_plane(z, mask, h, w, gx, gy[, i0, i1, j0, j1]) -> (nx, ny, nz, cx, cy, cz) | None: _linalg.plane_lsq of
 * the points (z gx[j], z gy[i], z) of the float32 (h, w) z (in float64) where the uint8 mask is set, in raster order (as
 * segment_surface gathers them); None when no pixel is set or the eigenvector needs LAPACK. Only rows
 * i0..i1 and columns j0..j1 (inclusive-exclusive, default all) are read: the same result when they hold
 * every set pixel.
 * Reference: surface._fit_pixels_numpy; the wrapper surface._fit_pixels_c. */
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
        hv[p] = v[p] ? z[p] : EDGE_FILL_HI;
        lv[p] = v[p] ? z[p] : EDGE_FILL_LO;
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
            orow[j] = (unsigned char)((vr[j] != 0) & edge_keeps(mx, mn, edge));
        }
    }
}

/* step_free(z, valid, h, w, edge, out): surface.segment_surface's depth-edge cut: out = valid & (max - min <
 * edge) per pixel of the float32 (h, w) z, with max over its 3x3 neighbourhood (clipped to the box) of z
 * where valid else 0, and min of z where valid else 10 (cv2.dilate / cv2.erode with their default border,
 * which ignores outside pixels); float32 arithmetic. valid, out uint8 (h, w).
 * Reference: surface._step_cut_numpy; the wrapper surface._step_cut_c. */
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
 * same result at the lower cost for large surfaces.
 * Reference: surface._grow_numpy; the wrapper surface._grow_c. */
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
                    float hi = vr[b] ? zr[b] : EDGE_FILL_HI, lo = vr[b] ? zr[b] : EDGE_FILL_LO;
                    mx = hi > mx ? hi : mx;
                    mn = lo < mn ? lo : mn;
                }
            }
            if (edge_keeps(mx, mn, g->edge))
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
        if (g_stepped(g, i, j))
            c = in_band(g->ax[j], g->ay[i], g->z[p], g->nc, g->tol);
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
            int sv = er[j];
            int cv = sv & in_band(ax[j], ayi, zr[j], nc, tol);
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

/* window_plane(z, mask, h, w, gx, gy, i0, i1, j0, j1, tol) -> (nx, ny, nz, cx, cy, cz) | None:
 * surface.segment_surface's seed-window plane. The points (z gx[j], z gy[i], z) of the float32 (h, w) z
 * (in float64) where the uint8 mask is set in rows i0..i1 and columns j0..j1 (inclusive-exclusive), in raster
 * order, are fitted (lsq_plane, the normal turned towards the camera), then refitted at most twice to the
 * points within tol of the plane (|((dx nx + dy ny) + dz nz) + 0|, d = p - c) while those are at least 6
 * and change. None when a fit needs LAPACK or the window holds fewer than 6 points (the Python then runs).
 * Reference: surface._seed_plane_numpy; the wrapper surface._seed_plane_c. */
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
                }
                if (!lsq_plane_sel(pts, keep, k, nv, c)) {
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

/* surface_rim(z, valid, h, w, ax, ay, nc, tol, surf, b0, b1, a0, a1, out): segment_surface's rim step on the
 * rows b0..b1 and columns a0..a1 (inclusive-exclusive) of the (h, w) box: out (uint8, (b1 - b0, a1 - a0)) =
 * surf | (3x3 dilation of surf within those rows and columns & valid & |(ax[j] + ay[i]) z - nc| < tol), the
 * membership test in float32 as surface_below. z float32, valid and surf uint8, all (h, w).
 * Reference: surface._rim_numpy; the wrapper surface._rim_c. */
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
                    if (in_band(ax[j], ay[i], z[p], nc, tol)) {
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

PyMethodDef graspalign_surface_methods[] = {
    {"surface_below", surface_below, METH_VARARGS, "surface_below(...): segment_surface's membership test."},
    {"grid_plane", grid_plane, METH_VARARGS, "grid_plane(z, mask, h, w, gx, gy[, i0, i1, j0, j1]) -> plane | None."},
    {"step_free", step_free, METH_VARARGS, "step_free(z, valid, h, w, edge, out): the depth-edge cut."},
    {"grow_surface", grow_surface, METH_VARARGS, "grow_surface(...) -> (count, sp_count, i0, i1, j0, j1) | None."},
    {"window_plane", window_plane, METH_VARARGS, "window_plane(...) -> plane | None: segment_surface's seed plane."},
    {"surface_rim", surface_rim, METH_VARARGS, "surface_rim(...): segment_surface's rim step."},
    {NULL, NULL, 0, NULL},
};
