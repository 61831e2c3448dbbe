/* The edge tracker's kernels (rock_tracking.tracker._kernels): site sampling, the moving-edge search and the
 * robust (IRLS Tukey) pose fit of one coarse-to-fine stage, and the point-to-line residuals / se(3) Jacobians.
 *
 * The Python wrappers are rock_tracking/tracker/fused.py (sample_sites_nb, search_edges_nb, fit_stage_nb) and
 * rock_tracking/tracker/robust.py (_irls_nb, _line_residuals_nb); the maths is documented there.  Arrays come
 * through the buffer protocol (C-contiguous; dtype, shape and writability checked here, with the argument's
 * name in the error), so neither numpy's C headers nor numba / LLVM are needed at run time (issue 28 §2).
 *
 * Every floating-point expression keeps the operation order of the numba kernels it replaces (and of their
 * numpy references): built without -ffast-math and (C11, not GNU C) without FMA contraction, the same inputs
 * give the same bits on any x86-64.  The loops run without the GIL (numba's nogil).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* rock_tracking.tracker.moving_edges.SiteState (fused.py checks these at import) */
enum { ST_OK = 0, ST_NO_CONTRAST = 1, ST_THRESHOLD = 2, ST_OUTLIER = 3, ST_OCCLUDED = 4, ST_OUT_OF_IMAGE = 5 };

#define TUKEY_C 4.6851
#define MAD_TO_SIGMA 1.4826
#define MAX_VIEWS 32

/* Python's max(a, b) / min(a, b) on floats (b replaces a only when strictly greater / smaller: NaN handling
 * as in CPython and numba) */
static inline double pymax(double a, double b) { return b > a ? b : a; }
static inline double pymin(double a, double b) { return b < a ? b : a; }
/* np.sign of a float (NaN stays NaN) */
static inline double fsign(double x) { return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : (x == 0.0 ? 0.0 : x)); }
static inline double isign(Py_ssize_t x) { return x > 0 ? 1.0 : (x < 0 ? -1.0 : 0.0); }

/* ------------------------------------------------------------------------------------------------------------ */
/* argument parsing                                                                                              */

typedef struct {
    Py_buffer v[MAX_VIEWS];
    int n;
} Views;

static void views_release(Views *vs) {
    for (int i = 0; i < vs->n; i++) PyBuffer_Release(&vs->v[i]);
    vs->n = 0;
}

static int format_is(const Py_buffer *v, char kind) {
    const char *f = v->format ? v->format : "B";
    if (*f == '@' || *f == '=' || *f == '<') f++;
    if (f[0] == '\0' || f[1] != '\0') return 0;
    switch (kind) {
        case 'd': return f[0] == 'd' && v->itemsize == 8;
        case 'q': return (f[0] == 'l' || f[0] == 'q') && v->itemsize == 8;
        case 'b': return f[0] == 'b' && v->itemsize == 1;
        case 'B': return (f[0] == 'B' || f[0] == '?') && v->itemsize == 1;
        default: return 0;
    }
}

static const char *kind_name(char kind) {
    switch (kind) {
        case 'd': return "float64";
        case 'q': return "int64";
        case 'b': return "int8";
        case 'B': return "uint8";
        default: return "?";
    }
}

/* The buffer of ``obj`` (argument ``name`` of ``fn``): C-contiguous, of dtype ``kind``, ``ndim`` dimensions with
 * d0, d1, d2 the required sizes (-1: any), writable if asked.  NULL with a TypeError / ValueError otherwise. */
static Py_buffer *arr(Views *vs, PyObject *obj, const char *fn, const char *name, char kind, int writable, int ndim,
                      Py_ssize_t d0, Py_ssize_t d1, Py_ssize_t d2) {
    if (vs->n >= MAX_VIEWS) {
        PyErr_SetString(PyExc_RuntimeError, "_kernels: too many array arguments");
        return NULL;
    }
    Py_buffer *v = &vs->v[vs->n];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, v, flags) < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: %s must be a%s C-contiguous %s array (got %.80s)", fn, name,
                     writable ? " writable" : "", kind_name(kind), Py_TYPE(obj)->tp_name);
        return NULL;
    }
    vs->n++;
    if (!format_is(v, kind)) {
        PyErr_Format(PyExc_TypeError, "%s: %s must be %s (buffer format '%s')", fn, name, kind_name(kind),
                     v->format ? v->format : "B");
        return NULL;
    }
    const Py_ssize_t want[3] = {d0, d1, d2};
    int bad = v->ndim != ndim;
    for (int k = 0; !bad && k < ndim && k < 3; k++) bad = want[k] >= 0 && v->shape[k] != want[k];
    if (bad) {
        PyErr_Format(PyExc_ValueError, "%s: %s must have %d dimension(s) of sizes (%zd, %zd, %zd)[:%d], got %d", fn,
                     name, ndim, d0, d1, d2, ndim, v->ndim);
        return NULL;
    }
    return v;
}

static int get_double(PyObject *o, const char *fn, const char *name, double *out) {
    *out = PyFloat_AsDouble(o);
    if (*out == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: %s must be a float", fn, name);
        return -1;
    }
    return 0;
}

static int get_long(PyObject *o, const char *fn, const char *name, long long *out) {
    *out = PyLong_AsLongLong(o);
    if (*out == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: %s must be an integer", fn, name);
        return -1;
    }
    return 0;
}

static int get_bool(PyObject *o, const char *fn, const char *name, int *out) {
    *out = PyObject_IsTrue(o);
    if (*out < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: %s must be a bool", fn, name);
        return -1;
    }
    return 0;
}

static int check_nargs(const char *fn, Py_ssize_t nargs, Py_ssize_t want) {
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s takes %zd arguments (%zd given)", fn, want, nargs);
        return -1;
    }
    return 0;
}

static int check_rows(const char *fn, const char *name, const Py_buffer *v, Py_ssize_t need) {
    if (v->shape[0] < need) {
        PyErr_Format(PyExc_ValueError, "%s: %s has %zd rows, needs at least %zd", fn, name, v->shape[0], need);
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------------------------------------------------ */
/* median: numba's np.median (a quickselect with a median-of-three pivot, on a scratch copy), the same values   */
/* (including where NaNs are present)                                                                           */

#define SWAP(A, i, j)      \
    do {                   \
        double tmp_ = A[i]; \
        A[i] = A[j];       \
        A[j] = tmp_;       \
    } while (0)

static Py_ssize_t partition(double *A, Py_ssize_t low, Py_ssize_t high) {
    Py_ssize_t mid = (low + high) >> 1;
    if (A[mid] < A[low]) SWAP(A, low, mid);
    if (A[high] < A[mid]) SWAP(A, high, mid);
    if (A[mid] < A[low]) SWAP(A, low, mid);
    double pivot = A[mid];
    SWAP(A, high, mid);
    Py_ssize_t i = low, j = high - 1;
    for (;;) {
        while (i < high && A[i] < pivot) i++;
        while (j >= low && pivot < A[j]) j--;
        if (i >= j) break;
        SWAP(A, i, j);
        i++;
        j--;
    }
    SWAP(A, i, high);
    return i;
}

static double select_k(double *A, Py_ssize_t k, Py_ssize_t low, Py_ssize_t high) {
    Py_ssize_t i = partition(A, low, high);
    while (i != k) {
        if (i < k)
            low = i + 1;
        else
            high = i - 1;
        i = partition(A, low, high);
    }
    return A[k];
}

/* median of a[0:n] (strided by ``stride``), using ``tmp`` (n) */
static double median(const double *a, Py_ssize_t n, Py_ssize_t stride, double *tmp) {
    if (n == 0) return NAN;
    for (Py_ssize_t i = 0; i < n; i++) tmp[i] = a[i * stride];
    Py_ssize_t low = 0, high = n - 1, half = n >> 1;
    if ((n & 1) == 0) {
        Py_ssize_t k = half - 1;
        for (;;) {
            Py_ssize_t i = partition(tmp, low, high);
            if (i < k)
                low = i + 1;
            else if (i > k + 1)
                high = i - 1;
            else if (i == k) {
                select_k(tmp, k + 1, i + 1, high);
                break;
            } else {
                select_k(tmp, k, low, i - 1);
                break;
            }
        }
        return (tmp[k] + tmp[k + 1]) / 2;
    }
    return select_k(tmp, half, low, high);
}

/* ------------------------------------------------------------------------------------------------------------ */
/* camera                                                                                                        */

/* distorted pixel of a camera-frame point; NaN when Z <= min_depth (PinholeCamera.project);
 * cam = (fx, skew, cx, fy, cy, k1, k2, p1, p2, k3) */
static inline void project1(double X, double Y, double Z, const double *cam, double min_depth, double *u, double *v) {
    if (!(min_depth < Z)) {
        *u = NAN;
        *v = NAN;
        return;
    }
    double x = X / Z;
    double y = Y / Z;
    double x2 = x * x, y2 = y * y, xy = x * y;
    double r2 = x2 + y2;
    double k1 = cam[5], k2 = cam[6], p1 = cam[7], p2 = cam[8], k3 = cam[9];
    double rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    double xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2);
    double yd = y * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy;
    *u = cam[0] * xd + cam[1] * yd + cam[2];
    *v = cam[3] * yd + cam[4];
}

/* a rigid transform (R, t) given with row stride ``rs`` of R and stride ``ts`` of t */
typedef struct {
    const double *R;
    const double *t;
    Py_ssize_t rs, ts;
} Rt;

#define RR(m, r, c) ((m).R[(r) * (m).rs + (c)])
#define TT(m, r) ((m).t[(r) * (m).ts])

/* camera point of s (3 values), its pixel and d(u, v)/d(X, Y, Z) row-major (o[0..10] = X, Y, Z, u, v, a00..a12) */
static inline void proj_jac(Rt m, const double *s, const double *cam, double *o) {
    double fx = cam[0], sk = cam[1], cx = cam[2], fy = cam[3], cy = cam[4];
    double k1 = cam[5], k2 = cam[6], p1 = cam[7], p2 = cam[8], k3 = cam[9];
    double X = RR(m, 0, 0) * s[0] + RR(m, 0, 1) * s[1] + RR(m, 0, 2) * s[2] + TT(m, 0);
    double Y = RR(m, 1, 0) * s[0] + RR(m, 1, 1) * s[1] + RR(m, 1, 2) * s[2] + TT(m, 1);
    double Z = RR(m, 2, 0) * s[0] + RR(m, 2, 1) * s[1] + RR(m, 2, 2) * s[2] + TT(m, 2);
    double iz = 1.0 / Z;
    double xn = X * iz, yn = Y * iz;
    double x2 = xn * xn, y2 = yn * yn, xy = xn * yn;
    double r2 = x2 + y2;
    double rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    double xd = xn * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2);
    double yd = yn * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy;
    double u = fx * xd + sk * yd + cx;
    double v = fy * yd + cy;
    double dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
    double d00 = rad + 2.0 * x2 * dr + 2.0 * p1 * yn + 6.0 * p2 * xn;
    double d01 = 2.0 * xy * dr + 2.0 * p1 * xn + 2.0 * p2 * yn;
    double d11 = rad + 2.0 * y2 * dr + 6.0 * p1 * yn + 2.0 * p2 * xn;
    double d10 = d01;
    double a00 = fx * d00 + sk * d10;
    double a01 = fx * d01 + sk * d11;
    double a10 = fy * d10;
    double a11 = fy * d11;
    o[0] = X;
    o[1] = Y;
    o[2] = Z;
    o[3] = u;
    o[4] = v;
    o[5] = a00 * iz;
    o[6] = a01 * iz;
    o[7] = -(a00 * xn + a01 * yn) * iz;
    o[8] = a10 * iz;
    o[9] = a11 * iz;
    o[10] = -(a10 * xn + a11 * yn) * iz;
}

/* ------------------------------------------------------------------------------------------------------------ */
/* robust fit                                                                                                    */

/* point-to-projected-line residuals r (n) and their Jacobians J (n, 6) */
static void line_residuals_into(Rt m, const double *P, const double *Q, const double *x, Py_ssize_t n,
                                const double *cam, double *r, double *J) {
    double a[11], b[11];
    for (Py_ssize_t i = 0; i < n; i++) {
        proj_jac(m, P + 3 * i, cam, a);
        proj_jac(m, Q + 3 * i, cam, b);
        double X0 = a[0], Y0 = a[1], Z0 = a[2], u0 = a[3], v0 = a[4];
        double X1 = b[0], Y1 = b[1], Z1 = b[2], u1 = b[3], v1 = b[4];
        double ex = u1 - u0, ey = v1 - v0;
        double L = pymax(sqrt(ex * ex + ey * ey), 1e-9);
        double qx = x[2 * i] - u0, qy = x[2 * i + 1] - v0;
        double ri = (ex * qy - ey * qx) / L;
        r[i] = ri;
        double gex = qy / L - ri * ex / (L * L);
        double gey = -qx / L - ri * ey / (L * L);
        double dax = ey / L - gex, day = -ex / L - gey;
        double ga0 = dax * a[5] + day * a[8];
        double ga1 = dax * a[6] + day * a[9];
        double ga2 = dax * a[7] + day * a[10];
        double gb0 = gex * b[5] + gey * b[8];
        double gb1 = gex * b[6] + gey * b[9];
        double gb2 = gex * b[7] + gey * b[10];
        double *Ji = J + 6 * i;
        Ji[0] = ga0 + gb0;
        Ji[1] = ga1 + gb1;
        Ji[2] = ga2 + gb2;
        Ji[3] = Y0 * ga2 - Z0 * ga1 + Y1 * gb2 - Z1 * gb1;
        Ji[4] = Z0 * ga0 - X0 * ga2 + Z1 * gb0 - X1 * gb2;
        Ji[5] = X0 * ga1 - Y0 * ga0 + X1 * gb1 - Y1 * gb0;
    }
}

/* Tukey biweights w (n) of r with the MAD scale (robust.tukey_weights); tmp (n) scratch */
static void tukey(const double *r, Py_ssize_t n, double sigma_min, double *w, double *tmp) {
    double med = median(r, n, 1, tmp);
    for (Py_ssize_t i = 0; i < n; i++) tmp[i] = fabs(r[i] - med);
    double sigma = pymax(MAD_TO_SIGMA * median(tmp, n, 1, tmp), sigma_min);
    if (sigma <= 0) {
        for (Py_ssize_t i = 0; i < n; i++) w[i] = 1.0;
        return;
    }
    double c = TUKEY_C * sigma;
    for (Py_ssize_t i = 0; i < n; i++) {
        double u = r[i] / c;
        double s = 1.0 - u * u;
        w[i] = fabs(u) < 1.0 ? s * s : 0.0;
    }
}

/* se(3) exponential E (4x4 row-major) of xi = (v, w) */
static void se3_exp(const double *xi, double *T) {
    double v[3] = {xi[0], xi[1], xi[2]};
    double w0 = xi[3], w1 = xi[4], w2 = xi[5];
    double th2 = w0 * w0 + w1 * w1 + w2 * w2;
    double a, b, c;
    if (th2 < 1e-10) {
        a = 1.0 - th2 / 6.0;
        b = 0.5 - th2 / 24.0;
        c = 1.0 / 6.0 - th2 / 120.0;
    } else {
        double th = sqrt(th2);
        a = sin(th) / th;
        b = (1.0 - cos(th)) / th2;
        c = (th - sin(th)) / (th2 * th);
    }
    double K[3][3] = {{0.0, -w2, w1}, {w2, 0.0, -w0}, {-w1, w0, 0.0}};
    for (int i = 0; i < 16; i++) T[i] = 0.0;
    T[15] = 1.0;
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) {
            double k2 = K[i][0] * K[0][j] + K[i][1] * K[1][j] + K[i][2] * K[2][j];
            double eye = i == j ? 1.0 : 0.0;
            T[4 * i + j] = eye + a * K[i][j] + b * k2;
            T[4 * i + 3] += (eye + b * K[i][j] + c * k2) * v[j];
        }
    }
}

/* xi = -A^-1 g for a symmetric positive definite 6x6 A (Cholesky); 0 if A is not SPD */
static int chol_solve6(const double *A, const double *g, double *xi) {
    double L[36] = {0};
    for (int j = 0; j < 6; j++) {
        double d = A[6 * j + j];
        for (int k = 0; k < j; k++) d -= L[6 * j + k] * L[6 * j + k];
        if (!(d > 1e-300)) return 0;
        L[6 * j + j] = sqrt(d);
        for (int i = j + 1; i < 6; i++) {
            double s = A[6 * i + j];
            for (int k = 0; k < j; k++) s -= L[6 * i + k] * L[6 * j + k];
            L[6 * i + j] = s / L[6 * j + j];
        }
    }
    double y[6];
    for (int i = 0; i < 6; i++) {
        double s = -g[i];
        for (int k = 0; k < i; k++) s -= L[6 * i + k] * y[k];
        y[i] = s / L[6 * i + i];
    }
    for (int i = 5; i >= 0; i--) {
        double s = y[i];
        for (int k = i + 1; k < 6; k++) s -= L[6 * k + i] * xi[k];
        xi[i] = s / L[6 * i + i];
    }
    return 1;
}

/* per site, the hypothesis of xk[i, :nk[i]] nearest the projected model line into x[i]; whether any changed */
static int associate(Rt m, const double *P, const double *Q, double *x, const double *xk, const int64_t *nk,
                     Py_ssize_t n, Py_ssize_t K, const double *cam) {
    int changed = 0;
    double a[11], b[11];
    for (Py_ssize_t i = 0; i < n; i++) {
        if (nk[i] <= 1) continue;
        proj_jac(m, P + 3 * i, cam, a);
        proj_jac(m, Q + 3 * i, cam, b);
        double u0 = a[3], v0 = a[4], u1 = b[3], v1 = b[4];
        double ex = u1 - u0, ey = v1 - v0;
        double L = pymax(sqrt(ex * ex + ey * ey), 1e-9);
        int64_t best = 0;
        double bd = INFINITY;
        const double *xi = xk + 2 * K * i;
        for (int64_t k = 0; k < nk[i]; k++) {
            double d = fabs(ex * (xi[2 * k + 1] - v0) - ey * (xi[2 * k] - u0)) / L;
            if (d < bd) {
                best = k;
                bd = d;
            }
        }
        if (x[2 * i] != xi[2 * best] || x[2 * i + 1] != xi[2 * best + 1]) {
            x[2 * i] = xi[2 * best];
            x[2 * i + 1] = xi[2 * best + 1];
            changed = 1;
        }
    }
    return changed;
}

typedef struct {
    long long max_iterations;
    double sigma_min, lm_lambda, stop_px, max_step, rho_max;
} IrlsParams;

/* The Gauss-Newton / IRLS loop (robust._irls_nb's documentation): T (4x4) refined in place from its value;
 * returns the iterations, *ok whether the normal equations stayed solvable; -1 when out of memory. */
static long long irls(double *T, const double *P, const double *Q, double *x, const double *prior_w, Py_ssize_t n,
                      const double *cam, const IrlsParams *p, const double *xk, const int64_t *nk, Py_ssize_t K,
                      int *ok) {
    double *r = malloc(sizeof(double) * (size_t)(n > 0 ? n : 1) * 9);
    if (!r) return -1;
    double *J = r + n, *w = J + 6 * n, *tmp = w + n;
    double H[36], A[36], g[6], xi[6], prev[6] = {0}, Tn[16], E[16];
    long long it = 0;
    *ok = 1;
    Rt m = {T, T + 3, 4, 4};
    for (long long k = 1; k <= p->max_iterations; k++) {
        it = k;
        int changed = 0;
        if (xk && it > 1) changed = associate(m, P, Q, x, xk, nk, n, K, cam);
        line_residuals_into(m, P, Q, x, n, cam, r, J);
        tukey(r, n, p->sigma_min, w, tmp);
        Py_ssize_t nnz = 0;
        memset(H, 0, sizeof H);
        memset(g, 0, sizeof g);
        for (Py_ssize_t i = 0; i < n; i++) {
            double wi = w[i] * prior_w[i];
            if (wi > 0) {
                nnz++;
                double ri = r[i];
                const double *Ji = J + 6 * i;
                for (int a = 0; a < 6; a++) {
                    double jp = Ji[a] * wi;
                    g[a] += jp * ri;
                    for (int b = a; b < 6; b++) H[6 * a + b] += jp * Ji[b];
                }
            }
        }
        if (nnz < 6) {
            *ok = 0;
            break;
        }
        for (int a = 0; a < 6; a++)
            for (int b = 0; b < a; b++) H[6 * a + b] = H[6 * b + a];
        memcpy(A, H, sizeof H);
        for (int a = 0; a < 6; a++) A[6 * a + a] += p->lm_lambda * H[6 * a + a];
        if (!chol_solve6(A, g, xi)) {
            *ok = 0;
            break;
        }
        int finite = 1;
        for (int a = 0; a < 6; a++) finite &= isfinite(xi[a]) ? 1 : 0;
        if (!finite) {
            *ok = 0;
            break;
        }
        double moved = 0.0;
        for (Py_ssize_t i = 0; i < n; i++) {
            double d = 0.0;
            for (int a = 0; a < 6; a++) d += J[6 * i + a] * xi[a];
            moved = pymax(moved, fabs(d));
        }
        if (it > 1) {
            double dot = 0.0, pp = 0.0;
            for (int a = 0; a < 6; a++) {
                dot += xi[a] * prev[a];
                pp += prev[a] * prev[a];
            }
            double rho = pp > 0.0 ? dot / pp : 0.0;
            if (0.0 < rho && rho < p->rho_max)
                for (int a = 0; a < 6; a++) xi[a] /= 1.0 - rho;
        }
        double nrm = 0.0;
        for (int a = 0; a < 6; a++) {
            prev[a] = xi[a];
            nrm += xi[a] * xi[a];
        }
        nrm = sqrt(nrm);
        if (nrm > p->max_step)
            for (int a = 0; a < 6; a++) xi[a] *= p->max_step / nrm;
        se3_exp(xi, E);
        for (int i = 0; i < 4; i++)
            for (int j = 0; j < 4; j++)
                Tn[4 * i + j] = E[4 * i + 0] * T[0 + j] + E[4 * i + 1] * T[4 + j] + E[4 * i + 2] * T[8 + j] +
                                E[4 * i + 3] * T[12 + j];
        memcpy(T, Tn, sizeof Tn);
        if (moved < p->stop_px && !changed) break;
    }
    free(r);
    return it;
}

/* LU with partial pivoting of a 6x6 (LAPACK dgetf2's pivoting): determinant, and the inverse when it is nonzero
 * and finite (into inv; returns 0 otherwise) */
static int det_inv6(const double *H, double *inv) {
    double LU[36];
    int piv[6];
    memcpy(LU, H, sizeof LU);
    double det = 1.0;
    for (int j = 0; j < 6; j++) {
        int p = j;
        double best = fabs(LU[6 * j + j]);
        for (int i = j + 1; i < 6; i++)
            if (fabs(LU[6 * i + j]) > best) {
                best = fabs(LU[6 * i + j]);
                p = i;
            }
        piv[j] = p;
        if (p != j) {
            for (int k = 0; k < 6; k++) {
                double t = LU[6 * j + k];
                LU[6 * j + k] = LU[6 * p + k];
                LU[6 * p + k] = t;
            }
            det = -det;
        }
        double d = LU[6 * j + j];
        det *= d;
        if (d == 0.0) continue;
        for (int i = j + 1; i < 6; i++) {
            double f = LU[6 * i + j] / d;
            LU[6 * i + j] = f;
            for (int k = j + 1; k < 6; k++) LU[6 * i + k] -= f * LU[6 * j + k];
        }
    }
    if (!(det != 0.0 && isfinite(det))) return 0;
    for (int c = 0; c < 6; c++) {
        double col[6];
        for (int i = 0; i < 6; i++) col[i] = i == c ? 1.0 : 0.0;
        for (int j = 0; j < 6; j++)  // the row swaps, in order
            if (piv[j] != j) {
                double t = col[j];
                col[j] = col[piv[j]];
                col[piv[j]] = t;
            }
        for (int i = 0; i < 6; i++)
            for (int k = 0; k < i; k++) col[i] -= LU[6 * i + k] * col[k];
        for (int i = 5; i >= 0; i--) {
            for (int k = i + 1; k < 6; k++) col[i] -= LU[6 * i + k] * col[k];
            col[i] /= LU[6 * i + i];
        }
        for (int i = 0; i < 6; i++) inv[6 * i + c] = col[i];
    }
    return 1;
}

/* ------------------------------------------------------------------------------------------------------------ */
/* sites                                                                                                         */

typedef struct {
    const double *seg, *fn, *R, *t, *cam, *bounds, *occ_centers, *centroid;
    const uint8_t *occ;
    const int64_t *occ_start;
    uint8_t *stale;
    double min_depth, width, height, z_near, step, margin, rmax2, refresh_fraction;
    long long max_per_edge;
    int use_occ;
    Py_ssize_t n_edges, cap;
    double *P, *Q, *uv, *normal;
    int64_t *edge;
    int8_t *state;
} SitesArgs;

static Py_ssize_t sample_sites(const SitesArgs *s) {
    const double *R = s->R, *t = s->t, *cam = s->cam;
#define R_(i, j) R[3 * (i) + (j)]
#define CAMX(X, Y, Z, k) (R_(k, 0) * (X) + R_(k, 1) * (Y) + R_(k, 2) * (Z) + t[k])
    double cx = -(R_(0, 0) * t[0] + R_(1, 0) * t[1] + R_(2, 0) * t[2]);
    double cy = -(R_(0, 1) * t[0] + R_(1, 1) * t[1] + R_(2, 1) * t[2]);
    double cz = -(R_(0, 2) * t[0] + R_(1, 2) * t[1] + R_(2, 2) * t[2]);
    double xmin = s->bounds[0], xmax = s->bounds[1], ymin = s->bounds[2], ymax = s->bounds[3];
    double ddx = cx - s->centroid[0], ddy = cy - s->centroid[1], ddz = cz - s->centroid[2];
    double refresh2 = s->refresh_fraction * s->refresh_fraction * (ddx * ddx + ddy * ddy + ddz * ddz);
    double fa[5], fb[5];
    Py_ssize_t n = 0;
    for (Py_ssize_t e = 0; e < s->n_edges; e++) {
        const double *sg = s->seg + 6 * e, *fe = s->fn + 6 * e;
        double ax = sg[0], ay = sg[1], az = sg[2];
        double bx = sg[3], by = sg[4], bz = sg[5];
        double vx = cx - 0.5 * (ax + bx), vy = cy - 0.5 * (ay + by), vz = cz - 0.5 * (az + bz);
        int has_any = 0, facing = 0;
        for (int k = 0; k < 2; k++) {
            double dot = fe[3 * k] * vx + fe[3 * k + 1] * vy + fe[3 * k + 2] * vz;
            if (isfinite(dot)) {
                has_any = 1;
                if (dot > 0.0) facing = 1;
            }
        }
        if (has_any && !facing) continue;
        double Xa = CAMX(ax, ay, az, 0), Ya = CAMX(ax, ay, az, 1), Za = CAMX(ax, ay, az, 2);
        double Xb = CAMX(bx, by, bz, 0), Yb = CAMX(bx, by, bz, 1), Zb = CAMX(bx, by, bz, 2);
        fa[0] = Za - s->z_near;
        fa[1] = Xa - xmin * Za;
        fa[2] = xmax * Za - Xa;
        fa[3] = Ya - ymin * Za;
        fa[4] = ymax * Za - Ya;
        fb[0] = Zb - s->z_near;
        fb[1] = Xb - xmin * Zb;
        fb[2] = xmax * Zb - Xb;
        fb[3] = Yb - ymin * Zb;
        fb[4] = ymax * Zb - Yb;
        double t0 = 0.0, t1 = 1.0;
        int out = 0;
        for (int k = 0; k < 5; k++) {
            double d = fb[k] - fa[k];
            if (d > 0)
                t0 = pymax(t0, -fa[k] / d);
            else if (d < 0)
                t1 = pymin(t1, -fa[k] / d);
            else if (fa[k] < 0)
                out = 1;
        }
        if (out || !(t1 > t0)) continue;
        double dx = bx - ax, dy = by - ay, dz = bz - az;
        double Ax = ax + t0 * dx, Ay = ay + t0 * dy, Az = az + t0 * dz;
        double Bx = ax + t1 * dx, By = ay + t1 * dy, Bz = az + t1 * dz;
        double ua, va, ub, vb;
        project1(CAMX(Ax, Ay, Az, 0), CAMX(Ax, Ay, Az, 1), CAMX(Ax, Ay, Az, 2), cam, s->min_depth, &ua, &va);
        project1(CAMX(Bx, By, Bz, 0), CAMX(Bx, By, Bz, 1), CAMX(Bx, By, Bz, 2), cam, s->min_depth, &ub, &vb);
        double du = ub - ua, dv = vb - va;
        double length = sqrt(du * du + dv * dv);
        if (!isfinite(length)) length = 0.0;
        if (length < 0.5 * s->step) continue;
        double fc = floor(length / s->step + 1e-9);  // +1e-9: as projection.sample_sites
        long long count = fc >= (double)s->max_per_edge ? s->max_per_edge : (fc < 1.0 ? 1 : (long long)fc);
        if (count < 1) count = 1;
        double Dx = Bx - Ax, Dy = By - Ay, Dz = Bz - Az;
        double half = 0.5 / (double)count;
        int fresh = 0;
        if (s->use_occ) {
            const double *oc = s->occ_centers + 3 * e;
            double ex = cx - oc[0], ey = cy - oc[1], ez = cz - oc[2];
            fresh = ex * ex + ey * ey + ez * ez <= refresh2;  // false for NaN (never computed)
            if (!fresh) s->stale[e] = 1;
        }
        int64_t c0 = s->occ_start[e];
        int64_t n_cells = s->occ_start[e + 1] - c0;
        for (long long k = 0; k < count; k++) {
            if (n >= s->cap) return n;
            double tt = ((double)k + 0.5) / (double)count;
            double px = Ax + tt * Dx, py = Ay + tt * Dy, pz = Az + tt * Dz;
            double qx = px + half * Dx, qy = py + half * Dy, qz = pz + half * Dz;
            double Xp = CAMX(px, py, pz, 0), Yp = CAMX(px, py, pz, 1), Zp = CAMX(px, py, pz, 2);
            double u, v, uq, vq;
            project1(Xp, Yp, Zp, cam, s->min_depth, &u, &v);
            project1(CAMX(qx, qy, qz, 0), CAMX(qx, qy, qz, 1), CAMX(qx, qy, qz, 2), cam, s->min_depth, &uq, &vq);
            double tx = uq - u, ty = vq - v;
            double tl = sqrt(tx * tx + ty * ty);
            int ok_t = isfinite(tl) && tl > 1e-9;
            if (ok_t) {
                tx = tx / tl;
                ty = ty / tl;
            }
            s->P[3 * n] = px;
            s->P[3 * n + 1] = py;
            s->P[3 * n + 2] = pz;
            s->Q[3 * n] = qx;
            s->Q[3 * n + 1] = qy;
            s->Q[3 * n + 2] = qz;
            s->edge[n] = e;
            s->uv[2 * n] = isfinite(u) ? u : 0.0;
            s->uv[2 * n + 1] = isfinite(v) ? v : 0.0;
            s->normal[2 * n] = -ty;
            s->normal[2 * n + 1] = tx;
            double xn = Xp / Zp, yn = Yp / Zp;
            int inside = u >= -0.5 + s->margin && u <= s->width - 0.5 - s->margin && v >= -0.5 + s->margin &&
                         v <= s->height - 0.5 - s->margin && ok_t && xn * xn + yn * yn < s->rmax2 && Zp > s->z_near;
            if (!inside)
                s->state[n] = ST_OUT_OF_IMAGE;
            else if (fresh) {
                // parameter of the site along the full model edge -> its occlusion cell
                double sp = t0 + tt * (t1 - t0);
                int64_t c = (int64_t)(sp * (double)n_cells);
                if (c < 0) c = 0;
                if (c > n_cells - 1) c = n_cells - 1;
                s->state[n] = s->occ[c0 + c] ? ST_OCCLUDED : ST_OK;
            } else
                s->state[n] = ST_OK;
            n++;
        }
    }
    return n;
#undef CAMX
#undef R_
}

static PyObject *py_sample_sites(PyObject *self, PyObject *const *a, Py_ssize_t nargs) {
    static const char *fn = "sample_sites";
    if (check_nargs(fn, nargs, 27) < 0) return NULL;
    Views vs = {.n = 0};
    SitesArgs s;
    Py_buffer *seg, *fnv, *occ, *occ_start, *occ_centers, *stale, *P, *Q, *edge, *uv, *normal, *state, *b;
    long long width, height;
    PyObject *res = NULL;
    if (!(seg = arr(&vs, a[0], fn, "seg", 'd', 0, 3, -1, 2, 3))) goto done;
    s.n_edges = seg->shape[0];
    if (!(fnv = arr(&vs, a[1], fn, "fn", 'd', 0, 3, s.n_edges, 2, 3))) goto done;
    if (!(b = arr(&vs, a[2], fn, "R", 'd', 0, 2, 3, 3, -1))) goto done;
    s.R = b->buf;
    if (!(b = arr(&vs, a[3], fn, "t", 'd', 0, 1, 3, -1, -1))) goto done;
    s.t = b->buf;
    if (!(b = arr(&vs, a[4], fn, "cam", 'd', 0, 1, 10, -1, -1))) goto done;
    s.cam = b->buf;
    if (get_double(a[5], fn, "min_depth", &s.min_depth) < 0 || get_long(a[6], fn, "width", &width) < 0 ||
        get_long(a[7], fn, "height", &height) < 0)
        goto done;
    s.width = (double)width;
    s.height = (double)height;
    if (!(b = arr(&vs, a[8], fn, "bounds", 'd', 0, 1, 4, -1, -1))) goto done;
    s.bounds = b->buf;
    if (get_double(a[9], fn, "z_near", &s.z_near) < 0 || get_double(a[10], fn, "step", &s.step) < 0 ||
        get_double(a[11], fn, "margin", &s.margin) < 0 || get_long(a[12], fn, "max_per_edge", &s.max_per_edge) < 0 ||
        get_double(a[13], fn, "rmax2", &s.rmax2) < 0 || get_bool(a[14], fn, "use_occ", &s.use_occ) < 0)
        goto done;
    if (!(occ = arr(&vs, a[15], fn, "occ", 'B', 0, 1, -1, -1, -1))) goto done;
    if (!(occ_start = arr(&vs, a[16], fn, "occ_start", 'q', 0, 1, s.n_edges + 1, -1, -1))) goto done;
    if (!(occ_centers = arr(&vs, a[17], fn, "occ_centers", 'd', 0, 2, s.n_edges, 3, -1))) goto done;
    if (!(stale = arr(&vs, a[18], fn, "stale", 'B', 1, 1, s.n_edges, -1, -1))) goto done;
    if (get_double(a[19], fn, "refresh_fraction", &s.refresh_fraction) < 0) goto done;
    if (!(b = arr(&vs, a[20], fn, "centroid", 'd', 0, 1, 3, -1, -1))) goto done;
    s.centroid = b->buf;
    if (!(P = arr(&vs, a[21], fn, "P", 'd', 1, 2, -1, 3, -1))) goto done;
    s.cap = P->shape[0];
    if (!(Q = arr(&vs, a[22], fn, "Q", 'd', 1, 2, s.cap, 3, -1)) ||
        !(edge = arr(&vs, a[23], fn, "edge", 'q', 1, 1, s.cap, -1, -1)) ||
        !(uv = arr(&vs, a[24], fn, "uv", 'd', 1, 2, s.cap, 2, -1)) ||
        !(normal = arr(&vs, a[25], fn, "normal", 'd', 1, 2, s.cap, 2, -1)) ||
        !(state = arr(&vs, a[26], fn, "state", 'b', 1, 1, s.cap, -1, -1)))
        goto done;
    if (s.use_occ) {  // the cells of every edge must be inside occ
        const int64_t *st = occ_start->buf;
        for (Py_ssize_t e = 0; e < s.n_edges; e++)
            if (st[e] < 0 || st[e + 1] <= st[e] || st[e + 1] > occ->shape[0]) {
                PyErr_Format(PyExc_ValueError, "%s: occ_start[%zd:%zd + 2] is not a cell range of occ", fn, e, e);
                goto done;
            }
    }
    s.seg = seg->buf;
    s.fn = fnv->buf;
    s.occ = occ->buf;
    s.occ_start = occ_start->buf;
    s.occ_centers = occ_centers->buf;
    s.stale = stale->buf;
    s.P = P->buf;
    s.Q = Q->buf;
    s.edge = edge->buf;
    s.uv = uv->buf;
    s.normal = normal->buf;
    s.state = state->buf;
    Py_ssize_t n;
    Py_BEGIN_ALLOW_THREADS n = sample_sites(&s);
    Py_END_ALLOW_THREADS res = PyLong_FromSsize_t(n);
done:
    views_release(&vs);
    return res;
}

/* ------------------------------------------------------------------------------------------------------------ */
/* moving-edge search                                                                                            */

/* raw 3x3 Sobel (dx, dy) at the four pixels (y0 | y0 + 1, x0 | x0 + 1) from their 4x4 patch, border reflected
 * (REFLECT_101) past the right / bottom edge; needs 1 <= x0 <= w - 2, 1 <= y0 <= h - 2.  d[0..7] = dx00, dy00,
 * dx01, dy01, dx10, dy10, dx11, dy11 (first digit: row offset, second: column offset). */
static inline void sobel_quad(const uint8_t *img, Py_ssize_t y0, Py_ssize_t x0, Py_ssize_t h, Py_ssize_t w, int *d) {
    Py_ssize_t xa = x0 - 1, xb = x0 + 1, xc = x0 + 2 < w ? x0 + 2 : w - 2;
    Py_ssize_t ya = y0 - 1, yb = y0 + 1, yc = y0 + 2 < h ? y0 + 2 : h - 2;
    if (xb > w - 1) xb = w - 2;
    if (yb > h - 1) yb = h - 2;
#define I(y, x) ((int)img[(y) * w + (x)])
    int ha0 = I(ya, xb) - I(ya, xa), ha1 = I(ya, xc) - I(ya, x0);
    int h00 = I(y0, xb) - I(y0, xa), h01 = I(y0, xc) - I(y0, x0);
    int hb0 = I(yb, xb) - I(yb, xa), hb1 = I(yb, xc) - I(yb, x0);
    int hc0 = I(yc, xb) - I(yc, xa), hc1 = I(yc, xc) - I(yc, x0);
    int va0 = I(yb, xa) - I(ya, xa), v00 = I(yb, x0) - I(ya, x0);
    int vb0 = I(yb, xb) - I(ya, xb), vc0 = I(yb, xc) - I(ya, xc);
    int va1 = I(yc, xa) - I(y0, xa), v01 = I(yc, x0) - I(y0, x0);
    int vb1 = I(yc, xb) - I(y0, xb), vc1 = I(yc, xc) - I(y0, xc);
#undef I
    d[0] = ha0 + 2 * h00 + hb0;
    d[1] = va0 + 2 * v00 + vb0;
    d[2] = ha1 + 2 * h01 + hb1;
    d[3] = v00 + 2 * vb0 + vc0;
    d[4] = h00 + 2 * hb0 + hc0;
    d[5] = va1 + 2 * v01 + vb1;
    d[6] = h01 + 2 * hb1 + hc1;
    d[7] = v01 + 2 * vb1 + vc1;
}

/* parabola vertex offset in [-0.5, 0.5] around resp[idx] (0 at the ends) */
static inline double subpix(const double *resp, Py_ssize_t idx, Py_ssize_t m) {
    if (idx <= 0 || idx >= m - 1) return 0.0;
    double rl = resp[idx - 1], r0 = resp[idx], rr = resp[idx + 1];
    double den = rl - 2.0 * r0 + rr;
    if (!(den < -1e-6)) return 0.0;
    return pymin(pymax(0.5 * (rl - rr) / den, -0.5), 0.5);
}

/* |g.n| / I at sample j, I the mean grey level of its two neighbours */
static inline double log_contrast(const double *resp, const double *grey, Py_ssize_t j, Py_ssize_t m, double eps) {
    Py_ssize_t lo = j > 0 ? j - 1 : j, hi = j < m - 1 ? j + 1 : j;
    return resp[j] / (0.5 * (grey[lo] + grey[hi]) + eps);
}

/* from idx uphill on resp through samples of the same polarity to a local maximum */
static inline Py_ssize_t climb(const double *resp, const double *sgn, Py_ssize_t idx, Py_ssize_t m) {
    double sb = fsign(sgn[idx]);
    for (;;) {
        Py_ssize_t nxt = idx;
        if (idx > 0 && resp[idx - 1] > resp[nxt] && fsign(sgn[idx - 1]) == sb) nxt = idx - 1;
        if (idx < m - 1 && resp[idx + 1] > resp[nxt] && fsign(sgn[idx + 1]) == sb) nxt = idx + 1;
        if (nxt == idx) return idx;
        idx = nxt;
    }
}

/* site i's hypotheses into cand[i * kmax ...] / ncand[i]: off first, then the other valid local maxima of resp
 * of at least floor, strongest first (not best nor jb nor their neighbours); score (kmax) scratch */
static void hypotheses(const double *resp, const uint8_t *valid, Py_ssize_t m, Py_ssize_t search_range,
                       Py_ssize_t best, Py_ssize_t jb, double off, double floor_, double *cand, int64_t *ncand,
                       Py_ssize_t kmax, double *score) {
    cand[0] = off;
    Py_ssize_t nc = 1;
    for (Py_ssize_t j = 0; j < (kmax > 1 ? m : 0); j++) {
        Py_ssize_t db = j - best, dj = j - jb;
        if (!valid[j] || resp[j] < floor_ || (db < 0 ? -db : db) < 2 || (jb >= 0 && (dj < 0 ? -dj : dj) < 2))
            continue;
        if ((j > 0 && resp[j - 1] > resp[j]) || (j < m - 1 && resp[j + 1] >= resp[j]))
            continue;  // not a local maximum (a plateau counts once, at its left end)
        if (nc == kmax && resp[j] <= score[nc - 1]) continue;
        Py_ssize_t k = nc < kmax ? nc : kmax - 1;
        while (k > 1 && score[k - 1] < resp[j]) {
            if (k < kmax) {
                cand[k] = cand[k - 1];
                score[k] = score[k - 1];
            }
            k--;
        }
        cand[k] = (double)(j - search_range) + subpix(resp, j, m);
        score[k] = resp[j];
        nc = nc + 1 < kmax ? nc + 1 : kmax;
    }
    *ncand = nc;
}

typedef struct {
    const uint8_t *src;
    Py_ssize_t h, w, n, search_range, kmax;
    double grad_scale, contrast, cos_t, nearest_ratio, line_pair_px, line_pair_ratio, pair_log_eps, cand_ratio;
    int dark_only, climb;
    const double *uv, *normal;
    int8_t *state, *flags;
    double *x, *offset, *strength, *cand;
    int64_t *ncand;
} SearchArgs;

/* returns the matched count, -1 when out of memory */
static Py_ssize_t search_edges(const SearchArgs *s) {
    Py_ssize_t sr = s->search_range, m = 2 * sr + 1, h = s->h, w = s->w;
    double *resp = malloc(sizeof(double) * (size_t)(4 * m + s->kmax + 1));
    uint8_t *valid = malloc((size_t)m);
    if (!resp || !valid) {
        free(resp);
        free(valid);
        return -1;
    }
    double *sgn = resp + m, *grey = sgn + m, *score = grey + m;
    double cos2 = s->cos_t > 0 ? s->cos_t * s->cos_t : 0.0;
    int log_pair = s->pair_log_eps > 0.0;
    const uint8_t *src = s->src;
    Py_ssize_t matched = 0;
    int d[8];
    for (Py_ssize_t i = 0; i < s->n; i++) {
        s->x[2 * i] = s->uv[2 * i];
        s->x[2 * i + 1] = s->uv[2 * i + 1];
        s->offset[i] = 0.0;
        s->strength[i] = 0.0;
        if (s->flags) s->flags[i] = 0;
        if (s->state[i] != ST_OK) continue;
        double u0 = s->uv[2 * i], v0 = s->uv[2 * i + 1], nx = s->normal[2 * i], ny = s->normal[2 * i + 1];
        double ue0 = u0 - (double)sr * nx, ue1 = u0 + (double)sr * nx;
        double ve0 = v0 - (double)sr * ny, ve1 = v0 + (double)sr * ny;
        if (pymin(ue0, ue1) < 1.0 || pymax(ue0, ue1) > (double)w - 2.0 || pymin(ve0, ve1) < 1.0 ||
            pymax(ve0, ve1) > (double)h - 2.0) {
            s->state[i] = ST_OUT_OF_IMAGE;
            continue;
        }
        double max_mag2 = 0.0, best_score = -1.0;
        for (Py_ssize_t j = 0; j < m; j++) {
            double k = (double)(j - sr);
            double px = u0 + k * nx, py = v0 + k * ny;
            Py_ssize_t x0 = (Py_ssize_t)px, y0 = (Py_ssize_t)py;
            double ax = px - (double)x0, ay = py - (double)y0;
            double w00 = (1.0 - ax) * (1.0 - ay), w01 = ax * (1.0 - ay), w10 = (1.0 - ax) * ay, w11 = ax * ay;
            sobel_quad(src, y0, x0, h, w, d);
            double g0 = (w00 * d[0] + w01 * d[2] + w10 * d[4] + w11 * d[6]) * s->grad_scale;
            double g1 = (w00 * d[1] + w01 * d[3] + w10 * d[5] + w11 * d[7]) * s->grad_scale;
            double sg = g0 * nx + g1 * ny;
            double r = fabs(sg);
            double mg2 = g0 * g0 + g1 * g1;
            sgn[j] = sg;
            resp[j] = r;
            if (log_pair) {
                const uint8_t *row = src + y0 * w;
                grey[j] = w00 * (double)row[x0] + w01 * (double)row[x0 + 1] + w10 * (double)row[w + x0] +
                          w11 * (double)row[w + x0 + 1];
            }
            valid[j] = r >= s->contrast && r * r >= cos2 * mg2;
            max_mag2 = pymax(max_mag2, mg2);
            if (valid[j] && r > best_score) best_score = r;
        }
        Py_ssize_t best = -1;
        if (s->nearest_ratio < 1.0) {
            double best_near = -1.0;
            for (Py_ssize_t j = 0; j < m; j++)
                if (valid[j] && resp[j] >= s->nearest_ratio * best_score) {
                    Py_ssize_t dj = j - sr;
                    double sc = 1.0 + (double)sr - (double)(dj < 0 ? -dj : dj);
                    if (sc > best_near) {
                        best_near = sc;
                        best = j;
                    }
                }
        } else {
            for (Py_ssize_t j = 0; j < m; j++)
                if (valid[j] && (best < 0 || resp[j] > resp[best])) best = j;
        }
        if (best < 0) {
            s->state[i] = max_mag2 >= s->contrast * s->contrast ? ST_THRESHOLD : ST_NO_CONTRAST;
            continue;
        }
        Py_ssize_t jb = -1;
        double r0 = resp[best];
        if (s->climb) best = climb(resp, sgn, best, m);
        double sub = subpix(resp, best, m);
        double off = (double)(best - sr) + sub;
        int fl = fabs(sub) >= 0.5 ? 2 : 0;
        if (s->line_pair_px > 0) {
            double sb = fsign(sgn[best]);
            for (Py_ssize_t j = 0; j < m; j++) {
                Py_ssize_t dk = j - best < 0 ? best - j : j - best;
                if (!(valid[j] && fsign(sgn[j]) == -sb && (double)dk >= 1.5 && (double)dk <= s->line_pair_px))
                    continue;
                if (s->dark_only && isign(j - best) != -sb) continue;
                if (jb < 0 || resp[j] > resp[jb]) jb = j;
            }
            if (jb >= 0) {
                if (s->climb) jb = climb(resp, sgn, jb, m);
                int pair;
                if (log_pair)
                    pair = log_contrast(resp, grey, jb, m, s->pair_log_eps) >=
                           s->line_pair_ratio * log_contrast(resp, grey, best, m, s->pair_log_eps);
                else
                    pair = resp[jb] >= s->line_pair_ratio * resp[best];
                if (pair) {
                    off = 0.5 * (off + (double)(jb - sr) + subpix(resp, jb, m));
                    fl |= 1;
                }
            }
        }
        if (s->flags) s->flags[i] = (int8_t)fl;
        if (s->cand)
            hypotheses(resp, valid, m, sr, best, s->line_pair_px > 0 ? jb : -1, off, s->cand_ratio * best_score,
                       s->cand + s->kmax * i, s->ncand + i, s->kmax, score);
        s->offset[i] = off;
        s->strength[i] = r0;
        s->x[2 * i] = u0 + off * nx;
        s->x[2 * i + 1] = v0 + off * ny;
        matched++;
    }
    free(resp);
    free(valid);
    return matched;
}

static PyObject *py_search_edges(PyObject *self, PyObject *const *a, Py_ssize_t nargs) {
    static const char *fn = "search_edges";
    if (check_nargs(fn, nargs, 22) < 0) return NULL;
    Views vs = {.n = 0};
    SearchArgs s;
    Py_buffer *b, *uv;
    long long n, sr;
    PyObject *res = NULL;
    memset(&s, 0, sizeof s);
    if (!(b = arr(&vs, a[0], fn, "src", 'B', 0, 2, -1, -1, -1))) goto done;
    s.src = b->buf;
    s.h = b->shape[0];
    s.w = b->shape[1];
    if (get_double(a[1], fn, "grad_scale", &s.grad_scale) < 0 || get_long(a[2], fn, "n", &n) < 0) goto done;
    if (!(uv = arr(&vs, a[3], fn, "uv", 'd', 0, 2, -1, 2, -1))) goto done;
    if (n < 0 || check_rows(fn, "uv", uv, (Py_ssize_t)n) < 0) {
        if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "%s: n must be >= 0", fn);
        goto done;
    }
    s.n = (Py_ssize_t)n;
    s.uv = uv->buf;
#define NEED(idx, name, kind, wr, nd, d1)                                        \
    if (!(b = arr(&vs, a[idx], fn, name, kind, wr, nd, -1, d1, -1)) ||           \
        check_rows(fn, name, b, s.n) < 0)                                        \
        goto done;
    NEED(4, "normal", 'd', 0, 2, 2);
    s.normal = b->buf;
    NEED(5, "state", 'b', 1, 1, -1);
    s.state = b->buf;
    if (get_long(a[6], fn, "search_range", &sr) < 0 || get_double(a[7], fn, "contrast", &s.contrast) < 0 ||
        get_double(a[8], fn, "cos_t", &s.cos_t) < 0 || get_double(a[9], fn, "nearest_ratio", &s.nearest_ratio) < 0 ||
        get_double(a[10], fn, "line_pair_px", &s.line_pair_px) < 0 ||
        get_double(a[11], fn, "line_pair_ratio", &s.line_pair_ratio) < 0 ||
        get_bool(a[12], fn, "dark_only", &s.dark_only) < 0)
        goto done;
    if (sr < 0) {
        PyErr_Format(PyExc_ValueError, "%s: search_range must be >= 0", fn);
        goto done;
    }
    s.search_range = (Py_ssize_t)sr;
    if (s.n > 0 && (s.h < 4 || s.w < 4)) {  // the search line inside [1, size - 2] needs a 4x4 patch
        PyErr_Format(PyExc_ValueError, "%s: src is %zdx%zd, needs at least 4x4", fn, s.h, s.w);
        goto done;
    }
    NEED(13, "x", 'd', 1, 2, 2);
    s.x = b->buf;
    NEED(14, "offset", 'd', 1, 1, -1);
    s.offset = b->buf;
    NEED(15, "strength", 'd', 1, 1, -1);
    s.strength = b->buf;
    if (get_double(a[16], fn, "pair_log_eps", &s.pair_log_eps) < 0) goto done;
    if (a[17] != Py_None) {
        NEED(17, "flags", 'b', 1, 1, -1);
        s.flags = b->buf;
    }
    if (get_bool(a[18], fn, "climb", &s.climb) < 0) goto done;
    if ((a[19] == Py_None) != (a[20] == Py_None)) {
        PyErr_Format(PyExc_ValueError, "%s: cand and ncand go together", fn);
        goto done;
    }
    if (a[19] != Py_None) {
        NEED(19, "cand", 'd', 1, 2, -1);
        s.cand = b->buf;
        s.kmax = b->shape[1];
        if (s.kmax < 1) {
            PyErr_Format(PyExc_ValueError, "%s: cand needs at least one column", fn);
            goto done;
        }
        NEED(20, "ncand", 'q', 1, 1, -1);
        s.ncand = b->buf;
    }
#undef NEED
    if (get_double(a[21], fn, "cand_ratio", &s.cand_ratio) < 0) goto done;
    Py_ssize_t matched;
    Py_BEGIN_ALLOW_THREADS matched = search_edges(&s);
    Py_END_ALLOW_THREADS if (matched < 0) PyErr_NoMemory();
    else res = PyLong_FromSsize_t(matched);
done:
    views_release(&vs);
    return res;
}

/* ------------------------------------------------------------------------------------------------------------ */
/* the fit of one stage                                                                                          */

typedef struct {
    const double *T0, *P, *Q, *x, *edge_w, *cam, *cand, *normal, *uv;
    const int64_t *edge, *ncand;
    int8_t *state;
    double *work, *resid, *weight, *T_out, *cov_out;
    Py_ssize_t n, n_edge_w, K;
    double min_depth, max_disp_px, outlier_weight, inlier_max_px;
    long long min_fit;
    int last;
    IrlsParams irls;
    /* out */
    long long it;
    int ok;
    Py_ssize_t n_vis, n_ok;
    double rms;
} FitArgs;

/* 0, or -1 when out of memory */
static int fit_stage(FitArgs *s) {
    Py_ssize_t n = s->n, nm = 0;
    double T[16];
    memcpy(T, s->T0, sizeof T);
    memcpy(s->T_out, T, sizeof T);
    for (int k = 0; k < 36; k++) s->cov_out[k] = NAN;
    for (Py_ssize_t i = 0; i < n; i++)
        if (s->state[i] == ST_OK) {
            double *wk = s->work + 9 * nm;
            memcpy(wk, s->P + 3 * i, 3 * sizeof(double));
            memcpy(wk + 3, s->Q + 3 * i, 3 * sizeof(double));
            wk[6] = s->x[2 * i];
            wk[7] = s->x[2 * i + 1];
            wk[8] = s->edge_w[s->edge[i]];
            nm++;
        }
    s->it = 0;
    s->ok = 0;
    s->rms = NAN;
    if (nm >= s->min_fit && nm >= 6) {
        Py_ssize_t K = s->cand ? s->K : 0;
        /* Pm, Qm (3 nm), xm (2 nm), pw, r, w, disp / scratch (nm), J (6 nm), xk (2 K nm) */
        double *Pm = malloc(sizeof(double) * (size_t)nm * (3 + 3 + 2 + 1 + 1 + 1 + 1 + 6 + 2 * K));
        int64_t *nk = K ? malloc(sizeof(int64_t) * (size_t)nm) : NULL;
        if (!Pm || (K && !nk)) {
            free(Pm);
            free(nk);
            return -1;
        }
        double *Qm = Pm + 3 * nm, *xm = Qm + 3 * nm, *pw = xm + 2 * nm, *r = pw + nm, *w = r + nm, *tmp = w + nm;
        double *J = tmp + nm, *xk = J + 6 * nm;
        for (Py_ssize_t j = 0; j < nm; j++) {
            const double *wk = s->work + 9 * j;
            memcpy(Pm + 3 * j, wk, 3 * sizeof(double));
            memcpy(Qm + 3 * j, wk + 3, 3 * sizeof(double));
            xm[2 * j] = wk[6];
            xm[2 * j + 1] = wk[7];
            pw[j] = wk[8];
        }
        if (K) {
            Py_ssize_t j = 0;
            for (Py_ssize_t i = 0; i < n; i++)
                if (s->state[i] == ST_OK) {
                    nk[j] = s->ncand[i];
                    for (int64_t k = 0; k < s->ncand[i]; k++) {
                        xk[2 * (K * j + k)] = s->uv[2 * i] + s->cand[K * i + k] * s->normal[2 * i];
                        xk[2 * (K * j + k) + 1] = s->uv[2 * i + 1] + s->cand[K * i + k] * s->normal[2 * i + 1];
                    }
                    j++;
                }
        }
        int ok;
        long long it = irls(T, Pm, Qm, xm, pw, nm, s->cam, &s->irls, K ? xk : NULL, nk, K, &ok);
        if (it < 0) {
            free(Pm);
            free(nk);
            return -1;
        }
        s->it = it;
        double cov[36];
        for (Py_ssize_t j = 0; j < nm; j++) r[j] = w[j] = 0.0;
        for (int k = 0; k < 36; k++) cov[k] = NAN;
        if (s->last) {
            Rt m = {T, T + 3, 4, 4};
            line_residuals_into(m, Pm, Qm, xm, nm, s->cam, r, J);
            tukey(r, nm, s->irls.sigma_min, w, tmp);
            double H[36] = {0}, sw = 0.0, s2 = 0.0;
            for (int a = 0; a < 6; a++)
                for (int b = 0; b < 6; b++) {
                    double h = 0.0;
                    for (Py_ssize_t j = 0; j < nm; j++) h += J[6 * j + a] * (J[6 * j + b] * (w[j] * pw[j]));
                    H[6 * a + b] = h;
                }
            for (Py_ssize_t j = 0; j < nm; j++) {
                double wp = w[j] * pw[j];
                sw += wp;
                s2 += wp * r[j] * r[j];
            }
            s2 /= pymax(sw - 6.0, 1.0);
            double inv[36];
            if (det_inv6(H, inv))
                for (int k = 0; k < 36; k++) cov[k] = s2 * inv[k];
            else
                ok = 0;
        }
        if (ok) {
            // trust region in pixels: the fit may not move the model further than the search could see
            const double *T0 = s->T0;
            for (Py_ssize_t j = 0; j < nm; j++) {
                double X = Pm[3 * j], Y = Pm[3 * j + 1], Z = Pm[3 * j + 2], u1, v1, u0, v0;
                project1(T[0] * X + T[1] * Y + T[2] * Z + T[3], T[4] * X + T[5] * Y + T[6] * Z + T[7],
                         T[8] * X + T[9] * Y + T[10] * Z + T[11], s->cam, s->min_depth, &u1, &v1);
                project1(T0[0] * X + T0[1] * Y + T0[2] * Z + T0[3], T0[4] * X + T0[5] * Y + T0[6] * Z + T0[7],
                         T0[8] * X + T0[9] * Y + T0[10] * Z + T0[11], s->cam, s->min_depth, &u0, &v0);
                double du = u1 - u0, dv = v1 - v0;
                J[j] = sqrt(du * du + dv * dv);  // J: free now, the displacements
            }
            double med = median(J, nm, 1, tmp);
            if (!(isfinite(med) && med <= s->max_disp_px)) ok = 0;
        }
        if (ok) memcpy(s->T_out, T, sizeof T);
        if (s->last && ok) {
            memcpy(s->cov_out, cov, sizeof cov);
            Py_ssize_t j = 0, ng = 0;
            double se = 0.0;
            for (Py_ssize_t i = 0; i < n; i++)
                if (s->state[i] == ST_OK) {
                    if (w[j] < s->outlier_weight || fabs(r[j]) > s->inlier_max_px)
                        s->state[i] = ST_OUTLIER;
                    else {
                        se += r[j] * r[j];
                        ng++;
                    }
                    s->resid[j] = r[j];
                    s->weight[j] = w[j];
                    j++;
                }
            s->rms = ng > 0 ? sqrt(se / (double)ng) : NAN;
        }
        s->ok = ok;
        free(Pm);
        free(nk);
    }
    if (s->last && !s->ok)
        for (Py_ssize_t i = 0; i < n; i++)
            if (s->state[i] == ST_OK) s->state[i] = ST_OUTLIER;
    s->n_vis = 0;
    s->n_ok = 0;
    if (s->last)
        for (Py_ssize_t i = 0; i < n; i++) {
            if (s->state[i] <= ST_OUTLIER) s->n_vis++;
            if (s->state[i] == ST_OK) s->n_ok++;
        }
    return 0;
}

static PyObject *py_fit_stage(PyObject *self, PyObject *const *a, Py_ssize_t nargs) {
    static const char *fn = "fit_stage";
    if (check_nargs(fn, nargs, 31) < 0) return NULL;
    Views vs = {.n = 0};
    FitArgs s;
    Py_buffer *b, *ew;
    long long n, min_sites;
    PyObject *res = NULL;
    memset(&s, 0, sizeof s);
    if (!(b = arr(&vs, a[0], fn, "T0", 'd', 0, 2, 4, 4, -1))) goto done;
    s.T0 = b->buf;
    if (get_long(a[1], fn, "n", &n) < 0) goto done;
    if (n < 0) {
        PyErr_Format(PyExc_ValueError, "%s: n must be >= 0", fn);
        goto done;
    }
    s.n = (Py_ssize_t)n;
#define NEED(idx, name, kind, wr, nd, d1, d2)                                    \
    if (!(b = arr(&vs, a[idx], fn, name, kind, wr, nd, -1, d1, d2)) ||           \
        check_rows(fn, name, b, s.n) < 0)                                        \
        goto done;
    NEED(2, "P", 'd', 0, 2, 3, -1);
    s.P = b->buf;
    NEED(3, "Q", 'd', 0, 2, 3, -1);
    s.Q = b->buf;
    NEED(4, "x", 'd', 0, 2, 2, -1);
    s.x = b->buf;
    NEED(5, "state", 'b', 1, 1, -1, -1);
    s.state = b->buf;
    NEED(6, "edge", 'q', 0, 1, -1, -1);
    s.edge = b->buf;
    if (!(ew = arr(&vs, a[7], fn, "edge_w", 'd', 0, 1, -1, -1, -1))) goto done;
    s.edge_w = ew->buf;
    for (Py_ssize_t i = 0; i < s.n; i++)
        if (s.state[i] == ST_OK && (s.edge[i] < 0 || s.edge[i] >= ew->shape[0])) {
            PyErr_Format(PyExc_ValueError, "%s: edge[%zd] = %lld is not an index of edge_w", fn, i,
                         (long long)s.edge[i]);
            goto done;
        }
    if (!(b = arr(&vs, a[8], fn, "cam", 'd', 0, 1, 10, -1, -1))) goto done;
    s.cam = b->buf;
    if (get_double(a[9], fn, "min_depth", &s.min_depth) < 0 ||
        get_long(a[10], fn, "max_iterations", &s.irls.max_iterations) < 0 ||
        get_double(a[11], fn, "sigma_min", &s.irls.sigma_min) < 0 ||
        get_double(a[12], fn, "lm_lambda", &s.irls.lm_lambda) < 0 ||
        get_double(a[13], fn, "stop_px", &s.irls.stop_px) < 0 ||
        get_double(a[14], fn, "max_step", &s.irls.max_step) < 0 ||
        get_double(a[15], fn, "rho_max", &s.irls.rho_max) < 0 || get_long(a[16], fn, "min_fit", &s.min_fit) < 0 ||
        get_double(a[17], fn, "max_disp_px", &s.max_disp_px) < 0 || get_bool(a[18], fn, "last", &s.last) < 0 ||
        get_double(a[19], fn, "outlier_weight", &s.outlier_weight) < 0 ||
        get_double(a[20], fn, "inlier_max_px", &s.inlier_max_px) < 0 ||
        get_long(a[21], fn, "min_sites", &min_sites) < 0)
        goto done;
    NEED(22, "work", 'd', 1, 3, 3, 3);
    s.work = b->buf;
    NEED(23, "resid", 'd', 1, 1, -1, -1);
    s.resid = b->buf;
    NEED(24, "weight", 'd', 1, 1, -1, -1);
    s.weight = b->buf;
    if (!(b = arr(&vs, a[25], fn, "T_out", 'd', 1, 2, 4, 4, -1))) goto done;
    s.T_out = b->buf;
    if (!(b = arr(&vs, a[26], fn, "cov_out", 'd', 1, 2, 6, 6, -1))) goto done;
    s.cov_out = b->buf;
    int given = (a[27] != Py_None) + (a[28] != Py_None) + (a[29] != Py_None) + (a[30] != Py_None);
    if (given != 0 && given != 4) {
        PyErr_Format(PyExc_ValueError, "%s: cand, ncand, normal and uv go together", fn);
        goto done;
    }
    if (given) {
        NEED(27, "cand", 'd', 0, 2, -1, -1);
        s.cand = b->buf;
        s.K = b->shape[1];
        NEED(28, "ncand", 'q', 0, 1, -1, -1);
        s.ncand = b->buf;
        for (Py_ssize_t i = 0; i < s.n; i++)
            if (s.state[i] == ST_OK && (s.ncand[i] < 0 || s.ncand[i] > s.K)) {
                PyErr_Format(PyExc_ValueError, "%s: ncand[%zd] is not in [0, %zd]", fn, i, s.K);
                goto done;
            }
        NEED(29, "normal", 'd', 0, 2, 2, -1);
        s.normal = b->buf;
        NEED(30, "uv", 'd', 0, 2, 2, -1);
        s.uv = b->buf;
    }
#undef NEED
    int rc;
    Py_BEGIN_ALLOW_THREADS rc = fit_stage(&s);
    Py_END_ALLOW_THREADS if (rc < 0) PyErr_NoMemory();
    else res = Py_BuildValue("LNnnd", s.it, PyBool_FromLong(s.ok), s.n_vis, s.n_ok, s.rms);
done:
    views_release(&vs);
    return res;
}

/* ------------------------------------------------------------------------------------------------------------ */
/* robust.py's entry points                                                                                      */

static PyObject *py_irls(PyObject *self, PyObject *const *a, Py_ssize_t nargs) {
    static const char *fn = "irls";
    if (check_nargs(fn, nargs, 15) < 0) return NULL;
    Views vs = {.n = 0};
    IrlsParams p;
    Py_buffer *b, *Pv;
    const double *P, *Q, *pw, *cam, *xk = NULL;
    const int64_t *nk = NULL;
    double *x, *T;
    Py_ssize_t n, K = 0;
    PyObject *res = NULL;
    if ((a[12] == Py_None) != (a[13] == Py_None)) {
        PyErr_Format(PyExc_ValueError, "%s: xk and nk go together", fn);
        return NULL;
    }
    int assoc = a[12] != Py_None;
    if (!(b = arr(&vs, a[0], fn, "T0", 'd', 0, 2, 4, 4, -1))) goto done;
    const double *T0 = b->buf;
    if (!(Pv = arr(&vs, a[1], fn, "P", 'd', 0, 2, -1, 3, -1))) goto done;
    n = Pv->shape[0];
    P = Pv->buf;
    if (!(b = arr(&vs, a[2], fn, "Q", 'd', 0, 2, n, 3, -1))) goto done;
    Q = b->buf;
    if (!(b = arr(&vs, a[3], fn, "x", 'd', assoc, 2, n, 2, -1))) goto done;  // re-association writes x
    x = b->buf;
    if (!(b = arr(&vs, a[4], fn, "prior_w", 'd', 0, 1, n, -1, -1))) goto done;
    pw = b->buf;
    if (!(b = arr(&vs, a[5], fn, "cam", 'd', 0, 1, 10, -1, -1))) goto done;
    cam = b->buf;
    if (get_long(a[6], fn, "max_iterations", &p.max_iterations) < 0 ||
        get_double(a[7], fn, "sigma_min", &p.sigma_min) < 0 || get_double(a[8], fn, "lm_lambda", &p.lm_lambda) < 0 ||
        get_double(a[9], fn, "stop_px", &p.stop_px) < 0 || get_double(a[10], fn, "max_step", &p.max_step) < 0 ||
        get_double(a[11], fn, "rho_max", &p.rho_max) < 0)
        goto done;
    if (assoc) {
        if (!(b = arr(&vs, a[12], fn, "xk", 'd', 0, 3, n, -1, 2))) goto done;
        xk = b->buf;
        K = b->shape[1];
        if (!(b = arr(&vs, a[13], fn, "nk", 'q', 0, 1, n, -1, -1))) goto done;
        nk = b->buf;
        for (Py_ssize_t i = 0; i < n; i++)
            if (nk[i] < 0 || nk[i] > K) {
                PyErr_Format(PyExc_ValueError, "%s: nk[%zd] is not in [0, %zd]", fn, i, K);
                goto done;
            }
    }
    if (!(b = arr(&vs, a[14], fn, "T_out", 'd', 1, 2, 4, 4, -1))) goto done;
    T = b->buf;
    memmove(T, T0, 16 * sizeof(double));
    int ok;
    long long it;
    Py_BEGIN_ALLOW_THREADS it = irls(T, P, Q, x, pw, n, cam, &p, xk, nk, K, &ok);
    Py_END_ALLOW_THREADS if (it < 0) PyErr_NoMemory();
    else res = Py_BuildValue("LN", it, PyBool_FromLong(ok));
done:
    views_release(&vs);
    return res;
}

static PyObject *py_line_residuals(PyObject *self, PyObject *const *a, Py_ssize_t nargs) {
    static const char *fn = "line_residuals";
    if (check_nargs(fn, nargs, 8) < 0) return NULL;
    Views vs = {.n = 0};
    Py_buffer *b, *Pv, *Rv, *tv, *Qv, *xv, *cv, *rv;
    PyObject *res = NULL;
    if (!(Rv = arr(&vs, a[0], fn, "R", 'd', 0, 2, 3, 3, -1)) || !(tv = arr(&vs, a[1], fn, "t", 'd', 0, 1, 3, -1, -1)) ||
        !(Pv = arr(&vs, a[2], fn, "P", 'd', 0, 2, -1, 3, -1)))
        goto done;
    Py_ssize_t n = Pv->shape[0];
    if (!(Qv = arr(&vs, a[3], fn, "Q", 'd', 0, 2, n, 3, -1)) || !(xv = arr(&vs, a[4], fn, "x", 'd', 0, 2, n, 2, -1)) ||
        !(cv = arr(&vs, a[5], fn, "cam", 'd', 0, 1, 10, -1, -1)) ||
        !(rv = arr(&vs, a[6], fn, "r", 'd', 1, 1, n, -1, -1)) || !(b = arr(&vs, a[7], fn, "J", 'd', 1, 2, n, 6, -1)))
        goto done;
    Rt m = {Rv->buf, tv->buf, 3, 1};
    Py_BEGIN_ALLOW_THREADS line_residuals_into(m, Pv->buf, Qv->buf, xv->buf, n, cv->buf, rv->buf, b->buf);
    Py_END_ALLOW_THREADS res = Py_NewRef(Py_None);
done:
    views_release(&vs);
    return res;
}

static PyMethodDef methods[] = {
    {"sample_sites", (PyCFunction)(void (*)(void))py_sample_sites, METH_FASTCALL,
     "sample_sites(seg, fn, R, t, cam, min_depth, width, height, bounds, z_near, step, margin, max_per_edge, rmax2, "
     "use_occ, occ, occ_start, occ_centers, stale, refresh_fraction, centroid, P, Q, edge, uv, normal, state) -> n "
     "(fused.sample_sites_nb)"},
    {"search_edges", (PyCFunction)(void (*)(void))py_search_edges, METH_FASTCALL,
     "search_edges(src, grad_scale, n, uv, normal, state, search_range, contrast, cos_t, nearest_ratio, "
     "line_pair_px, line_pair_ratio, dark_only, x, offset, strength, pair_log_eps, flags, climb, cand, ncand, "
     "cand_ratio) -> matched (fused.search_edges_nb)"},
    {"fit_stage", (PyCFunction)(void (*)(void))py_fit_stage, METH_FASTCALL,
     "fit_stage(T0, n, P, Q, x, state, edge, edge_w, cam, min_depth, max_iterations, sigma_min, lm_lambda, stop_px, "
     "max_step, rho_max, min_fit, max_disp_px, last, outlier_weight, inlier_max_px, min_sites, work, resid, weight, "
     "T_out, cov_out, cand, ncand, normal, uv) -> (iterations, ok, n_visible, n_ok, residual_px) "
     "(fused.fit_stage_nb)"},
    {"irls", (PyCFunction)(void (*)(void))py_irls, METH_FASTCALL,
     "irls(T0, P, Q, x, prior_w, cam, max_iterations, sigma_min, lm_lambda, stop_px, max_step, rho_max, xk, nk, "
     "T_out) -> (iterations, ok) (robust._irls_nb)"},
    {"line_residuals", (PyCFunction)(void (*)(void))py_line_residuals, METH_FASTCALL,
     "line_residuals(R, t, P, Q, x, cam, r, J) -> None (robust._line_residuals_nb)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels", "The edge tracker's C kernels (see _kernels.c and tracker/fused.py).", -1,
    methods,
};

PyMODINIT_FUNC PyInit__kernels(void) {
    PyObject *m = PyModule_Create(&module);
    if (!m) return NULL;
    if (PyModule_AddIntConstant(m, "OK", ST_OK) < 0 || PyModule_AddIntConstant(m, "NO_CONTRAST", ST_NO_CONTRAST) < 0 ||
        PyModule_AddIntConstant(m, "THRESHOLD", ST_THRESHOLD) < 0 ||
        PyModule_AddIntConstant(m, "OUTLIER", ST_OUTLIER) < 0 ||
        PyModule_AddIntConstant(m, "OCCLUDED", ST_OCCLUDED) < 0 ||
        PyModule_AddIntConstant(m, "OUT_OF_IMAGE", ST_OUT_OF_IMAGE) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
