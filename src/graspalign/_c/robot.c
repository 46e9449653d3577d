/* Kernels of graspalign.robot: the UR arm's closed-form inverse kinematics, all 8 branches of each pose
 * (ik_branches) and the solutions within the joint limits without duplicates (ik_solutions). Each kernel's
 * comment names its numpy reference; the values are the reference's, its operations in its order, with the C
 * library's sin, cos, acos, atan2 and hypot: numpy's float64 ones on most machines, where
 * tests/test_kernel_registry.py (probing with trig_probe below) compares the bits; elsewhere it compares values. */
#include "kernels.h"

#define GA_TWO_PI (2.0 * GA_PI)

typedef struct {
    double d1, a2, a3, d4, d5, d6;
} Dh;

/* robot._wrap1: x - 2 pi (x > pi) + 2 pi (x <= -pi), the products and sums as numpy forms them (so -0.0 becomes
 * +0.0 as there). */
static inline double wrap1(double x) { return x - GA_TWO_PI * (double)(x > GA_PI) + GA_TWO_PI * (double)(x <= -GA_PI); }

/* np.clip(x, -1.0, 1.0) (NaN stays NaN). */
static inline double clip1(double x) { return x < -1.0 ? -1.0 : (x > 1.0 ? 1.0 : x); }

/* The verification of robot._ik_branches_numpy: the branch is ok when every entry of the top three rows of
 * robot._fk_trig is within tol of T's (its running np.maximum, then "<= tol": NaN anywhere fails both). The
 * rotation (fk_rotation) does not depend on q2 and q3, so it is tested once per shoulder and wrist branch; the
 * translation (fk_position) needs cos q2, sin q2. */
static inline void fk_rotation(double c1, double s1, double c234, double s234, double c5, double s5, double c6,
                               double s6, double R[9])
{
    double r46[3][2] = {{c5 * c6, -c5 * s6}, {s5 * c6, -s5 * s6}, {-s6, -c6}};
    double r16[3][3];
    for (int j = 0; j < 2; j++) {
        r16[0][j] = c234 * r46[0][j] + s234 * r46[2][j];
        r16[1][j] = s234 * r46[0][j] - c234 * r46[2][j];
    }
    r16[0][2] = -c234 * s5;
    r16[1][2] = -s234 * s5;
    r16[2][0] = r46[1][0];
    r16[2][1] = r46[1][1];
    r16[2][2] = c5;
    for (int j = 0; j < 3; j++) {
        R[j] = c1 * r16[0][j] + s1 * r16[2][j];
        R[3 + j] = s1 * r16[0][j] - c1 * r16[2][j];
        R[6 + j] = r16[1][j];
    }
}

static inline void fk_position(const Dh *dh, double c1, double s1, double c2, double s2, double cc3, double s3,
                               double c234, double s234, double c5, double s5, double p[3])
{
    double c23 = c2 * cc3 - s2 * s3, s23 = s2 * cc3 + c2 * s3;
    double x = dh->a2 * c2 + dh->a3 * c23;
    double y = dh->a2 * s2 + dh->a3 * s23;
    double p46x = -dh->d6 * s5, p46y = dh->d6 * c5;
    double p16[3] = {x + c234 * p46x + s234 * dh->d5, y + s234 * p46x - c234 * dh->d5, dh->d4 + p46y};
    p[0] = c1 * p16[0] + s1 * p16[2];
    p[1] = s1 * p16[0] - c1 * p16[2];
    p[2] = dh->d1 + p16[1];
}

/* Whether the entries v[k] (k < n, row k / cols of T at T[4 (k / cols) + k % cols + col0]) are all within tol
 * of T's: 1 or 0 where certain although v is off the exact values by up to slack, else -1 (undecided, or
 * NaN). With slack 0, 1 is the reference's "<= tol" for these entries. */
static inline int decided(const double *v, int n, int cols, int col0, const double *T, double tol, double slack)
{
    int certain = 1;
    for (int k = 0; k < n; k++) {
        double e = fabs(v[k] - T[4 * (k / cols) + k % cols + col0]);
        if (e > tol + slack)
            return 0;
        if (!(e <= tol - slack))
            certain = 0;
    }
    return certain ? 1 : -1;
}

/* Branch b's six angles NaN and not ok: np.where(exists, q, np.nan) where the branch does not exist. */
static inline void no_branch(double *q, unsigned char *ok, int b)
{
    for (int k = 0; k < 6; k++)
        q[6 * b + k] = NAN;
    ok[b] = 0;
}

/* The 8 branches of one pose T (4, 4) row-major into q (8, 6) and ok (8): robot._ik_branches_numpy for one
 * pose, branch index 4 i1 + 2 i5 + i3 (shoulder, wrist, elbow). The second wrist and elbow branches negate an
 * angle: the C library's sin and atan2 are odd and cos even (exactly), so their values are the first branch's
 * with the sign changed. Branches that do not exist are not computed (their result is NaN and not ok either
 * way).
 * The verification's exact values need hypot(col0x, col0y) and cos q2, sin q2, with q2 = atan2(y, x) -+
 * atan2(Y, X) (wrapped): col0 / sqrt(col0 . col0), (x, y) / |(x, y)| and (X, +-Y) / |(X, Y)| give them to ~1e-14
 * without those calls. Where the entries from these estimates are further than slack (1e-11 times the arm's
 * size: a thousand times their error) from tol, the exact comparison must come out the same; only the rest
 * (almost never) takes the exact values. */
static void ik_pose(const Dh *dh, const double *T, double tol, double *q, unsigned char *ok)
{
    const double px = T[3], py = T[7], pz = T[11];
    const double xs[3] = {T[0], T[4], T[8]}, ys[3] = {T[1], T[5], T[9]}, zs[3] = {T[2], T[6], T[10]};
    const double wx = px - dh->d6 * zs[0], wy = py - dh->d6 * zs[1];
    const double r = hypot(wx, wy);
    const double c = dh->d4 / r;
    if (!((r > 0) & (c <= 1.0 + 1e-12))) {
        for (int b = 0; b < 8; b++)
            no_branch(q, ok, b);
        return;
    }
    const double slack = 1e-11 * (1.0 + fabs(dh->d1) + fabs(dh->a2) + fabs(dh->a3) + fabs(dh->d4) + fabs(dh->d5)
                                  + fabs(dh->d6));
    const double phi = acos(clip1(c));
    const double psi = atan2(wy, wx);
    const double half_pi = GA_PI / 2;
    for (int i1 = 0; i1 < 2; i1++) {
        const double q1 = wrap1(i1 == 0 ? psi + phi + half_pi : psi - phi + half_pi);
        const double s1 = sin(q1), c1 = cos(q1);
        const double c5 = (px * s1 - py * c1 - dh->d4) / dh->d6;
        if (!(fabs(c5) <= 1.0 + 1e-12)) {
            for (int b = 4 * i1; b < 4 * i1 + 4; b++)
                no_branch(q, ok, b);
            continue;
        }
        const double a5 = acos(clip1(c5));
        const double sa5 = sin(a5), cq5 = cos(a5);
        for (int i5 = 0; i5 < 2; i5++) {
            const double q5 = i5 == 0 ? a5 : -a5, s5 = i5 == 0 ? sa5 : -sa5;
            const double sg = s5 >= 0 ? 1.0 : -1.0;
            const double num_y = (-ys[0] * s1 + ys[1] * c1) * sg;
            const double num_x = (xs[0] * s1 - xs[1] * c1) * sg;
            const double q6 = fabs(s5) < 1e-10 ? 0.0 : atan2(num_y, num_x);
            const double s6 = sin(q6), c6 = cos(q6);
            const double p4x = px + dh->d5 * (s6 * xs[0] + c6 * ys[0]) - dh->d6 * zs[0];
            const double p4y = py + dh->d5 * (s6 * xs[1] + c6 * ys[1]) - dh->d6 * zs[1];
            const double p4z = pz + dh->d5 * (s6 * xs[2] + c6 * ys[2]) - dh->d6 * zs[2];
            const double x = c1 * p4x + s1 * p4y;
            const double y = p4z - dh->d1;
            const double c3 = (x * x + y * y - dh->a2 * dh->a2 - dh->a3 * dh->a3) / (2.0 * dh->a2 * dh->a3);
            const int b0 = 4 * i1 + 2 * i5;
            if (!(fabs(c3) <= 1.0 + 1e-12)) {
                no_branch(q, ok, b0);
                no_branch(q, ok, b0 + 1);
                continue;
            }
            const double vx = cq5 * c6 * xs[0] - cq5 * s6 * ys[0] - s5 * zs[0];
            const double vy = cq5 * c6 * xs[1] - cq5 * s6 * ys[1] - s5 * zs[1];
            const double vz = cq5 * c6 * xs[2] - cq5 * s6 * ys[2] - s5 * zs[2];
            const double col0x = c1 * vx + s1 * vy, col0y = vz;
            const double a3c = acos(clip1(c3));
            const double sa3 = sin(a3c), cc3 = cos(a3c);
            const double eX = dh->a2 + dh->a3 * cc3, eY = dh->a3 * sa3;
            const double at_yx = atan2(y, x), at_col = atan2(col0y, col0x), at_elbow = atan2(eY, eX);
            const double hh = col0x * col0x + col0y * col0y, rr = x * x + y * y, ee = eX * eX + eY * eY;
            /* no underflow or overflow in the estimates (NaN: none) */
            const int estimate = hh > 1e-100 && rr > 1e-100 && ee > 1e-100 && hh < 1e100 && rr < 1e100 && ee < 1e100;
            const double hs = estimate ? sqrt(hh) : 1.0, ra = estimate ? sqrt(rr) : 1.0, re = estimate ? sqrt(ee) : 1.0;
            const double ec234 = col0x / hs, es234 = col0y / hs, cA = x / ra, sA = y / ra, cB = eX / re, sB0 = eY / re;
            double c234 = 0.0, s234 = 0.0, R[9];
            int exact234 = 0, rot = -1;
            if (estimate) {
                fk_rotation(c1, s1, ec234, es234, cq5, s5, c6, s6, R);
                rot = decided(R, 9, 3, 0, T, tol, slack);
            }
            if (rot < 0) {
                const double h = hypot(col0x, col0y);
                c234 = col0x / h;
                s234 = col0y / h;
                exact234 = 1;
                fk_rotation(c1, s1, c234, s234, cq5, s5, c6, s6, R);
                rot = decided(R, 9, 3, 0, T, tol, 0.0) == 1;
            }
            for (int i3 = 0; i3 < 2; i3++) {
                const double q3 = i3 == 0 ? a3c : -a3c, s3 = i3 == 0 ? sa3 : -sa3;
                const double q2 = wrap1(at_yx - (i3 == 0 ? at_elbow : -at_elbow));
                const double ang = wrap1(wrap1(at_col - q2 - q3));
                const int b = b0 + i3;
                double *qb = q + 6 * b;
                qb[0] = q1;
                qb[1] = q2;
                qb[2] = q3;
                qb[3] = ang;
                qb[4] = q5;
                qb[5] = q6;
                int pos = 0;
                if (rot) {
                    double p[3];
                    pos = -1;
                    if (estimate) {
                        const double sB = i3 == 0 ? sB0 : -sB0;
                        fk_position(dh, c1, s1, cA * cB + sA * sB, sA * cB - cA * sB, cc3, s3, ec234, es234, cq5, s5,
                                    p);
                        pos = decided(p, 3, 1, 3, T, tol, slack);
                    }
                    if (pos < 0) {
                        if (!exact234) {
                            const double h = hypot(col0x, col0y);
                            c234 = col0x / h;
                            s234 = col0y / h;
                            exact234 = 1;
                        }
                        fk_position(dh, c1, s1, cos(q2), sin(q2), cc3, s3, c234, s234, cq5, s5, p);
                        pos = decided(p, 3, 1, 3, T, tol, 0.0) == 1;
                    }
                }
                ok[b] = (unsigned char)pos;
            }
        }
    }
}

/* Pose by pose: the branches ok (8) of q (8, 6), each angle shifted by +2 pi, else -2 pi, into [lo, hi] where it
 * lies outside, those whose six angles fit, without the rows within tol in every angle of an earlier kept row,
 * into out (k, 6); returns k. robot._solutions_numpy for one pose (robot._within_limits on np.where(ok, q, 0),
 * then robot._unique_rows). */
static int select_pose(const double *q, const unsigned char *ok, const double *lo, const double *hi, double tol,
                       double *out)
{
    int k = 0;
    for (int b = 0; b < 8; b++) {
        if (!ok[b])
            continue;
        const double *qr = q + 6 * b;
        double *row = out + 6 * k;
        int fits_all = 1;
        for (int j = 0; j < 6; j++) {
            double v = qr[j], w = v;
            int fits = v >= lo[j] && v <= hi[j];
            if (!fits) {
                double cand = v + GA_TWO_PI;
                if (cand >= lo[j] && cand <= hi[j]) {
                    w = cand;
                    fits = 1;
                }
            }
            if (!fits) {
                double cand = v + -GA_TWO_PI;
                if (cand >= lo[j] && cand <= hi[j]) {
                    w = cand;
                    fits = 1;
                }
            }
            row[j] = w;
            fits_all &= fits;
        }
        if (!fits_all)
            continue;
        int dup = 0;
        for (int r = 0; r < k && !dup; r++) {
            /* np.max(np.abs(row - kept)) <= tol: every difference <= tol (a NaN is not) */
            const double *kr = out + 6 * r;
            dup = 1;
            for (int j = 0; j < 6 && dup; j++)
                dup = fabs(row[j] - kr[j]) <= tol;
        }
        if (!dup)
            k++;
    }
    return k;
}

/* ik_branches(T, n, d1, a2, a3, d4, d5, d6, tol, q, ok): the 8 closed-form branches of the n poses T float64
 * (n, 4, 4) of a UR-type DH table into q float64 (n, 8, 6) (NaN where a branch does not exist) and ok uint8
 * (n, 8) (the branch exists and reproduces T within tol).
 * Reference: robot._ik_branches_numpy; the wrapper robot._ik_branches_c. */
static PyObject *ik_branches(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer tb, qb, ob;
    Py_ssize_t n;
    Dh dh;
    double tol;
    if (!PyArg_ParseTuple(args, "y*ndddddddw*w*", &tb, &n, &dh.d1, &dh.a2, &dh.a3, &dh.d4, &dh.d5, &dh.d6, &tol, &qb,
                          &ob))
        return NULL;
    PyObject *ret = NULL;
    if (n < 0 || check_len(&tb, n * 16 * 8, "T") < 0 || check_len(&qb, n * 48 * 8, "q") < 0
        || check_len(&ob, n * 8, "ok") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "ik_branches: bad size");
        goto done;
    }
    {
        const double *T = (const double *)tb.buf;
        double *q = (double *)qb.buf;
        unsigned char *ok = (unsigned char *)ob.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < n; i++)
            ik_pose(&dh, T + 16 * i, tol, q + 48 * i, ok + 8 * i);
        Py_END_ALLOW_THREADS
        Py_INCREF(Py_None);
        ret = Py_None;
    }
done:
    PyBuffer_Release(&tb);
    PyBuffer_Release(&qb);
    PyBuffer_Release(&ob);
    return ret;
}

/* ik_solutions(T, n, d1, a2, a3, d4, d5, d6, tol, lo, hi, unique_tol, out, counts) -> m: ik_branches of each of
 * the n poses T float64 (n, 4, 4), then select_pose with the joint limits lo, hi float64 (6,) and unique_tol,
 * into out float64 (8 n, 6) pose after pose, counts int64 (n,) per pose; m rows in all.
 * Reference: robot._ik_numpy; the wrapper robot._ik_c. */
static PyObject *ik_solutions(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer tb, lob, hib, outb, cb;
    Py_ssize_t n;
    Dh dh;
    double tol, utol;
    if (!PyArg_ParseTuple(args, "y*ndddddddy*y*dw*w*", &tb, &n, &dh.d1, &dh.a2, &dh.a3, &dh.d4, &dh.d5, &dh.d6, &tol,
                          &lob, &hib, &utol, &outb, &cb))
        return NULL;
    PyObject *ret = NULL;
    if (n < 0 || check_len(&tb, n * 16 * 8, "T") < 0 || check_len(&lob, 6 * 8, "lo") < 0
        || check_len(&hib, 6 * 8, "hi") < 0 || check_len(&outb, n * 48 * 8, "out") < 0
        || check_len(&cb, n * 8, "counts") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "ik_solutions: bad size");
        goto done;
    }
    {
        const double *T = (const double *)tb.buf, *lo = (const double *)lob.buf, *hi = (const double *)hib.buf;
        double *out = (double *)outb.buf;
        int64_t *counts = (int64_t *)cb.buf;
        Py_ssize_t m = 0;
        Py_BEGIN_ALLOW_THREADS
        double q[48];
        unsigned char ok[8];
        for (Py_ssize_t i = 0; i < n; i++) {
            ik_pose(&dh, T + 16 * i, tol, q, ok);
            int k = select_pose(q, ok, lo, hi, utol, out + 6 * m);
            counts[i] = k;
            m += k;
        }
        Py_END_ALLOW_THREADS
        ret = PyLong_FromSsize_t(m);
    }
done:
    PyBuffer_Release(&tb);
    PyBuffer_Release(&lob);
    PyBuffer_Release(&hib);
    PyBuffer_Release(&outb);
    PyBuffer_Release(&cb);
    return ret;
}

/* trig_probe(x, y, n, out): out float64 (5, n) = sin x, cos x, acos y, atan2(y, x), hypot(x, y) of x, y float64
 * (n,): the C library's values, for the registry test's probe (the kernels above give numpy's bits only where
 * numpy's float64 functions are these; numpy's own SIMD versions, e.g. with AVX-512, differ in the last bit). */
static PyObject *trig_probe(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer xb, yb, ob;
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "y*y*nw*", &xb, &yb, &n, &ob))
        return NULL;
    PyObject *ret = NULL;
    if (n < 0 || check_len(&xb, n * 8, "x") < 0 || check_len(&yb, n * 8, "y") < 0
        || check_len(&ob, 5 * n * 8, "out") < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "trig_probe: bad size");
        goto done;
    }
    {
        const double *x = (const double *)xb.buf, *y = (const double *)yb.buf;
        double *o = (double *)ob.buf;
        for (Py_ssize_t i = 0; i < n; i++) {
            o[i] = sin(x[i]);
            o[n + i] = cos(x[i]);
            o[2 * n + i] = acos(y[i]);
            o[3 * n + i] = atan2(y[i], x[i]);
            o[4 * n + i] = hypot(x[i], y[i]);
        }
        Py_INCREF(Py_None);
        ret = Py_None;
    }
done:
    PyBuffer_Release(&xb);
    PyBuffer_Release(&yb);
    PyBuffer_Release(&ob);
    return ret;
}

PyMethodDef graspalign_robot_methods[] = {
    {"ik_branches", ik_branches, METH_VARARGS, "ik_branches(...): the UR arm's 8 closed-form IK branches per pose."},
    {"ik_solutions", ik_solutions, METH_VARARGS, "ik_solutions(...) -> int: the IK solutions within the limits."},
    {"trig_probe", trig_probe, METH_VARARGS, "trig_probe(x, y, n, out): the C library's sin, cos, acos, atan2, hypot."},
    {NULL, NULL, 0, NULL},
};
