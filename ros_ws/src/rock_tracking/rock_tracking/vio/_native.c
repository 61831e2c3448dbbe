/* The VIO's C kernels (issue 28 §2): the EKF propagation through a frame's IMU steps and the gyro integration
 * between two frames.  Their numpy versions spent most of their ~0.4 and ~0.25 ms a frame in the per-call
 * overhead of small arrays.
 *
 * propagate(R, p, v, ba, bg, P, omega_s, dts, gyro, accel, g, use_acc, tau_acc, tau, ng, nbg, na, nba, qv)
 * works in place on R (3x3), p, v, omega_s (3) and P (n x n, n >= 15), all C-contiguous float64 (the Python
 * wrapper rock_tracking.vio.kernels.propagate checks shapes, dtypes and finiteness and drops the steps with
 * dt <= 0).  The mean (R, p, v, omega_s) is the wrapper's former Python-float arithmetic operation for operation
 * (the same bits: no FMA contraction under -std=c11, the same libm exp / sin / cos); the covariance takes
 * P <- F P F^T + Q per step with F's zeros skipped, so it differs from numpy's dense matmul by rounding only.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    Py_buffer view;
    int held;
} Buf;

/* a C-contiguous buffer of 8-byte items of ``format`` ("d": float64, "q" / "l": int64) with ``want`` items (-1: any) */
static int get_buf_as(PyObject *obj, Buf *b, int writable, Py_ssize_t want, const char *name, int integer) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &b->view, flags) != 0) return -1;
    b->held = 1;
    const char *f = b->view.format;
    int ok = b->view.itemsize == 8 && f != NULL &&
             (integer ? (strcmp(f, "q") == 0 || strcmp(f, "l") == 0) : strcmp(f, "d") == 0);
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "VIO kernel: %s must be %s", name, integer ? "int64" : "float64");
        return -1;
    }
    if (want >= 0 && b->view.len != want * 8) {
        PyErr_Format(PyExc_ValueError, "VIO kernel: %s has %zd values, expected %zd", name, b->view.len / 8, want);
        return -1;
    }
    return 0;
}

static int get_buf(PyObject *obj, Buf *b, int writable, Py_ssize_t want, const char *name) {
    return get_buf_as(obj, b, writable, want, name, 0);
}

static void release(Buf *b, int n) {
    for (int i = 0; i < n; i++)
        if (b[i].held) PyBuffer_Release(&b[i].view);
}

/* exp(hat(w)) (the Python _exp3) */
static void exp3(double wx, double wy, double wz, double E[9]) {
    double th2 = wx * wx + wy * wy + wz * wz;
    double th = sqrt(th2);
    double a, b;
    if (th < 1e-6) {
        a = 1.0 - th2 / 6.0;
        b = 0.5 - th2 / 24.0;
    } else {
        a = sin(th) / th;
        b = (1.0 - cos(th)) / th2;
    }
    E[0] = 1.0 + b * (wx * wx - th2);
    E[1] = -a * wz + b * wx * wy;
    E[2] = a * wy + b * wx * wz;
    E[3] = a * wz + b * wx * wy;
    E[4] = 1.0 + b * (wy * wy - th2);
    E[5] = -a * wx + b * wy * wz;
    E[6] = -a * wy + b * wx * wz;
    E[7] = a * wx + b * wy * wz;
    E[8] = 1.0 + b * (wz * wz - th2);
}

/* out = A @ B (the Python _mul3: each entry summed left to right); out may not alias A or B */
static void mul3(const double A[9], const double B[9], double out[9]) {
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            out[3 * r + c] = A[3 * r] * B[c] + A[3 * r + 1] * B[3 + c] + A[3 * r + 2] * B[6 + c];
}

static PyObject *py_propagate(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[11];
    int use_acc;
    double tau_acc, tau, ng, nbg, na, nba, qv;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOOpddddddd", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7],
                          &o[8], &o[9], &o[10], &use_acc, &tau_acc, &tau, &ng, &nbg, &na, &nba, &qv))
        return NULL;
    Buf b[11];
    memset(b, 0, sizeof b);
    static const char *names[11] = {"R", "p", "v", "ba", "bg", "P", "omega_s", "dts", "gyro", "accel", "g"};
    static const int writable[11] = {1, 1, 1, 0, 0, 1, 1, 0, 0, 0, 0};
    static const Py_ssize_t sizes[11] = {9, 3, 3, 3, 3, -1, 3, -1, -1, -1, 3};
    for (int i = 0; i < 11; i++) {
        if (get_buf(o[i], &b[i], writable[i], sizes[i], names[i]) != 0) {
            release(b, 11);
            return NULL;
        }
    }
    Py_ssize_t m = b[7].view.len / 8;
    Py_ssize_t nn = b[5].view.len / 8;
    Py_ssize_t n = (Py_ssize_t)llround(sqrt((double)nn));
    if (n * n != nn || n < 15 || b[8].view.len != m * 24 || b[9].view.len != m * 24) {
        PyErr_SetString(PyExc_ValueError, "propagate: P must be n x n (n >= 15), gyro / accel (M, 3) for M steps");
        release(b, 11);
        return NULL;
    }
    double *R = b[0].view.buf, *p = b[1].view.buf, *v = b[2].view.buf, *P = b[5].view.buf, *om = b[6].view.buf;
    const double *ba = b[3].view.buf, *bg = b[4].view.buf, *d = b[7].view.buf, *G = b[8].view.buf;
    const double *A = b[9].view.buf, *g = b[10].view.buf;
    double *T = NULL, *F = NULL;
    int *nzc = NULL, *nzk = NULL;
    if (m > 0) {
        T = malloc((size_t)(2 * nn) * sizeof(double));
        nzc = malloc((size_t)n * sizeof(int));
        nzk = malloc((size_t)(n * n) * sizeof(int));
        if (T == NULL || nzc == NULL || nzk == NULL) {
            free(T);
            free(nzc);
            free(nzk);
            release(b, 11);
            return PyErr_NoMemory();
        }
        F = T + nn;
    }
    Py_BEGIN_ALLOW_THREADS;
    if (m > 0) {
        double Rl[9], E[9], Rn[9];
        memcpy(Rl, R, sizeof Rl);
        double pl[3] = {p[0], p[1], p[2]}, vl[3] = {v[0], v[1], v[2]};
        double q_v = use_acc ? na * na + qv * qv : qv * qv;
        double wx = 0.0, wy = 0.0, wz = 0.0;
        for (Py_ssize_t s = 0; s < m; s++) {
            double dt = d[s];
            wx = G[3 * s] - bg[0];
            wy = G[3 * s + 1] - bg[1];
            wz = G[3 * s + 2] - bg[2];
            double fx = A[3 * s] - ba[0], fy = A[3 * s + 1] - ba[1], fz = A[3 * s + 2] - ba[2];
            double ac[3];
            for (int r = 0; r < 3; r++) ac[r] = Rl[3 * r] * fx + Rl[3 * r + 1] * fy + Rl[3 * r + 2] * fz;
            /* the error-state transition of this step, with the rotation before it */
            memset(F, 0, (size_t)nn * sizeof(double));
            for (Py_ssize_t i = 0; i < n; i++) F[i * n + i] = 1.0;
            for (int r = 0; r < 3; r++) {
                for (int c = 0; c < 3; c++) F[r * n + 12 + c] = Rl[3 * r + c] * -dt;
                F[(3 + r) * n + 6 + r] = dt;
            }
            if (use_acc) {
                double ad0 = ac[0] * dt, ad1 = ac[1] * dt, ad2 = ac[2] * dt;
                F[6 * n + 1] = ad2;
                F[6 * n + 2] = -ad1;
                F[7 * n + 0] = -ad2;
                F[7 * n + 2] = ad0;
                F[8 * n + 0] = ad1;
                F[8 * n + 1] = -ad0;
                for (int r = 0; r < 3; r++)
                    for (int c = 0; c < 3; c++) F[(6 + r) * n + 9 + c] = Rl[3 * r + c] * -dt;
                double kd = 1.0;
                if (tau_acc > 0) {
                    kd = exp(-dt / tau_acc);
                    for (int r = 6; r < 9; r++)
                        for (Py_ssize_t c = 0; c < n; c++) F[r * n + c] *= kd;
                }
                double aj[3] = {ac[0] + g[0], ac[1] + g[1], ac[2] + g[2]};
                for (int j = 0; j < 3; j++) {
                    pl[j] = pl[j] + vl[j] * dt + 0.5 * aj[j] * dt * dt;
                    vl[j] = vl[j] + aj[j] * dt;
                }
                if (tau_acc > 0)
                    for (int j = 0; j < 3; j++) vl[j] = vl[j] * kd;
            } else {
                double decay = exp(-dt / tau);
                for (int j = 0; j < 3; j++) F[(6 + j) * n + 6 + j] = decay;
                for (int j = 0; j < 3; j++) {
                    pl[j] = pl[j] + vl[j] * dt;
                    vl[j] = vl[j] * decay;
                }
            }
            exp3(wx * dt, wy * dt, wz * dt, E);
            mul3(Rl, E, Rn);
            memcpy(Rl, Rn, sizeof Rl);
            /* F's non-zeros per row */
            for (Py_ssize_t i = 0; i < n; i++) {
                int c = 0;
                for (Py_ssize_t k = 0; k < n; k++)
                    if (F[i * n + k] != 0.0) nzk[i * n + c++] = (int)k;
                nzc[i] = c;
            }
            /* T = F P, then P = T F^T + Q */
            for (Py_ssize_t i = 0; i < n; i++) {
                double *Ti = T + i * n;
                for (Py_ssize_t j = 0; j < n; j++) Ti[j] = 0.0;
                for (int c = 0; c < nzc[i]; c++) {
                    int k = nzk[i * n + c];
                    double f = F[i * n + k];
                    const double *Pk = P + (Py_ssize_t)k * n;
                    for (Py_ssize_t j = 0; j < n; j++) Ti[j] += f * Pk[j];
                }
            }
            for (Py_ssize_t i = 0; i < n; i++) {
                const double *Ti = T + i * n;
                for (Py_ssize_t j = 0; j < n; j++) {
                    double acc = 0.0;
                    for (int c = 0; c < nzc[j]; c++) {
                        int k = nzk[j * n + c];
                        acc += Ti[k] * F[j * n + k];
                    }
                    P[i * n + j] = acc;
                }
            }
            for (int r = 0; r < 3; r++) {
                P[r * n + r] += ng * ng * dt;
                P[(6 + r) * n + 6 + r] += q_v * dt;
                P[(12 + r) * n + 12 + r] += nbg * nbg * dt;
                if (use_acc) P[(9 + r) * n + 9 + r] += nba * nba * dt;
            }
        }
        memcpy(R, Rl, sizeof Rl);
        for (int j = 0; j < 3; j++) {
            p[j] = pl[j];
            v[j] = vl[j];
            om[j] = Rl[3 * j] * wx + Rl[3 * j + 1] * wy + Rl[3 * j + 2] * wz;
        }
    }
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = i + 1; j < n; j++) {
            double s = 0.5 * (P[i * n + j] + P[j * n + i]);
            P[i * n + j] = s;
            P[j * n + i] = s;
        }
    Py_END_ALLOW_THREADS;
    free(T);
    free(nzc);
    free(nzk);
    release(b, 11);
    Py_RETURN_NONE;
}


/* the rows of g (N x 3) at time tq [ns] by linear interpolation in t (held outside the samples): ImuBuffer._interp */
static void interp_row(const long long *t, const double *g, Py_ssize_t N, long long tq, double out[3]) {
    if (tq <= t[0]) {
        for (int c = 0; c < 3; c++) out[c] = g[c];
    } else if (tq >= t[N - 1]) {
        for (int c = 0; c < 3; c++) out[c] = g[3 * (N - 1) + c];
    } else {
        Py_ssize_t lo = 0, hi = N; /* the first j with t[j] >= tq (searchsorted, side left) */
        while (lo < hi) {
            Py_ssize_t mid = lo + (hi - lo) / 2;
            if (t[mid] < tq)
                lo = mid + 1;
            else
                hi = mid;
        }
        Py_ssize_t j = lo;
        double a = (double)(tq - t[j - 1]) / (double)(t[j] - t[j - 1]);
        for (int c = 0; c < 3; c++) out[c] = (1 - a) * g[3 * (j - 1) + c] + a * g[3 * j + c];
    }
}

/* integrate(t, g, a, t0, t1, i0, i1, bias, R_out, dts, g_mid, a_mid) -> (max_gap_s, max_rate, finite)
 * ImuBuffer.integrate's arithmetic over the samples t[i0:i1] strictly inside (t0, t1) (the caller's searchsorted)
 * and the interpolated ends: fills the body rotation R_out (3x3, the product of exponentials of the bias-corrected
 * mid-point rates times the step lengths), the steps' dts (m+1), mid-point gyro (m+1, 3, bias subtracted) and
 * accelerometer (m+1, 3); finite is False (R_out untouched) when the rotation steps hold a NaN or inf. */
static PyObject *py_integrate(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[8];
    long long t0, t1;
    Py_ssize_t i0, i1;
    if (!PyArg_ParseTuple(args, "OOOLLnnOOOOO", &o[0], &o[1], &o[2], &t0, &t1, &i0, &i1, &o[3], &o[4], &o[5], &o[6],
                          &o[7]))
        return NULL;
    Buf b[8];
    memset(b, 0, sizeof b);
    static const char *names[8] = {"t", "gyro", "accel", "bias", "R", "dts", "gyro_mid", "accel_mid"};
    static const int writable[8] = {0, 0, 0, 0, 1, 1, 1, 1};
    Py_ssize_t m = i1 - i0;
    for (int i = 0; i < 8; i++) {
        Py_ssize_t want = i == 3 ? 3 : i == 4 ? 9 : i == 5 ? m + 1 : i >= 6 ? 3 * (m + 1) : -1;
        if (get_buf_as(o[i], &b[i], writable[i], want, names[i], i == 0) != 0) {
            release(b, 8);
            return NULL;
        }
    }
    Py_ssize_t N = b[0].view.len / 8;
    if (N < 1 || b[1].view.len != 24 * N || b[2].view.len != 24 * N || i0 < 0 || m < 0 || i1 > N || t1 <= t0) {
        PyErr_SetString(PyExc_ValueError, "integrate: t (N,), gyro / accel (N, 3), 0 <= i0 <= i1 <= N, t0 < t1");
        release(b, 8);
        return NULL;
    }
    const long long *t = b[0].view.buf;
    const double *g = b[1].view.buf, *acc = b[2].view.buf, *bias = b[3].view.buf;
    double *R = b[4].view.buf, *dts = b[5].view.buf, *gm = b[6].view.buf, *am = b[7].view.buf;
    double max_gap = 0.0, rate = 0.0;
    int finite = 1;
    Py_BEGIN_ALLOW_THREADS;
    /* row k of the interval (0: t0, 1..m: the samples, m+1: t1): time [s], gyro minus bias, accel */
    double prev_t = (double)t0 * 1e-9, prev_g[3], prev_a[3], cur_g[3], cur_a[3];
    interp_row(t, g, N, t0, prev_g);
    interp_row(t, acc, N, t0, prev_a);
    for (int c = 0; c < 3; c++) prev_g[c] -= bias[c];
    double steps_sum = 0.0;
    double n0 = sqrt(prev_g[0] * prev_g[0] + prev_g[1] * prev_g[1] + prev_g[2] * prev_g[2]);
    rate = n0;
    int extrap = t[N - 1] < t1;
    long long prev_inner = t0;
    for (Py_ssize_t k = 0; k <= m; k++) {
        double cur_t;
        long long inner;
        if (k < m) {
            Py_ssize_t s = i0 + k;
            cur_t = (double)t[s] * 1e-9;
            for (int c = 0; c < 3; c++) {
                cur_g[c] = g[3 * s + c] - bias[c];
                cur_a[c] = acc[3 * s + c];
            }
            inner = t[s];
        } else {
            cur_t = (double)t1 * 1e-9;
            interp_row(t, g, N, t1, cur_g);
            interp_row(t, acc, N, t1, cur_a);
            for (int c = 0; c < 3; c++) cur_g[c] -= bias[c];
            inner = extrap ? t[N - 1] : t1;
        }
        double nk = sqrt(cur_g[0] * cur_g[0] + cur_g[1] * cur_g[1] + cur_g[2] * cur_g[2]);
        if (nk > rate || nk != nk) rate = nk;
        double dt = cur_t - prev_t;
        dts[k] = dt;
        for (int c = 0; c < 3; c++) {
            gm[3 * k + c] = 0.5 * (cur_g[c] + prev_g[c]);
            am[3 * k + c] = 0.5 * (cur_a[c] + prev_a[c]);
            steps_sum += gm[3 * k + c] * dt;
        }
        double gap = ((double)inner - (double)prev_inner) * 1e-9;
        if (k == 0 || gap > max_gap) max_gap = gap;
        prev_inner = inner;
        prev_t = cur_t;
        for (int c = 0; c < 3; c++) {
            prev_g[c] = cur_g[c];
            prev_a[c] = cur_a[c];
        }
    }
    if (extrap) {
        double tail = (double)(t1 - t[N - 1]) * 1e-9;
        if (tail > max_gap) max_gap = tail;
    }
    if (!isfinite(steps_sum)) {
        finite = 0;
    } else {
        double Rl[9] = {1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0}, E[9], Rn[9];
        for (Py_ssize_t k = 0; k <= m; k++) {
            double dt = dts[k];
            exp3(gm[3 * k] * dt, gm[3 * k + 1] * dt, gm[3 * k + 2] * dt, E);
            mul3(Rl, E, Rn);
            memcpy(Rl, Rn, sizeof Rl);
        }
        memcpy(R, Rl, sizeof Rl);
    }
    Py_END_ALLOW_THREADS;
    release(b, 8);
    return Py_BuildValue("ddO", max_gap, rate, finite ? Py_True : Py_False);
}

static PyMethodDef methods[] = {
    {"propagate", py_propagate, METH_VARARGS,
     "propagate(R, p, v, ba, bg, P, omega_s, dts, gyro, accel, g, use_acc, tau_acc, tau, ng, nbg, na, nba, qv): "
     "the EKF propagation in place (see rock_tracking.vio.kernels.propagate)"},
    {"integrate", py_integrate, METH_VARARGS,
     "integrate(t, gyro, accel, t0, t1, i0, i1, bias, R, dts, gyro_mid, accel_mid) -> (max_gap_s, max_rate, finite): "
     "the gyro integration between two frames (see rock_tracking.vio.imu.ImuBuffer.integrate)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_native", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__native(void) { return PyModule_Create(&module); }
