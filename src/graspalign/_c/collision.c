/* Compiled kernel of graspalign.collision: the finger-footprint sampling and the grasp-depth checks.
 *
 * This is the numpy reference path of collision.py (_sample + _levels), one candidate at a time, with
 * the same floating point operations in the same order: float32 where numpy works in float32, float64
 * where it works in float64, no fused multiply-adds (-ffp-contract=off). tests/test_kernel_registry.py and
 * tests/test_ccollision.py pin it bit for bit against the numpy path. Geometry: camera optical frame, metres; heights relative to the
 * target's top plane; samples along the closing axis s (m from the beam centre).
 *
 * Plain CPython API with the buffer protocol: the caller (collision.py) passes C-contiguous arrays of
 * the documented dtypes; the lengths are checked here.
 */
#include "kernels.h"
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { OK = 0, COLLISION = 1, NO_ANTIPODAL = 2, TOO_WIDE = 3, SLOPED = 4 };

typedef struct {
    const float *depth;
    Py_ssize_t h, w;
    const float *tx, *ty;   /* float32(n0 * xs), float32(n1 * ys + n2): n . ray per column / row */
    const double *xs, *ys;  /* (u - cx) / fx, (v - cy) / fy */
    float fx, fy, cx, cy, c0; /* float32 intrinsics, c0 = float32(n . p0) */
    int square;               /* fx == fy */
} Cam;

/* One sample point g0 + s cl + lane jaw + k a -> height over the top plane (float32, -inf: invalid).
 * With u_out/v_out/z_out non-NULL, the pixel and depth are returned too (for the seen coordinate). */
static inline float sample(const Cam *cam, const float g[3], const float c[3], const float j[3],
                           const float a[3], float s, float l, float k, Py_ssize_t *u_out, Py_ssize_t *v_out,
                           float *z_out) {
    float q[3];
    for (int i = 0; i < 3; i++) {
        float v = g[i] + s * c[i];
        v = v + l * j[i];
        q[i] = v + k * a[i];
    }
    float qz = q[2];
    float rx = cam->fx / qz, ry = cam->square ? rx : cam->fy / qz;  /* the same bits when fx == fy */
    float x = rintf(q[0] * rx + cam->cx);
    float y = rintf(q[1] * ry + cam->cy);
    Py_ssize_t ui = 0, vi = 0;
    float z = 0.0f;
    if (x >= 0.0f && x < (float)cam->w && y >= 0.0f && y < (float)cam->h && qz > 0.0f) {
        ui = (Py_ssize_t)x;
        vi = (Py_ssize_t)y;
        z = cam->depth[vi * cam->w + ui];
    }
    float t = cam->tx[ui] + cam->ty[vi];
    t = t * z;
    t = t - cam->c0;
    if (z <= 0.0f) t = -INFINITY;
    if (u_out) {
        *u_out = ui;
        *v_out = vi;
        *z_out = z;
    }
    return t;
}

static int cmp_float(const void *pa, const void *pb) {
    float a = *(const float *)pa, b = *(const float *)pb;
    return (a > b) - (a < b);
}

/* First index of sorted s with s[i] >= x (numpy searchsorted 'left') / s[i] > x ('right'). */
static Py_ssize_t search_left(const double *s, Py_ssize_t n, double x) {
    Py_ssize_t lo = 0, hi = n;
    while (lo < hi) {
        Py_ssize_t m = (lo + hi) / 2;
        if (s[m] < x) lo = m + 1; else hi = m;
    }
    return lo;
}
static Py_ssize_t search_right(const double *s, Py_ssize_t n, double x) {
    Py_ssize_t lo = 0, hi = n;
    while (lo < hi) {
        Py_ssize_t m = (lo + hi) / 2;
        if (s[m] <= x) lo = m + 1; else hi = m;
    }
    return lo;
}

/* np.median of the finite prof[i] for lo <= s[i] <= hi, in float32; returns 0 when there is none. */
static int window_median(const float *prof, const double *s, Py_ssize_t S, double lo, double hi, float *buf,
                         float *med) {
    Py_ssize_t i_lo = search_left(s, S, lo), i_hi = search_right(s, S, hi);
    Py_ssize_t k = 0;
    for (Py_ssize_t i = i_lo; i < i_hi; i++)
        if (isfinite(prof[i])) buf[k++] = prof[i];
    if (k == 0) return 0;
    qsort(buf, (size_t)k, sizeof(float), cmp_float);
    if (k % 2 == 1) *med = buf[k / 2];
    else *med = (buf[k / 2 - 1] + buf[k / 2]) / 2.0f;
    return 1;
}

typedef struct {
    Py_buffer b[30];
    int n;
} Bufs;

static void release(Bufs *bs) {
    for (int i = 0; i < bs->n; i++) PyBuffer_Release(&bs->b[i]);
    bs->n = 0;
}

/* Borrow a C-contiguous buffer of exactly count items of itemsize bytes. */
static void *borrow(Bufs *bs, PyObject *obj, Py_ssize_t count, Py_ssize_t itemsize, int writable, const char *name) {
    Py_buffer *b = &bs->b[bs->n];
    if (PyObject_GetBuffer(obj, b, (writable ? PyBUF_WRITABLE : 0) | PyBUF_C_CONTIGUOUS) < 0) return NULL;
    bs->n++;
    if (b->len != count * itemsize) {
        PyErr_Format(PyExc_ValueError, "levels: %s has %zd bytes, expected %zd", name, b->len,
                     count * itemsize);
        return NULL;
    }
    return b->buf;
}

static Py_ssize_t nbytes(PyObject *obj) {
    Py_buffer b;
    if (PyObject_GetBuffer(obj, &b, PyBUF_C_CONTIGUOUS) < 0) return -1;
    Py_ssize_t n = b.len;
    PyBuffer_Release(&b);
    return n;
}

#define BORROW(var, type, obj, count, wr)                                                       \
    type *var = (type *)borrow(&bs, obj, count, (Py_ssize_t)sizeof(type), wr, #var);            \
    if (!var) goto fail;

PyDoc_STRVAR(levels_doc,
"levels(depth, tx, ty, xs, ys, cam, g0, cl, jaw, gcl, a, s, pad, ext, palm_in, sp3, pl, depths, palm_k, live,\n"
"       par, code, first, sp, sm, width, mid, gap, contact, rim)\n\n"
"collision._sample + collision._levels for C candidates at L grasp depths (see collision.py).\n"
"Reference: collision._levels_numpy; the wrapper collision._levels_c.");

static PyObject *levels(PyObject *Py_UNUSED(self), PyObject *args) {
    PyObject *o[30];
    if (!PyArg_UnpackTuple(args, "levels", 30, 30, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8],
                           &o[9], &o[10], &o[11], &o[12], &o[13], &o[14], &o[15], &o[16], &o[17], &o[18], &o[19],
                           &o[20], &o[21], &o[22], &o[23], &o[24], &o[25], &o[26], &o[27], &o[28], &o[29]))
        return NULL;
    Bufs bs = {.n = 0};
    float *work = NULL;
    Py_ssize_t W = nbytes(o[1]) / 4, H = nbytes(o[2]) / 4, C = nbytes(o[9]) / 8, S = nbytes(o[11]) / 8;
    Py_ssize_t J = nbytes(o[12]) / 8, E = nbytes(o[13]) / 8, S3 = nbytes(o[15]) / 8, P = nbytes(o[16]) / 8;
    Py_ssize_t R = nbytes(o[29]) / 8;
    if (W < 0 || H < 0 || C < 0 || S < 0 || J < 0 || E < 0 || S3 < 0 || P < 0 || R < 0) return NULL;
    Py_ssize_t L = C > 0 ? nbytes(o[17]) / 8 / C : 0;
    if (S < 3 || J < 1) {
        PyErr_SetString(PyExc_ValueError, "levels: need at least 3 samples and 1 lane");
        return NULL;
    }
    BORROW(depth, const float, o[0], H * W, 0)
    BORROW(tx, const float, o[1], W, 0)
    BORROW(ty, const float, o[2], H, 0)
    BORROW(xs, const double, o[3], W, 0)
    BORROW(ys, const double, o[4], H, 0)
    BORROW(camp, const float, o[5], 5, 0)
    BORROW(g0, const double, o[6], C * 3, 0)
    BORROW(cl, const double, o[7], C * 3, 0)
    BORROW(jaw, const double, o[8], C * 3, 0)
    BORROW(gcl, const double, o[9], C, 0)
    BORROW(a64, const double, o[10], 3, 0)
    BORROW(s, const double, o[11], S, 0)
    BORROW(pad, const double, o[12], J, 0)
    BORROW(ext, const double, o[13], E, 0)
    BORROW(palm_in, const uint8_t, o[14], S, 0)
    BORROW(sp3, const double, o[15], S3, 0)
    BORROW(pl, const double, o[16], P, 0)
    BORROW(depths, const double, o[17], C * L, 0)
    BORROW(palm_k, const double, o[18], C * L, 0)
    BORROW(live, const uint8_t, o[19], C, 0)
    BORROW(par, const double, o[20], 15, 0)
    BORROW(code, int8_t, o[21], C * L, 1)
    BORROW(first, int64_t, o[22], C, 1)
    BORROW(o_sp, double, o[23], C * L, 1)
    BORROW(o_sm, double, o[24], C * L, 1)
    BORROW(o_width, double, o[25], C * L, 1)
    BORROW(o_mid, double, o[26], C * L, 1)
    BORROW(o_gap, double, o[27], C * L, 1)
    BORROW(contact, double, o[28], C, 1)
    BORROW(rim, const double, o[29], R, 0)

    const double tol = par[0], finger_length = par[1], half_step = par[2], min_width = par[3], sw = par[4];
    const double sw06 = par[5], slope_max_depth = par[6], two_min_gap = par[7], max_opening = par[8];
    const double max_center_shift = par[9], max_gap = par[10], dpref = par[11], ft = par[12], min_gap = par[13];
    const double pm = par[14]; /* pad_margin: each pad footprint grown by it on every side */
    Cam cam = {depth, H, W, tx, ty, xs, ys, camp[0], camp[1], camp[2], camp[3], camp[4], camp[0] == camp[1]};
    const float a[3] = {(float)a64[0], (float)a64[1], (float)a64[2]};
    const Py_ssize_t i0 = S / 2;

    /* Per candidate work space: prof_lane (J, S), seen (J, S) as double, prof (S), tip (S), buf (S). */
    size_t nf = (size_t)(J * S) * 3 + (size_t)S * 3 + 8;  /* seen takes 2 floats per double */
    work = (float *)malloc(nf * sizeof(float) + sizeof(double));
    if (!work) {
        PyErr_NoMemory();
        goto fail;
    }
    double *seen = (double *)(((uintptr_t)work + 7) & ~(uintptr_t)7);
    float *prof_lane = (float *)(seen + J * S), *prof = prof_lane + J * S, *tip = prof + S, *buf = tip + S;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t c = 0; c < C; c++) {
        float g[3], cc[3], jj[3];
        for (int i = 0; i < 3; i++) {
            g[i] = (float)g0[3 * c + i];
            cc[i] = (float)cl[3 * c + i];
            jj[i] = (float)jaw[3 * c + i];
        }
        const double *clc = cl + 3 * c;
        /* Top level: pad lanes (with the seen closing coordinate) and the palm's extra lanes. */
        for (Py_ssize_t i = 0; i < S; i++) prof[i] = -INFINITY;
        for (Py_ssize_t jl = 0; jl < J; jl++) {
            for (Py_ssize_t i = 0; i < S; i++) {
                Py_ssize_t u, v;
                float z;
                float t = sample(&cam, g, cc, jj, a, (float)s[i], (float)pad[jl], 0.0f, &u, &v, &z);
                prof_lane[jl * S + i] = t;
                if (t > prof[i]) prof[i] = t;
                double sv = (double)z * ((clc[0] * xs[u] + clc[1] * ys[v]) + clc[2]) - gcl[c];
                seen[jl * S + i] = z <= 0.0f ? NAN : sv;
            }
        }
        float palm_top = -INFINITY;
        for (Py_ssize_t i = 0; i < S; i++) {
            if (!palm_in[i]) continue;
            float m = prof[i];
            for (Py_ssize_t e = 0; e < E; e++) {
                float t = sample(&cam, g, cc, jj, a, (float)s[i], (float)ext[e], 0.0f, NULL, NULL, NULL);
                if (t > m) m = t;
            }
            if (m > palm_top) palm_top = m;
        }
        int todo = live[c] != 0;
        first[c] = -1;
        contact[c] = 0.0;
        for (Py_ssize_t li = 0; li < L; li++) {
            const Py_ssize_t ix = c * L + li;
            const double d = depths[ix];
            const double level = -d + tol;
            const float lv = (float)level;
            const float palm_level = (float)((-d + finger_length) - tol);
            /* The palm's underside at this depth (5 mm grid): only whether anything rises above it. */
            int cd = palm_top > palm_level ? COLLISION : OK;
            const float kp = (float)palm_k[ix];
            for (Py_ssize_t p = 0; p < P && cd == OK; p++)
                for (Py_ssize_t i = 0; i < S3; i++)
                    if (sample(&cam, g, cc, jj, a, (float)sp3[i], (float)pl[p], kp, NULL, NULL, NULL) > palm_level) {
                        cd = COLLISION;
                        break;
                    }
#define MARK(cond, val) if (cd == OK && (cond)) cd = (val);
            MARK(!(prof[i0 - 1] > lv || prof[i0] > lv || prof[i0 + 1] > lv), NO_ANTIPODAL)
            Py_ssize_t jp = S, jm = -1;
            for (Py_ssize_t i = i0; i < S; i++)
                if (!(prof[i] > lv) && !(i + 1 < S && prof[i + 1] > lv)) { jp = i; break; }
            for (Py_ssize_t i = i0; i >= 0; i--)
                if (!(prof[i] > lv) && !(i - 1 >= 0 && prof[i - 1] > lv)) { jm = i; break; }
            MARK(jp >= S || jm < 0, TOO_WIDE)
            double sp = s[jp < S - 1 ? jp : S - 1] - half_step;
            double sm = s[jm > 0 ? jm : 0] + half_step;
            /* Contacts at the outermost seen material of the occupied run. */
            double far_p = -INFINITY, far_m = INFINITY;
            for (Py_ssize_t jl = 0; jl < J; jl++) {
                const float *pr = prof_lane + jl * S;
                const double *se = seen + jl * S;
                for (Py_ssize_t i = i0; i < jp; i++)
                    if (pr[i] > lv && isfinite(se[i]) && se[i] > far_p) far_p = se[i];
                for (Py_ssize_t i = jm + 1; i <= i0; i++)
                    if (pr[i] > lv && isfinite(se[i]) && se[i] < far_m) far_m = se[i];
            }
            if (far_p > -INFINITY && far_p < sp) sp = far_p;
            if (far_m < INFINITY && far_m > sm) sm = far_m;
            const double width = sp - sm;
            MARK(width < min_width, NO_ANTIPODAL)
            int sloped = 0;
            float med;
            if (window_median(prof, s, S, sp + sw06, sp + sw, buf, &med) && (double)med > level - sw) sloped = 1;
            if (window_median(prof, s, S, sm - sw, sm - sw06, buf, &med) && (double)med > level - sw) sloped = 1;
            MARK(d <= slope_max_depth && sloped, SLOPED)
            const double mid = 0.5 * (sp + sm);
            MARK(width + two_min_gap > max_opening || fabs(mid) > max_center_shift, TOO_WIDE)
            const double room = (max_opening - width) / 2.0;
            double gap = NAN;
            if (todo && cd == OK) {
                /* Pads: the widest free gap of (max_gap, preferred, min_gap), against the top and the
                 * fingertip projections at this depth. */
                const float kf = (float)d, lim = (float)(-d);
                const double gs[3] = {max_gap < room ? max_gap : room, dpref < room ? dpref : room, min_gap};
                /* Whether sample i is blocked (the top or a pad lane above the fingertip level; the rim lanes
                 * beyond the pads' side edges at the top and at the fingertip), sampled lazily: tip[i] < 0 is
                 * not yet known. The widest gap is tried first and is usually free, so most of the narrower
                 * gaps' windows are never sampled. */
                for (Py_ssize_t i = 0; i < S; i++) tip[i] = -1.0f;
                for (int k = 0; k < 3 && isnan(gap); k++) {
                    const double lo_p = sp + gs[k], lo_m = sm - gs[k];
                    const double a_p = lo_p - pm, b_p = (lo_p + ft) + pm, a_m = (lo_m - ft) - pm, b_m = lo_m + pm;
                    int free_ = 1;
                    for (Py_ssize_t i = 0; i < S && free_; i++) {
                        const double si = s[i];
                        if (!((si >= a_p && si <= b_p) || (si >= a_m && si <= b_m))) continue;
                        if (tip[i] < 0.0f) {
                            int blocked = prof[i] > lim;
                            for (Py_ssize_t jl = 0; jl < J && !blocked; jl++)
                                blocked = sample(&cam, g, cc, jj, a, (float)si, (float)pad[jl], kf, NULL, NULL, NULL) > lim;
                            for (Py_ssize_t r = 0; r < R && !blocked; r++)
                                blocked =
                                    sample(&cam, g, cc, jj, a, (float)si, (float)rim[r], 0.0f, NULL, NULL, NULL) > lim ||
                                    sample(&cam, g, cc, jj, a, (float)si, (float)rim[r], kf, NULL, NULL, NULL) > lim;
                            tip[i] = (float)blocked;
                        }
                        if (tip[i] != 0.0f) free_ = 0;
                    }
                    if (free_) gap = gs[k];
                }
                if (isnan(gap)) cd = COLLISION;
                else {
                    first[c] = li;
                    todo = 0;
                    /* Contact: lanes in which the object reaches within 3 mm of both contacts. */
                    int both = 0;
                    for (Py_ssize_t jl = 0; jl < J; jl++) {
                        const float *pr = prof_lane + jl * S;
                        int np_ = 0, nm_ = 0;
                        for (Py_ssize_t i = 0; i < S; i++) {
                            if (!(pr[i] > lv)) continue;
                            if (s[i] > sp - 0.003 && s[i] < sp) np_ = 1;
                            if (s[i] < sm + 0.003 && s[i] > sm) nm_ = 1;
                        }
                        both += np_ && nm_;
                    }
                    contact[c] = (double)both / (double)J;
                }
            }
#undef MARK
            code[ix] = (int8_t)cd;
            o_sp[ix] = sp;
            o_sm[ix] = sm;
            o_width[ix] = width;
            o_mid[ix] = mid;
            o_gap[ix] = gap;
        }
    }
    Py_END_ALLOW_THREADS
    free(work);
    release(&bs);
    Py_RETURN_NONE;
fail:
    free(work);
    release(&bs);
    return NULL;
}


/* support_as_plane(z, rx, ry, nx, ny, nz, offset, x0, y0, x1, y1, tol, out, h, w) -> changed:
 * out (a copy of z) with every pixel of the box [y0, y1) x [x0, x1) where z > 0, 0 < z * nr + offset < tol
 * and nr < 0 (nr = nx * rx[u] + ny * ry[v] + nz, the plane normal along the pixel's ray) set to
 * (float)(-offset / nr), the plane's depth along the ray; returns how many pixels changed. The same float64
 * operations in the same order as the reference (no contraction: -ffp-contract=off).
 * Reference: collision._support_as_plane_numpy; the wrapper collision._support_as_plane_c. */
static PyObject *support_as_plane(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer zb, rxb, ryb, ob;
    double nx, ny, nz, offset, tol;
    Py_ssize_t x0, y0, x1, y1, h, w;
    if (!PyArg_ParseTuple(args, "y*y*y*dddd" "nnnn" "dw*nn", &zb, &rxb, &ryb, &nx, &ny, &nz, &offset, &x0, &y0, &x1,
                          &y1, &tol, &ob, &h, &w))
        return NULL;
    Py_ssize_t changed = 0;
    if (h < 1 || w < 1 || x0 < 0 || y0 < 0 || x1 > w || y1 > h || check_len(&zb, h * w * 4, "z") < 0 ||
        check_len(&ob, h * w * 4, "out") < 0 || check_len(&rxb, w * 8, "rx") < 0 || check_len(&ryb, h * 8, "ry") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "support_as_plane: bad size");
        goto done;
    }
    {
        const float *z = (const float *)zb.buf;
        const double *rx = (const double *)rxb.buf, *ry = (const double *)ryb.buf;
        float *out = (float *)ob.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t v = y0; v < y1; v++) {
            const double byv = ny * ry[v];
            for (Py_ssize_t u = x0; u < x1; u++) {
                const double nr = nx * rx[u] + byv + nz;
                const float zi = z[v * w + u];
                const double hh = (double)zi * nr + offset;
                /* Branch-free: the support's noise makes hh > 0 a coin toss per pixel, and mispredicted
                 * branches cost more than computing every pixel's plane depth. */
                const uint32_t sel = (uint32_t)((zi > 0.0f) & (hh > 0.0) & (hh < tol) & (nr < 0.0));
                const float t = (float)(-offset / nr);
                uint32_t tb, zb32;
                memcpy(&tb, &t, 4);
                memcpy(&zb32, &zi, 4);
                const uint32_t m = 0u - sel; /* all ones where selected: a bitwise select, no branch */
                const uint32_t ob32 = (tb & m) | (zb32 & ~m);
                memcpy(&out[v * w + u], &ob32, 4);
                changed += (Py_ssize_t)sel;
            }
        }
        Py_END_ALLOW_THREADS
    }
done:
    PyBuffer_Release(&zb);
    PyBuffer_Release(&rxb);
    PyBuffer_Release(&ryb);
    PyBuffer_Release(&ob);
    if (PyErr_Occurred())
        return NULL;
    return PyLong_FromSsize_t(changed);
}

PyMethodDef graspalign_collision_methods[] = {{"levels", levels, METH_VARARGS, levels_doc},
                                                {"support_as_plane", support_as_plane, METH_VARARGS, NULL},
                                                {NULL, NULL, 0, NULL}};
