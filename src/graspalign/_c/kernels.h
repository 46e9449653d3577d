/* Shared parts of graspalign's compiled kernels (the extension graspalign._ckernels, built from the files
 * of this directory: one per Python module it accelerates, named after it).
 *
 * Every kernel repeats its numpy reference's IEEE operations in the same order (no reassociation, no
 * contraction: setup.py builds with -ffp-contract=off), so the results are bit-identical; the Python
 * dispatch layer (graspalign._native) checks dtypes, shapes and contiguity and runs the reference otherwise.
 * Plain CPython C API with the buffer protocol: no numpy headers.
 *
 * Here: the buffer length check, the running sums of the fits, the closed-form eigen solver of
 * _linalg._smallest_eigvec and the least-squares plane of _linalg.plane_lsq, used by several modules.
 */
#ifndef GRASPALIGN_KERNELS_H
#define GRASPALIGN_KERNELS_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>
#include <math.h>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

static inline int check_len(Py_buffer *b, Py_ssize_t want, const char *name)
{
    if (b->len < want) {
        PyErr_Format(PyExc_ValueError, "%s: buffer of %zd bytes, need %zd", name, b->len, want);
        return -1;
    }
    return 0;
}

/* Running sums in index order from the first term (np.cumsum(x)[-1], as the Python references sum): of a
 * point set's coordinates (v[0..2]) or of its centred scatter (v[0..5]: xx, xy, xz, yy, yz, zz). */
typedef struct {
    double v[6];
    Py_ssize_t n;
} Sums;

static inline void sum3_add(Sums *s, double x, double y, double z)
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

static inline void scatter_add(Sums *s, double dx, double dy, double dz)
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

/* Unit vector orthogonal to the rows of the symmetric [[c00, a01, a02], [a01, c11, a12], [a02, a12, c22]]:
 * planes._rows_null_vector (their longest cross product); 0 if all vanish. */
static inline int rows_null_vector(double c00, double a01, double a02, double c11, double a12, double c22, double out[3])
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
#define GA_PI 3.141592653589793 /* math.pi (M_PI is not C99) */

static inline int smallest_eigvec(double a00, double a01, double a02, double a11, double a12, double a22, double out[3])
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
    double lo = q + 2.0 * pp * cos(phi + 2.0 * GA_PI / 3.0);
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

/* _linalg.plane_lsq in two passes over the same points in the same order: plane_fit_point sums the
 * coordinates, plane_fit_centre takes the centroid, plane_fit_scatter sums the centred scatter and
 * plane_fit_solve gives the unit normal (unoriented) in closed form: 0 when that needs LAPACK (the Python
 * reference then runs). Every plane fit of the kernels is these four steps, so a change of the fit is one
 * edit here (and one in _linalg.py). */
typedef struct {
    Sums sum, scatter;
    double c[3];
} PlaneFit;

static inline void plane_fit_point(PlaneFit *f, double x, double y, double z) { sum3_add(&f->sum, x, y, z); }

static inline void plane_fit_centre(PlaneFit *f)
{
    const double n = (double)f->sum.n;
    f->c[0] = f->sum.v[0] / n;
    f->c[1] = f->sum.v[1] / n;
    f->c[2] = f->sum.v[2] / n;
}

static inline void plane_fit_scatter(PlaneFit *f, double x, double y, double z)
{
    scatter_add(&f->scatter, x - f->c[0], y - f->c[1], z - f->c[2]);
}

static inline int plane_fit_solve(const PlaneFit *f, double nv[3])
{
    const double *q = f->scatter.v;
    return smallest_eigvec(q[0], q[1], q[2], q[3], q[4], q[5], nv);
}

#define PLANE_FIT_INIT {{{0.0}, 0}, {{0.0}, 0}, {0.0, 0.0, 0.0}}

/* Least-squares plane of the points p[i] with sel[i] != 0 (n of them >= 1), as lsq_plane on those rows:
 * 1 and normal + centroid, or 0 when the eigenvector needs LAPACK. */
static inline int lsq_plane_sel(const double *p, const unsigned char *sel, Py_ssize_t n, double nv[3], double c[3])
{
    PlaneFit f = PLANE_FIT_INIT;
    for (Py_ssize_t i = 0; i < n; i++)
        if (sel[i])
            plane_fit_point(&f, p[3 * i], p[3 * i + 1], p[3 * i + 2]);
    plane_fit_centre(&f);
    for (Py_ssize_t i = 0; i < n; i++)
        if (sel[i])
            plane_fit_scatter(&f, p[3 * i], p[3 * i + 1], p[3 * i + 2]);
    memcpy(c, f.c, sizeof f.c);
    return plane_fit_solve(&f, nv);
}

/* The method tables of the module files, gathered by module.c. */
extern PyMethodDef graspalign_depthprep_methods[], graspalign_linalg_methods[], graspalign_target_methods[],
    graspalign_surface_methods[], graspalign_contour_methods[], graspalign_planes_methods[],
    graspalign_realign_methods[], graspalign_collision_methods[];
extern PyMethodDef graspalign_robot_methods[], graspalign_tbeam_methods[];

#endif
