/* The overlay renderer's kernels (rock_tracking.overlay._splat): chunk culling, z-buffer splatting, the occluder
 * floor, the integer blend, the point spacing / proximity searches of the layer index and the plumb_bob
 * projection. Plain C on buffers (issue 28 §2: the renderer process loads no numba / LLVM).
 *
 * The Python wrappers in rock_tracking/overlay/splat.py check dtypes, shapes and C-contiguity; the sizes passed
 * here are checked against the buffers again, so a wrong call is an error, never a write out of bounds. Every
 * loop runs without the GIL. The arithmetic is the one the numba kernels did, operation for operation (float64
 * geometry, float32 depths), so the rasters are the same bit for bit (no -ffast-math: no reassociation, and
 * -std=c11 keeps gcc from contracting a * b + c into an FMA).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

/* pixels of a splat row rasterised at once (splat.BLOCK); the rasters' rows are padded by as many */
#define BLOCK 16
/* chunks whose splats are all narrower than this [px] are rasterised one pixel at a time (splat.NARROW) */
#define NARROW 5.0

/* ---------------------------------------------------------------------------------------------------------- */
/* buffers */

typedef struct {
    Py_buffer b[16];
    int n;
} Views;

static void release(Views *v) {
    for (int k = 0; k < v->n; k++) PyBuffer_Release(&v->b[k]);
    v->n = 0;
}

/* the buffer of ``obj`` (C-contiguous; writable when ``writable``) holding at least ``count`` items of ``item``
 * bytes; 0 and a Python error otherwise */
static int view(Views *v, PyObject *obj, Py_ssize_t count, Py_ssize_t item, int writable, const char *name) {
    if (v->n >= (int)(sizeof v->b / sizeof v->b[0])) {
        PyErr_SetString(PyExc_SystemError, "_splat: too many buffers in one call");
        return 0;
    }
    Py_buffer *b = &v->b[v->n];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, b, flags) < 0) {
        PyErr_Format(PyExc_ValueError, "%s: needs a C-contiguous%s array", name, writable ? " writable" : "");
        return 0;
    }
    v->n++;
    if (b->itemsize != item || count < 0 || b->len < count * item) {
        PyErr_Format(PyExc_ValueError, "%s: needs %zd items of %zd bytes, got %zd bytes of %zd-byte items", name,
                     count, item, b->len, b->itemsize);
        return 0;
    }
    return 1;
}

#define VIEW(obj, count, type, writable, name)                         \
    if (!view(&views, obj, count, (Py_ssize_t)sizeof(type), writable, name)) { \
        release(&views);                                               \
        return NULL;                                                   \
    }
#define BUF(k, type) ((type *)views.b[k].buf)

/* ---------------------------------------------------------------------------------------------------------- */
/* point spacing: the 5th nearest point of the chunk (itself the first) for its first ``samples`` points */

static PyObject *fifth_nearest(PyObject *self, PyObject *args) {
    PyObject *oP, *ostart, *oend, *oout;
    Py_ssize_t N, C, samples, S;
    if (!PyArg_ParseTuple(args, "OnOOnOnn", &oP, &N, &ostart, &oend, &C, &oout, &samples, &S)) return NULL;
    Views views = {.n = 0};
    VIEW(oP, 3 * N, float, 0, "fifth_nearest P");
    VIEW(ostart, C, int64_t, 0, "fifth_nearest start");
    VIEW(oend, C, int64_t, 0, "fifth_nearest end");
    VIEW(oout, C * S, double, 1, "fifth_nearest out");
    const float *P = BUF(0, float);
    const int64_t *start = BUF(1, int64_t), *end = BUF(2, int64_t);
    double *out = BUF(3, double);
    for (Py_ssize_t c = 0; c < C; c++) {
        if (start[c] < 0 || end[c] > N || start[c] > end[c]) {
            release(&views);
            return PyErr_Format(PyExc_ValueError, "fifth_nearest: chunk %zd is out of the points", c);
        }
    }
    if (samples > S) samples = S;
    Py_BEGIN_ALLOW_THREADS;
    for (Py_ssize_t c = 0; c < C; c++) {
        int64_t s0 = start[c], s1 = end[c];
        if (s1 - s0 < 5) continue;
        int64_t m_j = samples < s1 - s0 ? samples : s1 - s0;
        for (int64_t j = 0; j < m_j; j++) {
            double best[5] = {INFINITY, INFINITY, INFINITY, INFINITY, INFINITY};
            const float *q = P + 3 * (s0 + j);
            double q0 = q[0], q1 = q[1], q2 = q[2];
            for (int64_t i = s0; i < s1; i++) {
                const float *p = P + 3 * i;
                double d0 = (double)p[0] - q0, d1 = (double)p[1] - q1, d2 = (double)p[2] - q2;
                double dd = d0 * d0 + d1 * d1 + d2 * d2;
                if (dd < best[4]) { /* insert into the sorted five smallest */
                    int m = 4;
                    while (m > 0 && best[m - 1] > dd) {
                        best[m] = best[m - 1];
                        m--;
                    }
                    best[m] = dd;
                }
            }
            out[c * S + j] = sqrt(best[4]);
        }
    }
    Py_END_ALLOW_THREADS;
    release(&views);
    Py_RETURN_NONE;
}

/* ---------------------------------------------------------------------------------------------------------- */
/* whether a point of B (sorted by hash-grid cell ``keys``) lies closer than h to each P[k] */

static Py_ssize_t lower_bound(const int64_t *keys, Py_ssize_t n, int64_t value) {
    Py_ssize_t lo = 0, hi = n;
    while (lo < hi) {
        Py_ssize_t mid = lo + (hi - lo) / 2;
        if (keys[mid] < value)
            lo = mid + 1;
        else
            hi = mid;
    }
    return lo;
}

static PyObject *near_any(PyObject *self, PyObject *args) {
    PyObject *okeys, *oB, *oP, *ocells, *oout;
    Py_ssize_t M, N;
    double h;
    long long ny, nz;
    if (!PyArg_ParseTuple(args, "OOnOOndLLO", &okeys, &oB, &M, &oP, &ocells, &N, &h, &ny, &nz, &oout)) return NULL;
    Views views = {.n = 0};
    VIEW(okeys, M, int64_t, 0, "near_any keys");
    VIEW(oB, 3 * M, double, 0, "near_any others");
    VIEW(oP, 3 * N, double, 0, "near_any points");
    VIEW(ocells, 3 * N, int64_t, 0, "near_any cells");
    VIEW(oout, N, uint8_t, 1, "near_any out");
    const int64_t *keys = BUF(0, int64_t), *cells = BUF(3, int64_t);
    const double *B = BUF(1, double), *P = BUF(2, double);
    uint8_t *out = BUF(4, uint8_t);
    Py_BEGIN_ALLOW_THREADS;
    double h2 = h * h;
    for (Py_ssize_t k = 0; k < N; k++) {
        double p0 = P[3 * k], p1 = P[3 * k + 1], p2 = P[3 * k + 2];
        int64_t cx = cells[3 * k], cy = cells[3 * k + 1], cz = cells[3 * k + 2];
        int hit = 0;
        for (int64_t dx = -1; dx < 2 && !hit; dx++) {
            for (int64_t dy = -1; dy < 2 && !hit; dy++) {
                int64_t base = ((cx + dx) * ny + (cy + dy)) * nz + cz;
                Py_ssize_t lo = lower_bound(keys, M, base - 1), hi = lower_bound(keys, M, base + 2);
                for (Py_ssize_t i = lo; i < hi; i++) {
                    double d0 = B[3 * i] - p0, d1 = B[3 * i + 1] - p1, d2 = B[3 * i + 2] - p2;
                    if (d0 * d0 + d1 * d1 + d2 * d2 < h2) {
                        hit = 1;
                        break;
                    }
                }
            }
        }
        out[k] = (uint8_t)hit;
    }
    Py_END_ALLOW_THREADS;
    release(&views);
    Py_RETURN_NONE;
}

/* ---------------------------------------------------------------------------------------------------------- */
/* frustum culling of the chunks' boxes */

static PyObject *visible_chunks(PyObject *self, PyObject *args) {
    PyObject *olo, *ohi, *oR, *ot, *obounds, *oout, *ozmin;
    Py_ssize_t C;
    double near, far;
    if (!PyArg_ParseTuple(args, "OOnOOOddOO", &olo, &ohi, &C, &oR, &ot, &obounds, &near, &far, &oout, &ozmin))
        return NULL;
    Views views = {.n = 0};
    VIEW(olo, 3 * C, double, 0, "visible_chunks lo");
    VIEW(ohi, 3 * C, double, 0, "visible_chunks hi");
    VIEW(oR, 9, double, 0, "visible_chunks R");
    VIEW(ot, 3, double, 0, "visible_chunks t");
    VIEW(obounds, 4, double, 0, "visible_chunks bounds");
    VIEW(oout, C, int64_t, 1, "visible_chunks out");
    VIEW(ozmin, C, double, 1, "visible_chunks zmin");
    const double *lo = BUF(0, double), *hi = BUF(1, double), *R = BUF(2, double), *t = BUF(3, double);
    const double *bounds = BUF(4, double);
    int64_t *out = BUF(5, int64_t);
    double *zmin = BUF(6, double);
    Py_ssize_t m = 0;
    Py_BEGIN_ALLOW_THREADS;
    double xmin = bounds[0], xmax = bounds[1], ymin = bounds[2], ymax = bounds[3];
    for (Py_ssize_t c = 0; c < C; c++) {
        int o_near = 0, o_far = 0, o_l = 0, o_r = 0, o_t = 0, o_b = 0; /* corners outside each plane */
        double zc = INFINITY;
        for (int k = 0; k < 8; k++) {
            double px = (k & 1) ? hi[3 * c] : lo[3 * c];
            double py = (k & 2) ? hi[3 * c + 1] : lo[3 * c + 1];
            double pz = (k & 4) ? hi[3 * c + 2] : lo[3 * c + 2];
            double X = R[0] * px + R[1] * py + R[2] * pz + t[0];
            double Y = R[3] * px + R[4] * py + R[5] * pz + t[1];
            double Z = R[6] * px + R[7] * py + R[8] * pz + t[2];
            if (Z < zc) zc = Z;
            o_near += near > Z;
            o_far += far < Z;
            o_l += xmin * Z > X;
            o_r += xmax * Z < X;
            o_t += ymin * Z > Y;
            o_b += ymax * Z < Y;
        }
        if (o_near == 8 || o_far == 8 || o_l == 8 || o_r == 8 || o_t == 8 || o_b == 8) continue;
        out[m] = c;
        zmin[m] = zc > near ? zc : near;
        m++;
    }
    Py_END_ALLOW_THREADS;
    release(&views);
    return PyLong_FromSsize_t(m);
}

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define SPLAT_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define SPLAT_CLONES
#endif

/* ---------------------------------------------------------------------------------------------------------- */
/* splatting */

typedef struct {
    double size_m, size_factor, lod_px, fx;
} DrawParams;

/* the points a chunk of ``*n_c`` points nearest at ``zmin`` draws (written back) and its splat half-size x
 * depth [px m]: where the points are denser than one per lod_px pixels, a prefix (a uniform subsample) with
 * proportionally larger splats, if that at least halves the work */
static inline double chunk_draw(int64_t *n_c, double spacing, double zmin, const DrawParams *d) {
    double half = 0.5 * (d->size_m > 0.0 ? d->size_m : d->size_factor * spacing) * d->fx;
    if (d->lod_px > 0.0) {
        double s_px = spacing * d->fx / zmin;
        double q = s_px / d->lod_px;
        double f = q * q;
        int64_t m_c = (int64_t)ceil(f * (double)*n_c);
        if (f < 0.5 && m_c < *n_c) {
            *n_c = m_c;
            /* a random (Poisson-like) subsample ~lod_px apart: squares of side 2.5 lod_px leave a share
             * exp(-2.5^2) = 0.2 % of the pixels uncovered */
            double a = half / sqrt(f), b = 0.5 * 2.5 * d->lod_px * zmin;
            half = b > a ? b : a;
        }
    }
    return half;
}

static int check_chunks(const int64_t *start, const int64_t *end, Py_ssize_t C, Py_ssize_t N, const int64_t *vis,
                        Py_ssize_t nv) {
    for (Py_ssize_t j = 0; j < nv; j++) {
        int64_t c = vis[j];
        if (c < 0 || c >= C || start[c] < 0 || end[c] > N || start[c] > end[c]) {
            PyErr_Format(PyExc_ValueError, "splat: chunk id %lld is not a chunk of the index", (long long)c);
            return 0;
        }
    }
    return 1;
}

static PyObject *narrow_chunks(PyObject *self, PyObject *args) {
    PyObject *ostart, *oend, *ovis, *ozmin, *ospacing, *oout;
    Py_ssize_t C, nv;
    DrawParams d;
    double min_r, max_r;
    if (!PyArg_ParseTuple(args, "OOnOnOOddddddO", &ostart, &oend, &C, &ovis, &nv, &ozmin, &ospacing, &d.lod_px,
                          &d.fx, &d.size_m, &d.size_factor, &min_r, &max_r, &oout))
        return NULL;
    Views views = {.n = 0};
    VIEW(ostart, C, int64_t, 0, "narrow_chunks start");
    VIEW(oend, C, int64_t, 0, "narrow_chunks end");
    VIEW(ovis, nv, int64_t, 0, "narrow_chunks vis");
    VIEW(ozmin, nv, double, 0, "narrow_chunks zmin");
    VIEW(ospacing, C, double, 0, "narrow_chunks spacing");
    VIEW(oout, nv, uint8_t, 1, "narrow_chunks out");
    const int64_t *start = BUF(0, int64_t), *end = BUF(1, int64_t), *vis = BUF(2, int64_t);
    const double *zmin = BUF(3, double), *spacing = BUF(4, double);
    uint8_t *out = BUF(5, uint8_t);
    if (!check_chunks(start, end, C, INT64_MAX, vis, nv)) {
        release(&views);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS;
    for (Py_ssize_t j = 0; j < nv; j++) {
        int64_t c = vis[j], n_c = end[c] - start[c];
        double half = chunk_draw(&n_c, spacing[c], zmin[j], &d);
        double r = half / zmin[j];
        r = r > min_r ? r : min_r;
        r = r < max_r ? r : max_r;
        out[j] = 2.0 * r < NARROW;
    }
    Py_END_ALLOW_THREADS;
    release(&views);
    Py_RETURN_NONE;
}

/* One splat row, BLOCK pixels at a time and branch-free: lanes past u1 write back what they read (into the row's
 * padding at the right edge). A fixed count of independent lanes, which gcc -O3 vectorises (compares, blends). */
static inline void splat_row_blocks(float *restrict zrow, int32_t *restrict irow, int64_t u0, int64_t u1,
                                    float du0, float base, float k, int32_t ii) {
    for (int64_t ub = u0; ub <= u1; ub += BLOCK) {
        /* 32-bit lanes throughout (the float compare, the lane limit, the index select): one mask width */
        int32_t nb = (int32_t)(u1 - ub + 1 < BLOCK ? u1 - ub + 1 : BLOCK);
        float d0 = du0 + (float)(ub - u0);
        float *restrict zb = zrow + ub;
        int32_t *restrict ib = irow + ub;
        for (int32_t q = 0; q < BLOCK; q++) {
            float du = d0 + (float)q;
            float zf = base + du * du * k;
            float zr = zb[q];
            int32_t ir = ib[q];
            int32_t w = (zf < zr) & (q < nb);
            zb[q] = w ? zf : zr;
            ib[q] = w ? ii : ir;
        }
    }
}

/* One splat row one pixel at a time (narrow splats: a block would be mostly idle lanes). */
static inline void splat_row_pixels(float *restrict zrow, int32_t *restrict irow, int64_t u0, int64_t u1,
                                    float du0, float base, float k, int32_t ii) {
    float du = du0;
    for (int64_t uu = u0; uu <= u1; uu++) {
        float zf = base + du * du * k;
        du += 1.0f;
        if (zf < zrow[uu]) {
            zrow[uu] = zf;
            irow[uu] = ii;
        }
    }
}

/* The splat loop. On x86-64 gcc builds it twice, for AVX2 and for the baseline, and picks one when the module
 * loads: the row blocks' compares and selects are exact, and no FMA is enabled, so both give the same bits. */
SPLAT_CLONES static int64_t splat_points(const float *P, const int64_t *start, const int64_t *end, const int64_t *vis,
                                         Py_ssize_t nv, const double *zmin, const double *spacing, const DrawParams *dp,
                                         const double *R, const double *t, const double *K, const double *D,
                                         const double *bounds, double near, double far, double min_r, double max_r,
                                         float *zbuf, int32_t *ibuf, Py_ssize_t H, Py_ssize_t Wp, Py_ssize_t W,
                                         int64_t *box, int narrow) {
    int64_t n_in = 0;
    double k1 = D[0], k2 = D[1], p1 = D[2], p2 = D[3], k3 = D[4];
    double fx = K[0], s = K[1], cx = K[2], fy = K[4], cy = K[5];
    double xmin = bounds[0], xmax = bounds[1], ymin = bounds[2], ymax = bounds[3];
    DrawParams d = *dp;
    d.fx = fx;
    int64_t b0 = box[0], b1 = box[1], b2 = box[2], b3 = box[3];
    for (Py_ssize_t j = 0; j < nv; j++) {
        int64_t c = vis[j], n_c = end[c] - start[c];
        double half = chunk_draw(&n_c, spacing[c], zmin[j], &d);
        for (int64_t i = start[c]; i < start[c] + n_c; i++) {
            double px = P[3 * i], py = P[3 * i + 1], pz = P[3 * i + 2];
            double Z = R[6] * px + R[7] * py + R[8] * pz + t[2];
            if (!(near < Z && far > Z)) continue;
            double X = R[0] * px + R[1] * py + R[2] * pz + t[0];
            double Y = R[3] * px + R[4] * py + R[5] * pz + t[1];
            double x = X / Z, y = Y / Z;
            if (x < xmin || x > xmax || y < ymin || y > ymax) continue; /* distortion could fold it in */
            double x2 = x * x, y2 = y * y, xy = x * y;
            double r2 = x2 + y2;
            double rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            double xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2);
            double yd = y * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy;
            double u = fx * xd + s * yd + cx;
            double v = fy * yd + cy;
            double r = half / Z;
            if (r < min_r)
                r = min_r;
            else if (r > max_r)
                r = max_r;
            int64_t u0 = (int64_t)ceil(u - r), u1 = (int64_t)floor(u + r);
            int64_t v0 = (int64_t)ceil(v - r), v1 = (int64_t)floor(v + r);
            if (u1 < 0 || v1 < 0 || u0 >= W || v0 >= H) continue;
            n_in++;
            if (u0 < 0) u0 = 0;
            if (v0 < 0) v0 = 0;
            if (u1 >= W) u1 = W - 1;
            if (v1 >= H) v1 = H - 1;
            if (v0 < b0) b0 = v0;
            if (v1 > b1) b1 = v1;
            if (u0 < b2) b2 = u0;
            if (u1 > b3) b3 = u1;
            /* depth sprite: the fragment depth grows by the splat's world radius towards its rim, so on one
             * surface the point whose centre is nearest a pixel wins it; depths in float32 */
            float k = (float)(Z / (fx * r));
            float z32 = (float)Z;
            float du0 = (float)((double)u0 - u);
            float dv = (float)((double)v0 - v);
            int32_t ii = (int32_t)i;
            for (int64_t vv = v0; vv <= v1; vv++) {
                float base = z32 + dv * dv * k;
                dv += 1.0f;
                float *zrow = zbuf + vv * Wp;
                int32_t *irow = ibuf + vv * Wp;
                if (narrow)
                    splat_row_pixels(zrow, irow, u0, u1, du0, base, k, ii);
                else
                    splat_row_blocks(zrow, irow, u0, u1, du0, base, k, ii);
            }
        }
    }
    box[0] = b0;
    box[1] = b1;
    box[2] = b2;
    box[3] = b3;
    return n_in;
}

static PyObject *splat(PyObject *self, PyObject *args) {
    PyObject *oP, *ostart, *oend, *ovis, *ozmin, *ospacing, *oR, *ot, *oK, *oD, *obounds, *ozbuf, *oibuf, *obox;
    Py_ssize_t N, C, nv, H, Wp, W;
    DrawParams d;
    double near, far, min_r, max_r;
    int narrow;
    if (!PyArg_ParseTuple(args, "OnOOnOnOOdOOOOOddddddOOnnnOp", &oP, &N, &ostart, &oend, &C, &ovis, &nv, &ozmin,
                          &ospacing, &d.lod_px, &oR, &ot, &oK, &oD, &obounds, &near, &far, &d.size_m,
                          &d.size_factor, &min_r, &max_r, &ozbuf, &oibuf, &H, &Wp, &W, &obox, &narrow))
        return NULL;
    if (W < 0 || H < 0 || Wp < W + BLOCK - 1)
        return PyErr_Format(PyExc_ValueError, "splat: raster rows of %zd pixels hold no %zd + %d padding", Wp, W,
                            BLOCK - 1);
    Views views = {.n = 0};
    VIEW(oP, 3 * N, float, 0, "splat points");
    VIEW(ostart, C, int64_t, 0, "splat start");
    VIEW(oend, C, int64_t, 0, "splat end");
    VIEW(ovis, nv, int64_t, 0, "splat vis");
    VIEW(ozmin, nv, double, 0, "splat zmin");
    VIEW(ospacing, C, double, 0, "splat spacing");
    VIEW(oR, 9, double, 0, "splat R");
    VIEW(ot, 3, double, 0, "splat t");
    VIEW(oK, 9, double, 0, "splat K");
    VIEW(oD, 5, double, 0, "splat D");
    VIEW(obounds, 4, double, 0, "splat bounds");
    VIEW(ozbuf, H * Wp, float, 1, "splat zbuf");
    VIEW(oibuf, H * Wp, int32_t, 1, "splat ibuf");
    VIEW(obox, 4, int64_t, 1, "splat box");
    const float *P = BUF(0, float);
    const int64_t *start = BUF(1, int64_t), *end = BUF(2, int64_t), *vis = BUF(3, int64_t);
    const double *zmin = BUF(4, double), *spacing = BUF(5, double), *R = BUF(6, double), *t = BUF(7, double);
    const double *K = BUF(8, double), *D = BUF(9, double), *bounds = BUF(10, double);
    float *zbuf = BUF(11, float);
    int32_t *ibuf = BUF(12, int32_t);
    int64_t *box = BUF(13, int64_t);
    if (!check_chunks(start, end, C, N, vis, nv)) {
        release(&views);
        return NULL;
    }
    if (N > INT32_MAX) {
        release(&views);
        return PyErr_Format(PyExc_ValueError, "splat: %zd points do not fit the int32 index raster", N);
    }
    int64_t n_in;
    Py_BEGIN_ALLOW_THREADS;
    n_in = splat_points(P, start, end, vis, nv, zmin, spacing, &d, R, t, K, D, bounds, near, far, min_r, max_r, zbuf,
                        ibuf, H, Wp, W, box, narrow);
    Py_END_ALLOW_THREADS;
    release(&views);
    return PyLong_FromLongLong(n_in);
}

/* zbuf[v, u] = occ[v >> shift, u >> shift] (1 + rel) + off for u < W (inf stays inf) */
static PyObject *occluder_floor(PyObject *self, PyObject *args) {
    PyObject *ozbuf, *oocc;
    Py_ssize_t H, Wp, Ho, Wo, W;
    int shift;
    double rel, off;
    if (!PyArg_ParseTuple(args, "OnnOnniddn", &ozbuf, &H, &Wp, &oocc, &Ho, &Wo, &shift, &rel, &off, &W)) return NULL;
    if (shift < 0 || shift > 1 || W > Wp || (H > 0 && ((H - 1) >> shift) >= Ho) || (W > 0 && ((W - 1) >> shift) >= Wo))
        return PyErr_Format(PyExc_ValueError, "occluder_floor: an occluder of %zd x %zd does not cover %zd x %zd", Ho,
                            Wo, H, W);
    Views views = {.n = 0};
    VIEW(ozbuf, H * Wp, float, 1, "occluder_floor zbuf");
    VIEW(oocc, Ho * Wo, float, 0, "occluder_floor occluder");
    float *zbuf = BUF(0, float);
    const float *occ = BUF(1, float);
    Py_BEGIN_ALLOW_THREADS;
    float scale = (float)(1.0 + rel), off32 = (float)off;
    for (Py_ssize_t v = 0; v < H; v++) {
        const float *orow = occ + (v >> shift) * Wo;
        float *zrow = zbuf + v * Wp;
        if (shift == 0)
            for (Py_ssize_t u = 0; u < W; u++) zrow[u] = orow[u] * scale + off32;
        else
            for (Py_ssize_t u = 0; u < W; u++) zrow[u] = orow[u >> 1] * scale + off32;
    }
    Py_END_ALLOW_THREADS;
    release(&views);
    Py_RETURN_NONE;
}

/* ---------------------------------------------------------------------------------------------------------- */
/* the integer blend: out = (keep[i] out + pre[i]) >> 8 where i = the raster's point index (keep = 256 - a,
 * pre = a rgb + 128: splat.blend_tables); keep 256 (or no point) draws nothing */

static inline void mix(uint8_t *px, int32_t b, const uint16_t *pre) {
    for (int ch = 0; ch < 3; ch++) px[ch] = (uint8_t)((b * (int32_t)px[ch] + (int32_t)pre[ch]) >> 8);
}

typedef struct {
    uint8_t *out;
    const int32_t *ibuf;
    const uint16_t *pre, *keep;
    Py_ssize_t H, W, ih, iw, istride, n_points; /* istride: ibuf row stride [pixels] >= iw */
    int64_t bad;                                 /* raster pixels naming no point of the tables */
} Blend;

/* the blend factor keep[i] of the raster's point i (256: nothing to draw, also for no point, i < 0) */
static inline int32_t factor(Blend *bl, int32_t i) {
    if (i < 0) return 256;
    if (i >= bl->n_points) {
        bl->bad++;
        return 256;
    }
    return (int32_t)bl->keep[i];
}

/* the views of a blend call's arrays, checked against its sizes, and its ranges (a0..a1 of 0..n, twice) */
static int blend_views(Views *v, PyObject *oout, PyObject *oibuf, PyObject *opre, PyObject *okeep, Blend *bl,
                       Py_ssize_t a0, Py_ssize_t a1, Py_ssize_t na, Py_ssize_t b0, Py_ssize_t b1, Py_ssize_t nb) {
    if (bl->istride < bl->iw || bl->ih < 0 || bl->iw < 0) {
        PyErr_SetString(PyExc_ValueError, "blend: raster rows shorter than its width");
        return 0;
    }
    if (a0 < 0 || a1 > na || b0 < 0 || b1 > nb) {
        PyErr_Format(PyExc_ValueError, "blend: rows [%zd, %zd) / columns [%zd, %zd) outside %zd x %zd", a0, a1, b0,
                     b1, na, nb);
        return 0;
    }
    Py_ssize_t icount = bl->ih > 0 ? (bl->ih - 1) * bl->istride + bl->iw : 0;
    if (!view(v, oout, bl->H * bl->W * 3, 1, 1, "blend out") || !view(v, oibuf, icount, 4, 0, "blend ibuf") ||
        !view(v, opre, bl->n_points * 3, 2, 0, "blend pre") || !view(v, okeep, bl->n_points, 2, 0, "blend keep"))
        return 0;
    bl->out = (uint8_t *)v->b[0].buf;
    bl->ibuf = (const int32_t *)v->b[1].buf;
    bl->pre = (const uint16_t *)v->b[2].buf;
    bl->keep = (const uint16_t *)v->b[3].buf;
    bl->bad = 0;
    return 1;
}

/* the end of a blend call: the pixels drawn, or an error for a raster naming points the tables do not hold */
static PyObject *blend_result(Views *v, const Blend *bl, int64_t n) {
    release(v);
    if (bl->bad)
        return PyErr_Format(PyExc_ValueError, "blend: %lld raster pixels name no point of the tables",
                            (long long)bl->bad);
    return PyLong_FromLongLong(n);
}

/* the blend of output rows v0..v1, columns u0..u1 where output pixel (v, u) samples raster pixel (rows[v], cols[u]),
 * or (v, u) for no maps (NULL: inlined into each caller, so the identity case reads no maps); the pixels drawn */
static inline int64_t blend_rows(Blend *bl, const int64_t *rows, const int64_t *cols, Py_ssize_t v0, Py_ssize_t v1,
                                 Py_ssize_t u0, Py_ssize_t u1) {
    int64_t n = 0;
    for (Py_ssize_t v = v0; v < v1; v++) {
        const int32_t *irow = bl->ibuf + (rows ? rows[v] : v) * bl->istride;
        uint8_t *orow = bl->out + v * bl->W * 3;
        for (Py_ssize_t u = u0; u < u1; u++) {
            int32_t i = irow[cols ? cols[u] : u], b = factor(bl, i);
            if (b >= 256) continue;
            n++;
            mix(orow + 3 * u, b, bl->pre + 3 * (Py_ssize_t)i);
        }
    }
    return n;
}

/* output pixel (v, u) samples raster pixel (rows[v], cols[u]) */
static PyObject *blend(PyObject *self, PyObject *args) {
    PyObject *oout, *oibuf, *opre, *okeep, *orows, *ocols;
    Blend bl;
    Py_ssize_t v0, v1, u0, u1;
    if (!PyArg_ParseTuple(args, "OnnOnnnOOnOOnnnn", &oout, &bl.H, &bl.W, &oibuf, &bl.ih, &bl.iw, &bl.istride, &opre,
                          &okeep, &bl.n_points, &orows, &ocols, &v0, &v1, &u0, &u1))
        return NULL;
    Views views = {.n = 0};
    if (!blend_views(&views, oout, oibuf, opre, okeep, &bl, v0, v1, bl.H, u0, u1, bl.W)) {
        release(&views);
        return NULL;
    }
    VIEW(orows, bl.H, int64_t, 0, "blend rows");
    VIEW(ocols, bl.W, int64_t, 0, "blend cols");
    const int64_t *rows = BUF(4, int64_t), *cols = BUF(5, int64_t);
    int ok = 1;
    for (Py_ssize_t v = 0; ok && v < bl.H; v++) ok = rows[v] >= 0 && rows[v] < bl.ih;
    for (Py_ssize_t u = 0; ok && u < bl.W; u++) ok = cols[u] >= 0 && cols[u] < bl.iw;
    if (!ok) {
        release(&views);
        return PyErr_Format(PyExc_ValueError, "blend: the index maps leave the %zd x %zd raster", bl.ih, bl.iw);
    }
    int64_t n = 0;
    Py_BEGIN_ALLOW_THREADS;
    n = blend_rows(&bl, rows, cols, v0, v1, u0, u1);
    Py_END_ALLOW_THREADS;
    return blend_result(&views, &bl, n);
}

/* the raster is the image (the index maps are the identity) */
static PyObject *blend_direct(PyObject *self, PyObject *args) {
    PyObject *oout, *oibuf, *opre, *okeep;
    Blend bl;
    Py_ssize_t v0, v1, u0, u1;
    if (!PyArg_ParseTuple(args, "OnnOnOOnnnnn", &oout, &bl.H, &bl.W, &oibuf, &bl.istride, &opre, &okeep, &bl.n_points,
                          &v0, &v1, &u0, &u1))
        return NULL;
    bl.ih = bl.H;
    bl.iw = bl.W;
    Views views = {.n = 0};
    if (!blend_views(&views, oout, oibuf, opre, okeep, &bl, v0, v1, bl.H, u0, u1, bl.W)) {
        release(&views);
        return NULL;
    }
    int64_t n = 0;
    Py_BEGIN_ALLOW_THREADS;
    n = blend_rows(&bl, NULL, NULL, v0, v1, u0, u1);
    Py_END_ALLOW_THREADS;
    return blend_result(&views, &bl, n);
}

/* the image is twice the raster: raster pixel (r, c) covers output pixels (2r..2r+1, 2c..2c+1), its tables
 * read once for the four */
static PyObject *blend_double(PyObject *self, PyObject *args) {
    PyObject *oout, *oibuf, *opre, *okeep;
    Blend bl;
    Py_ssize_t r0, r1, c0, c1;
    if (!PyArg_ParseTuple(args, "OOnnnOOnnnnn", &oout, &oibuf, &bl.ih, &bl.iw, &bl.istride, &opre, &okeep, &bl.n_points,
                          &r0, &r1, &c0, &c1))
        return NULL;
    bl.H = 2 * bl.ih;
    bl.W = 2 * bl.iw;
    Views views = {.n = 0};
    if (!blend_views(&views, oout, oibuf, opre, okeep, &bl, r0, r1, bl.ih, c0, c1, bl.iw)) {
        release(&views);
        return NULL;
    }
    int64_t n = 0;
    Py_BEGIN_ALLOW_THREADS;
    Py_ssize_t stride = bl.W * 3;
    for (Py_ssize_t r = r0; r < r1; r++) {
        const int32_t *irow = bl.ibuf + r * bl.istride;
        uint8_t *top = bl.out + 2 * r * stride, *bottom = top + stride;
        for (Py_ssize_t c = c0; c < c1; c++) {
            int32_t i = irow[c], b = factor(&bl, i);
            if (b >= 256) continue;
            n += 4;
            const uint16_t *p = bl.pre + 3 * (Py_ssize_t)i;
            mix(top + 6 * c, b, p);
            mix(top + 6 * c + 3, b, p);
            mix(bottom + 6 * c, b, p);
            mix(bottom + 6 * c + 3, b, p);
        }
    }
    Py_END_ALLOW_THREADS;
    return blend_result(&views, &bl, n);
}

/* ---------------------------------------------------------------------------------------------------------- */
/* plumb_bob projection of R @ P[i] + t (rock_geometry.camera's formula; NaN where Z <= min_depth) */

static PyObject *project(PyObject *self, PyObject *args) {
    PyObject *oP, *oR, *ot, *oK, *oD, *oout;
    Py_ssize_t N;
    int single;
    double min_depth;
    if (!PyArg_ParseTuple(args, "OnpOOOOdO", &oP, &N, &single, &oR, &ot, &oK, &oD, &min_depth, &oout)) return NULL;
    Views views = {.n = 0};
    if (single) {
        VIEW(oP, 3 * N, float, 0, "project points");
    } else {
        VIEW(oP, 3 * N, double, 0, "project points");
    }
    VIEW(oR, 9, double, 0, "project R");
    VIEW(ot, 3, double, 0, "project t");
    VIEW(oK, 9, double, 0, "project K");
    VIEW(oD, 5, double, 0, "project D");
    VIEW(oout, 2 * N, double, 1, "project out");
    const float *Pf = BUF(0, float);
    const double *Pd = BUF(0, double);
    const double *R = BUF(1, double), *t = BUF(2, double), *K = BUF(3, double), *D = BUF(4, double);
    double *out = BUF(5, double);
    Py_BEGIN_ALLOW_THREADS;
    double k1 = D[0], k2 = D[1], p1 = D[2], p2 = D[3], k3 = D[4];
    for (Py_ssize_t i = 0; i < N; i++) {
        double px, py, pz;
        if (single) {
            px = Pf[3 * i], py = Pf[3 * i + 1], pz = Pf[3 * i + 2];
        } else {
            px = Pd[3 * i], py = Pd[3 * i + 1], pz = Pd[3 * i + 2];
        }
        double X = R[0] * px + R[1] * py + R[2] * pz + t[0];
        double Y = R[3] * px + R[4] * py + R[5] * pz + t[1];
        double Z = R[6] * px + R[7] * py + R[8] * pz + t[2];
        if (!(min_depth < Z)) {
            out[2 * i] = NAN;
            out[2 * i + 1] = NAN;
            continue;
        }
        double x = X / Z, y = Y / Z;
        double x2 = x * x, y2 = y * y, xy = x * y;
        double r2 = x2 + y2;
        double rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        double xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2);
        double yd = y * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy;
        out[2 * i] = K[0] * xd + K[1] * yd + K[2];
        out[2 * i + 1] = K[4] * yd + K[5];
    }
    Py_END_ALLOW_THREADS;
    release(&views);
    Py_RETURN_NONE;
}

/* ---------------------------------------------------------------------------------------------------------- */

static PyMethodDef METHODS[] = {
    {"fifth_nearest", fifth_nearest, METH_VARARGS, "fifth_nearest(P, N, start, end, C, out, samples, S)"},
    {"near_any", near_any, METH_VARARGS, "near_any(keys, B, M, P, cells, N, h, ny, nz, out)"},
    {"visible_chunks", visible_chunks, METH_VARARGS, "visible_chunks(lo, hi, C, R, t, bounds, near, far, out, zmin)"},
    {"narrow_chunks", narrow_chunks, METH_VARARGS, "narrow_chunks(start, end, C, vis, nv, zmin, spacing, ...)"},
    {"splat", splat, METH_VARARGS, "splat(P, N, start, end, C, vis, nv, zmin, spacing, lod_px, R, t, K, D, ...)"},
    {"occluder_floor", occluder_floor, METH_VARARGS, "occluder_floor(zbuf, H, Wp, occ, Ho, Wo, shift, rel, off, W)"},
    {"blend", blend, METH_VARARGS, "blend(out, H, W, ibuf, ih, iw, istride, pre, keep, n, rows, cols, v0, v1, u0, u1)"},
    {"blend_direct", blend_direct, METH_VARARGS, "blend_direct(out, H, W, ibuf, istride, pre, keep, n, v0, v1, u0, u1)"},
    {"blend_double", blend_double, METH_VARARGS, "blend_double(out, ibuf, ih, iw, istride, pre, keep, n, r0, r1, c0, c1)"},
    {"project", project, METH_VARARGS, "project(P, N, single, R, t, K, D, min_depth, out)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef MODULE = {PyModuleDef_HEAD_INIT, "_splat", "The overlay renderer's C kernels.", -1, METHODS};

PyMODINIT_FUNC PyInit__splat(void) { return PyModule_Create(&MODULE); }
