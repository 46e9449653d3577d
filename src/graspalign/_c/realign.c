/* Kernels of graspalign.realign: the flat-top edge-window realignment's window test (edge_window_counts).
 * Each kernel's comment names its numpy reference. */
#include "kernels.h"

/* side_windows(z, comp, w, x0, y0, bw, bh, xs, ys, planes, k, thr, u0, v0, u1, v1, r, au, av, near, need, sat)
 * -> bool: realign.edge_window_counts' test of its edge windows, without the (bh, bw) count image. The side mask
 * of _new_side_counts (z > 0, comp, |z (n0 xs[j] + (n1 ys[i] + n2)) - nc| >= thr for each of the k planes,
 * float64 (k, 4) rows n0, n1, n2, nc; none inside the image window [v0, v1) x [u0, u1)) goes into the int32
 * (bh + 1, bw + 1) summed-area table sat (sat[i][j]: the side pixels in box rows < i and columns < j), whose
 * window sums are _new_side_counts' counts (windows clipped to the box).
 * True when some comp pixel of the box at least near from (au, av) along a row or a column has at least need
 * side pixels in its (2 r + 1)^2 window.
 * Reference: realign._side_windows_numpy; the wrapper realign._side_windows_c. */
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

PyMethodDef graspalign_realign_methods[] = {
    {"side_windows", side_windows, METH_VARARGS, "side_windows(...) -> bool: the edge windows' side-pixel test."},
    {NULL, NULL, 0, NULL},
};
