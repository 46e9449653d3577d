/* Kernel of graspalign.tbeam: the double T-beam placements of a polygon (place_tbeams after its
 * configuration), from the vertices, normals and edge lengths to the kept placements and the missed ones.
 * Reference: tbeam._place_numpy; the wrapper tbeam._place_c. */
#include "kernels.h"

/* CPython's math.atan2 (m_atan2 in mathmodule.c): its special cases, then the C library's atan2. */
static double py_atan2(double y, double x)
{
    if (isnan(x) || isnan(y))
        return Py_NAN;
    if (isinf(y)) {
        if (isinf(x))
            return copysign(copysign(1.0, x) == 1.0 ? 0.25 * Py_MATH_PI : 0.75 * Py_MATH_PI, y);
        return copysign(0.5 * Py_MATH_PI, y);
    }
    if (isinf(x) || y == 0.0)
        return copysign(copysign(1.0, x) == 1.0 ? 0.0 : Py_MATH_PI, y);
    return atan2(y, x);
}

/* Python's float a % b (and numpy's remainder) for b != 0: fmod moved to b's sign, a zero with b's sign. */
static double py_mod(double a, double b)
{
    double mod = fmod(a, b);
    if (mod) {
        if ((b < 0) != (mod < 0))
            mod += b;
    } else
        mod = copysign(0.0, b);
    return mod;
}

/* One row of np.einsum("ij,ij->i", a, b) for two columns: (0 + a0 b0) + a1 b1. */
static inline double dot2(double a0, double a1, double b0, double b1) { return (0.0 + a0 * b0) + a1 * b1; }

/* One ray of tbeam._exits: the nearest exit distance t (inf: none) from (ox, oy) along (dx, dy) through an
 * edge (vertex e to e + 1) whose outward normal faces the ray, skipping edge skip (-1: none), and its edge
 * in *jout (np.argmin: the first of the smallest, 0 when there is none). */
static double ray_exit(const double *v, const double *nrm, Py_ssize_t n, double ox, double oy, double dx, double dy,
                       Py_ssize_t skip, Py_ssize_t *jout)
{
    double best = INFINITY;
    Py_ssize_t bj = 0;
    for (Py_ssize_t e = 0; e < n; e++) {
        /* The reference's tests, the cheap ones first (each value is computed as there, only fewer). */
        if (e == skip || !(dx * nrm[2 * e] + dy * nrm[2 * e + 1] > 0))
            continue;
        Py_ssize_t f = e + 1 == n ? 0 : e + 1;
        double ex = v[2 * f] - v[2 * e], ey = v[2 * f + 1] - v[2 * e + 1];
        double den = dx * ey - dy * ex;
        if (!(fabs(den) > 1e-12))
            continue;
        double wx = v[2 * e] - ox, wy = v[2 * e + 1] - oy;
        double t = (wx * ey - wy * ex) / den;
        if (!(t > 1e-6 && t < best))
            continue;
        double s = (wx * dy - wy * dx) / den;
        if (s >= -1e-9 && s <= 1 + 1e-9) {
            best = t;
            bj = e;
        }
    }
    *jout = bj;
    return best;
}

static int all_finite(const double *a, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++)
        if (!isfinite(a[i]))
            return 0;
    return 1;
}

enum { SRC_EDGE = 0, SRC_VERTEX = 1, SRC_SWEEP = 2 };

/* tbeam_place(vertices, normals, lengths, n, fractions, nf, min_edge_px, cos_max, sweep_angles, sweep_dirs, ns,
 *             dedupe_px, dedupe_tol, vertex_anti, cen, dirs, wid, anti, src, morig, mang, cap) -> (k, m) | None:
 * tbeam._place_numpy for the C-ordered float64 (n >= 3, 2) vertices and normals, (n,) lengths, (nf,)
 * fractions and (ns, 2) sweep directions with their (ns,) angles: the k kept placements, most antipodal first,
 * into cen (cap, 2), dirs (cap, 2, canonical), wid, anti (cap,) and src (cap,) int8, and the m missed ones into
 * morig (cap, 2) and mang (cap,); cap >= max(nf, 1) n + ns. None (nothing written) when an input is not
 * finite: the reference then runs (its NaN orderings are numpy's and Python's sort's). */
static PyObject *tbeam_place(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer bv, bn, bl, bf, ba, bd, bcen, bdir, bwid, banti, bsrc, bmo, bma;
    Py_ssize_t n, nf, ns, cap;
    double min_edge, cos_max, dedupe_px, dedupe_tol, vanti;
    if (!PyArg_ParseTuple(args, "y*y*y*ny*nddy*y*ndddw*w*w*w*w*w*w*n", &bv, &bn, &bl, &n, &bf, &nf, &min_edge,
                          &cos_max, &ba, &bd, &ns, &dedupe_px, &dedupe_tol, &vanti, &bcen, &bdir, &bwid, &banti, &bsrc,
                          &bmo, &bma, &cap))
        return NULL;
    Py_buffer *bufs[] = {&bv, &bn, &bl, &bf, &ba, &bd, &bcen, &bdir, &bwid, &banti, &bsrc, &bmo, &bma};
    PyObject *ret = NULL;
    double *work = NULL;
    Py_ssize_t *iwork = NULL;
    unsigned char *cwork = NULL;
    if (n < 3 || nf < 0 || ns < 0 || cap < (nf > 1 ? nf : 1) * n + ns || check_len(&bv, n * 16, "vertices") < 0
        || check_len(&bn, n * 16, "normals") < 0 || check_len(&bl, n * 8, "lengths") < 0
        || check_len(&bf, nf * 8, "fractions") < 0 || check_len(&ba, ns * 8, "sweep_angles") < 0
        || check_len(&bd, ns * 16, "sweep_dirs") < 0 || check_len(&bcen, cap * 16, "cen") < 0
        || check_len(&bdir, cap * 16, "dirs") < 0 || check_len(&bwid, cap * 8, "wid") < 0
        || check_len(&banti, cap * 8, "anti") < 0 || check_len(&bsrc, cap, "src") < 0
        || check_len(&bmo, cap * 16, "morig") < 0 || check_len(&bma, cap * 8, "mang") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "tbeam_place: bad size");
        goto done;
    }
    const double *v = (const double *)bv.buf, *nrm = (const double *)bn.buf, *len = (const double *)bl.buf;
    const double *fr = (const double *)bf.buf, *sang = (const double *)ba.buf, *sd = (const double *)bd.buf;
    if (!(all_finite(v, 2 * n) && all_finite(nrm, 2 * n) && all_finite(fr, nf) && all_finite(sd, 2 * ns)
          && isfinite(vanti))) {
        ret = Py_None;
        Py_INCREF(ret);
        goto done;
    }
    Py_ssize_t p_cnt = 0;
    for (Py_ssize_t e = 0; e < n; e++)
        p_cnt += len[e] >= min_edge ? nf : 1;
    const Py_ssize_t c_cnt = p_cnt + ns; /* at most this many candidates */
    /* per placement: origin, inward, bisector (2 each), t, antipodality; per candidate: centre, direction
     * (2 each), width, antipodality, angle */
    work = (double *)PyMem_RawMalloc(((size_t)p_cnt * 8 + (size_t)c_cnt * 7 + 1) * sizeof(double));
    iwork = (Py_ssize_t *)PyMem_RawMalloc(((size_t)p_cnt * 2 + (size_t)c_cnt + 1) * sizeof(Py_ssize_t));
    cwork = (unsigned char *)PyMem_RawMalloc((size_t)p_cnt + 2 * (size_t)c_cnt + 1);
    if (!work || !iwork || !cwork) {
        PyErr_NoMemory();
        goto done;
    }
    Py_ssize_t k_out = 0, m_out = 0;
    {
        double *org = work, *inw = org + 2 * p_cnt, *bis = inw + 2 * p_cnt, *tp = bis + 2 * p_cnt;
        double *ap = tp + p_cnt;
        double *ccen = ap + p_cnt, *cdir = ccen + 2 * c_cnt, *cwid = cdir + 2 * c_cnt, *canti = cwid + c_cnt;
        double *cang = canti + c_cnt;
        Py_ssize_t *eidx = iwork, *jidx = eidx + p_cnt, *order = jidx + p_cnt;
        unsigned char *state = cwork, *csrc = state + p_cnt, *taken = csrc + c_cnt; /* state: 0 miss, 1 edge, 2 vertex */
        double *ocen = (double *)bcen.buf, *odir = (double *)bdir.buf, *owid = (double *)bwid.buf;
        double *oanti = (double *)banti.buf, *omo = (double *)bmo.buf, *oma = (double *)bma.buf;
        int8_t *osrc = (int8_t *)bsrc.buf;
        Py_BEGIN_ALLOW_THREADS
        /* Placements: every fraction on long edges, the centre on short ones. */
        Py_ssize_t p = 0;
        for (Py_ssize_t e = 0; e < n; e++)
            if (len[e] >= min_edge)
                for (Py_ssize_t q = 0; q < nf; q++, p++) {
                    eidx[p] = e;
                    tp[p] = fr[q]; /* the fraction, until t replaces it */
                }
        for (Py_ssize_t e = 0; e < n; e++)
            if (!(len[e] >= min_edge)) {
                eidx[p] = e;
                tp[p++] = 0.5;
            }
        for (p = 0; p < p_cnt; p++) {
            Py_ssize_t e = eidx[p], f = e + 1 == n ? 0 : e + 1;
            double ix = -nrm[2 * e], iy = -nrm[2 * e + 1], fi = tp[p];
            inw[2 * p] = ix;
            inw[2 * p + 1] = iy;
            org[2 * p] = (v[2 * e] + fi * (v[2 * f] - v[2 * e])) + 1e-3 * ix;
            org[2 * p + 1] = (v[2 * e + 1] + fi * (v[2 * f + 1] - v[2 * e + 1])) + 1e-3 * iy;
            Py_ssize_t j;
            double t = ray_exit(v, nrm, n, org[2 * p], org[2 * p + 1], ix, iy, e, &j);
            tp[p] = t;
            jidx[p] = j;
            int hit = isfinite(t);
            double cos_j = hit ? dot2(nrm[2 * j], nrm[2 * j + 1], ix, iy) : -1.0;
            int good = hit && cos_j >= cos_max;
            /* Close along the bisector of both edges' normals. */
            double dx = nrm[2 * j] - nrm[2 * e], dy = nrm[2 * j + 1] - nrm[2 * e + 1];
            double dn = sqrt(dx * dx + dy * dy);
            dn = dn < 1e-12 ? 1e-12 : dn; /* np.maximum(., 1e-12), NaN kept */
            dx = dx / dn;
            dy = dy / dn;
            bis[2 * p] = dx;
            bis[2 * p + 1] = dy;
            double a1 = dot2(-nrm[2 * e], -nrm[2 * e + 1], dx, dy), a2 = dot2(nrm[2 * j], nrm[2 * j + 1], dx, dy);
            ap[p] = a1 <= a2 ? a1 : a2; /* neither is NaN nor -0 */
            state[p] = good ? 1 : 0;
            if (hit && !good) {
                /* Face-vertex placement: the exit point next to a vertex whose two edges both face the ray. */
                double ex = org[2 * p] + t * ix, ey = org[2 * p + 1] + t * iy;
                Py_ssize_t kv = 0;
                double best = 0.0;
                for (Py_ssize_t q = 0; q < n; q++) {
                    double ddx = ex - v[2 * q], ddy = ey - v[2 * q + 1];
                    double dq = sqrt(ddx * ddx + ddy * ddy);
                    if (q == 0 || !(dq >= best)) { /* np.argmin: the first smallest, or the first NaN */
                        best = dq;
                        kv = q;
                        if (isnan(dq))
                            break;
                    }
                }
                double lim = 0.08 * t;
                lim = lim > 3.0 ? lim : 3.0;
                Py_ssize_t km = kv == 0 ? n - 1 : kv - 1;
                if (best <= lim && dot2(nrm[2 * km], nrm[2 * km + 1], ix, iy) > 0.2
                    && dot2(nrm[2 * kv], nrm[2 * kv + 1], ix, iy) > 0.2)
                    state[p] = 2;
            }
        }
        /* Candidates: edge placements, face-vertex placements, sweep; misses: placements, then sweep. */
        Py_ssize_t c = 0;
        for (p = 0; p < p_cnt; p++)
            if (state[p] == 1) {
                double h = 0.5 * tp[p];
                ccen[2 * c] = org[2 * p] + h * inw[2 * p];
                ccen[2 * c + 1] = org[2 * p + 1] + h * inw[2 * p + 1];
                cdir[2 * c] = bis[2 * p];
                cdir[2 * c + 1] = bis[2 * p + 1];
                cwid[c] = tp[p];
                canti[c] = ap[p];
                csrc[c++] = SRC_EDGE;
            }
        for (p = 0; p < p_cnt; p++)
            if (state[p] == 2) {
                double h = 0.5 * tp[p];
                ccen[2 * c] = org[2 * p] + h * inw[2 * p];
                ccen[2 * c + 1] = org[2 * p + 1] + h * inw[2 * p + 1];
                cdir[2 * c] = inw[2 * p];
                cdir[2 * c + 1] = inw[2 * p + 1];
                cwid[c] = tp[p];
                canti[c] = vanti;
                csrc[c++] = SRC_VERTEX;
            }
            else if (state[p] == 0) {
                omo[2 * m_out] = org[2 * p];
                omo[2 * m_out + 1] = org[2 * p + 1];
                oma[m_out++] = py_atan2(inw[2 * p + 1], inw[2 * p]);
            }
        if (ns > 0) {
            double sx = 0.0, sy = 0.0; /* v.mean(axis=0): row by row from 0 */
            for (Py_ssize_t i = 0; i < n; i++) {
                sx += v[2 * i];
                sy += v[2 * i + 1];
            }
            const double cx = sx / (double)n, cy = sy / (double)n;
            for (Py_ssize_t k = 0; k < ns; k++) {
                double dx = sd[2 * k], dy = sd[2 * k + 1];
                Py_ssize_t j1, j2;
                double t1 = ray_exit(v, nrm, n, cx, cy, dx, dy, -1, &j1);
                double t2 = ray_exit(v, nrm, n, cx, cy, -dx, -dy, -1, &j2);
                if (!(isfinite(t1) && isfinite(t2)))
                    continue;
                double a1 = dot2(nrm[2 * j1], nrm[2 * j1 + 1], dx, dy);
                double a2 = dot2(-nrm[2 * j2], -nrm[2 * j2 + 1], dx, dy);
                double a = a1 <= a2 ? a1 : a2;
                if (a < cos_max) {
                    omo[2 * m_out] = cx;
                    omo[2 * m_out + 1] = cy;
                    oma[m_out++] = sang[k];
                } else if (a >= cos_max) {
                    double h = 0.5 * (t1 - t2);
                    ccen[2 * c] = cx + h * dx;
                    ccen[2 * c + 1] = cy + h * dy;
                    cdir[2 * c] = dx;
                    cdir[2 * c + 1] = dy;
                    cwid[c] = t1 + t2;
                    canti[c] = a;
                    csrc[c++] = SRC_SWEEP;
                }
            }
        }
        /* tbeam._dedupe: most antipodal first (a stable sort by -antipodality), each kept placement drops the
         * later ones nearer than dedupe_px in centre and dedupe_tol in closing line (modulo pi). */
        for (Py_ssize_t i = 0; i < c; i++) {
            Py_ssize_t x = i, q = i;
            double key = -canti[x];
            while (q > 0 && key < -canti[order[q - 1]]) {
                order[q] = order[q - 1];
                q--;
            }
            order[q] = x;
        }
        for (Py_ssize_t r = 0; r < c; r++) {
            Py_ssize_t o = order[r];
            cang[r] = py_mod(py_atan2(cdir[2 * o + 1], cdir[2 * o]), Py_MATH_PI);
            taken[r] = 0;
        }
        for (Py_ssize_t r = 0; r < c; r++) {
            if (taken[r])
                continue;
            Py_ssize_t o = order[r];
            for (Py_ssize_t q = r + 1; q < c; q++) {
                if (taken[q])
                    continue;
                Py_ssize_t w = order[q];
                double dx = ccen[2 * w] - ccen[2 * o], dy = ccen[2 * w + 1] - ccen[2 * o + 1];
                if (!(sqrt(dx * dx + dy * dy) < dedupe_px))
                    continue; /* (the angle only where the centres are near: fmod is slow) */
                double dang = fabs(py_mod((cang[q] - cang[r]) + Py_MATH_PI / 2, Py_MATH_PI) - Py_MATH_PI / 2);
                if (dang < dedupe_tol)
                    taken[q] = 1;
            }
            /* The closing direction canonical: du > 0, or du == 0 and dv >= 0. */
            double dx = cdir[2 * o], dy = cdir[2 * o + 1];
            if (dx < 0 || (dx == 0 && dy < 0)) {
                dx = -dx;
                dy = -dy;
            }
            ocen[2 * k_out] = ccen[2 * o];
            ocen[2 * k_out + 1] = ccen[2 * o + 1];
            odir[2 * k_out] = dx;
            odir[2 * k_out + 1] = dy;
            owid[k_out] = cwid[o];
            oanti[k_out] = canti[o];
            osrc[k_out++] = (int8_t)csrc[o];
        }
        Py_END_ALLOW_THREADS
    }
    ret = Py_BuildValue("(nn)", k_out, m_out);
done:
    PyMem_RawFree(work);
    PyMem_RawFree(iwork);
    PyMem_RawFree(cwork);
    for (size_t i = 0; i < sizeof bufs / sizeof bufs[0]; i++)
        PyBuffer_Release(bufs[i]);
    return ret;
}

PyMethodDef graspalign_tbeam_methods[] = {
    {"tbeam_place", tbeam_place, METH_VARARGS, "tbeam_place(...) -> (kept, missed) | None: tbeam._place."},
    {NULL, NULL, 0, NULL},
};
