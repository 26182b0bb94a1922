/* spyct's GradSplitter (one OPCT node split, Adam on the soft-split variance objective) for many
 * nodes at once; each node runs independently in its own aligned buffers, so a node's result never
 * depends on the other nodes of the call (or on how the caller splits the nodes between threads).
 * Built and loaded by _kernel.py.
 *
 * Reproducible floats: the results are the same on every CPU that has IEEE-754 binary32/binary64
 * arithmetic with round-to-nearest. The code uses only + - * / sqrt, comparisons and conversions
 * (all correctly rounded), no libm transcendental (expf differs between libm versions and between
 * their CPU-specific variants: the sigmoid below has its own exp), every sum runs in an order fixed
 * by this source (LANES interleaved partial sums, combined in a fixed tree; the compiler may keep
 * the lanes in SIMD registers, which does not change a single rounding), and _kernel.py compiles
 * it with -ffp-contract=off (no fused multiply-add) and without -ffast-math or -march. Each call
 * runs in the default floating-point environment (round to nearest, no flush-to-zero), whatever
 * the caller's thread had set. */
#include <fenv.h>
#include <float.h>
#include <math.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#if !defined(FLT_EVAL_METHOD) || FLT_EVAL_METHOD != 0
#error "the OPCT kernel needs FLT_EVAL_METHOD == 0 (float arithmetic in float: SSE2, a 64-bit target)"
#endif

/* x86-64 with glibc: the node loop is also compiled for AVX-512 and AVX2, and the best the CPU has
 * is picked at load time (ifunc; AVX-512 holds the 16 lanes in one register: a 15 % faster fit).
 * The lanes of every sum are fixed and nothing is contracted, so all clones give the same floats. */
#if defined(__x86_64__) && defined(__linux__) && defined(__GLIBC__) && !defined(OPCT_NO_CLONES) && \
    ((defined(__clang__) && __clang_major__ >= 14) || (!defined(__clang__) && __GNUC__ >= 6))
#define CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#define CLONES_ON 1
#else
#define CLONES
#endif
#define INLINE static inline __attribute__((always_inline))

#define ALIGN 64
#define LANES 16
#define MAX_WIDTH 64 /* D + 1 and K: the sizes of the per-node stack arrays */

enum { OPCT_OK = 0, OPCT_NO_MEMORY = 1, OPCT_BAD_ARGUMENT = 2 };

/* the interface version _kernel.py checks after loading a cached library */
int opct_abi_version(void) { return 6; }

/* which node-loop variant this build holds: 0 = the target clones (the best the CPU has, picked
 * at load time), else the one instruction set it was compiled for (TORCHRL_TREES_KERNEL_ISA) */
int opct_isa(void) {
#if defined(CLONES_ON)
    return 0;
#elif defined(__AVX512F__)
    return 512;
#elif defined(__AVX2__)
    return 2;
#else
    return 1;
#endif
}

/* ------------------------------------------------------------------ allocation (with a test hook) */
static _Atomic int64_t live_allocs = 0;   /* buffers currently allocated by this library */
static _Atomic int64_t fail_after = -1;   /* test hook: >= 0 makes that many allocations succeed */

int64_t opct_debug_live_allocations(void) { return atomic_load(&live_allocs); }
void opct_debug_fail_allocations_after(int64_t k) { atomic_store(&fail_after, k); }

/* n zeroed items, ALIGN-aligned; NULL when out of memory */
static void *alloc_zeros(int64_t n, size_t item) {
    const int64_t m = n > 0 ? n : 1;
    if ((uint64_t)m > (SIZE_MAX - ALIGN) / item) return NULL; /* the size would overflow */
    if (atomic_load(&fail_after) >= 0 && atomic_fetch_sub(&fail_after, 1) <= 0) return NULL;
    const size_t bytes = ((size_t)m * item + ALIGN - 1) / ALIGN * ALIGN;
    void *p = aligned_alloc(ALIGN, bytes);
    if (p) {
        memset(p, 0, bytes);
        atomic_fetch_add(&live_allocs, 1);
    }
    return p;
}

static void release(void *p) {
    if (p) {
        free(p);
        atomic_fetch_sub(&live_allocs, 1);
    }
}

/* ------------------------------------------------------------------ portable float arithmetic */
/* sigmoid(p) = 1 / (1 + exp(-p)) for p clamped to [-80, 80]: Cody-Waite reduction exp(x) = 2^k e^r,
 * |r| <= ln2 / 2, and Cephes' degree-7 expf polynomial (about 1 ulp). Branch-free, vectorisable. */
INLINE float sigmoid(float p) {
    p = p < -80.0f ? -80.0f : (p > 80.0f ? 80.0f : p); /* not fminf: a libm call */
    const float x = -p;
    const float kf = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f; /* round(x / ln 2) */
    const float r = (x - kf * 0.693359375f) - kf * -2.12194440e-4f;
    float q = 1.9875691500e-4f;
    q = q * r + 1.3981999507e-3f;
    q = q * r + 8.3334519073e-3f;
    q = q * r + 4.1665795894e-2f;
    q = q * r + 1.6666665459e-1f;
    q = q * r + 5.0000001201e-1f;
    const float er = q * (r * r) + r + 1.0f;
    const uint32_t bits = (uint32_t)((int32_t)kf + 127) << 23; /* 2^k, k in [-116, 116] */
    float scale;
    memcpy(&scale, &bits, sizeof scale);
    return 1.0f / (1.0f + er * scale);
}

/* the sigmoid above, exported for the tests */
void opct_sigmoid(const float *p, float *out, int64_t n) {
    fenv_t env;
    fegetenv(&env);
    fesetenv(FE_DFL_ENV);
    for (int64_t i = 0; i < n; ++i) out[i] = sigmoid(p[i]);
    fesetenv(&env);
}

/* Σ of LANES partial sums in a fixed pairwise order */
INLINE float lane_total(const float *a) {
    float b[LANES / 2];
    for (int l = 0; l < LANES / 2; ++l) b[l] = a[l] + a[l + LANES / 2];
    for (int w = LANES / 4; w >= 1; w /= 2)
        for (int l = 0; l < w; ++l) b[l] = b[l] + b[l + w];
    return b[0];
}

/* k-th smallest of a[0..n) (reorders a): Hoare quickselect, median-of-three pivots */
static float select_kth(float *a, int64_t n, int64_t k) {
    int64_t lo = 0, hi = n - 1;
    while (hi > lo) {
        const int64_t mid = lo + (hi - lo) / 2;
        float x = a[lo], y = a[mid], z = a[hi];
        const float pivot = x < y ? (y < z ? y : (x < z ? z : x)) : (x < z ? x : (y < z ? z : y));
        int64_t i = lo, j = hi;
        while (i <= j) {
            while (a[i] < pivot) ++i;
            while (a[j] > pivot) --j;
            if (i <= j) {
                const float t = a[i];
                a[i] = a[j];
                a[j] = t;
                ++i;
                --j;
            }
        }
        if (k <= j)
            hi = j;
        else if (k >= i)
            lo = i;
        else
            return a[k];
    }
    return a[k];
}

/* ------------------------------------------------------------------ the two passes of an iteration */
/* A node's buffers hold np = n rounded up to LANES samples; the padding is zero (r is zeroed there
 * after the sigmoid), so every loop runs whole LANES blocks, no scalar tails, and the padding adds
 * exact zeros to the sums. Each step is its own loop over the samples: elementwise loops vectorise
 * as they are, and the sums run in the fixed LANES order (GCC does not vectorise a sigmoid inside a
 * short fully unrolled loop, hence no blocking of the steps). */

/* Σ_i a_i over np (a multiple of LANES) samples in the fixed LANES order */
INLINE float sum(int64_t np, const float *a) {
    float s[LANES] = {0.0f};
    for (int64_t i0 = 0; i0 < np; i0 += LANES)
        for (int l = 0; l < LANES; ++l) s[l] += a[i0 + l];
    return lane_total(s);
}

/* Σ_i a_i b_i over np (a multiple of LANES) samples in the fixed LANES order */
INLINE float dot(int64_t np, const float *a, const float *b) {
    float s[LANES] = {0.0f};
    for (int64_t i0 = 0; i0 < np; i0 += LANES)
        for (int l = 0; l < LANES; ++l) s[l] += a[i0 + l] * b[i0 + l];
    return lane_total(s);
}

/* pass 1: r_i = sigmoid(w · x_i); returns Σ r_i and (c1 != NULL) Σ c1_i r_i */
INLINE float pass1(int64_t n, int64_t np, int64_t d1, const float *w, const float *xt, const float *c1,
                   float *r, float *s1) {
    for (int64_t i = 0; i < np; ++i) r[i] = 0.0f;
    for (int64_t d = 0; d < d1; ++d) {
        const float wd = w[d];
        const float *xd = xt + d * np;
        for (int64_t i = 0; i < np; ++i) r[i] += wd * xd[i];
    }
    for (int64_t i = 0; i < np; ++i) r[i] = sigmoid(r[i]);
    for (int64_t i = n; i < np; ++i) r[i] = 0.0f;
    *s1 = c1 ? dot(np, c1, r) : 0.0f;
    return sum(np, r);
}

/* pass 2: grad_d = Σ_i coef_i x_id with coef_i = base_i r_i (1 - r_i), base_i = t0 + c1_i (t1 - t0)
 * when c1 != NULL (two classes, or one dense target), else tab_i; coef is written to tab */
INLINE void pass2(int64_t np, int64_t d1, const float *xt, const float *r, const float *c1, float t0,
                  float t1, float *tab, double *acc) {
    const float dt = t1 - t0;
    if (c1)
        for (int64_t i = 0; i < np; ++i) tab[i] = t0 + c1[i] * dt;
    for (int64_t i = 0; i < np; ++i) tab[i] = tab[i] * r[i] * (1.0f - r[i]);
    for (int64_t d = 0; d < d1; ++d) acc[d] = dot(np, tab, xt + d * np);
}

/* ------------------------------------------------------------------ one node */
typedef struct {
    const float *x, *ys, *lmean, *lstd;
    const int64_t *labels, *rows; /* rows: the row of x (and ys) of each sample, or NULL: itself */
    int64_t d1, k, max_iter;
    float lr, reg, tol, eps, b1, b2;
    double score_tol; /* > 0: also stop when the soft-split score stalls (see SCORE_PATIENCE) */
    int init;
    double dir_tol; /* > 0: also stop when the hyperplane's direction has settled (see SCORE_PATIENCE) */
} problem;

/* score_tol > 0: a node stops once its score has not risen above (1 + score_tol) times its best
 * score for this many iterations in a row */
#define SCORE_PATIENCE 5

/* optimise node g (rows [base, base + n)); returns OPCT_OK or OPCT_NO_MEMORY (nothing leaked) */
CLONES static int node(const problem *P, int64_t g, int64_t base, int64_t n, double *xmean, double *xstd,
                float *wb, int64_t *iters) {
    const int64_t d1 = P->d1, k = P->k, dx = d1 - 1;
    const float *x = P->x, *ys = P->ys;
    const int64_t *rows = P->rows;
#define ROW(i) (rows ? rows[base + (i)] : base + (i))
    const int64_t *labels = P->labels;
    const float lr = P->lr, reg = P->reg, tol = P->tol, eps = P->eps, b1 = P->b1, b2 = P->b2;
    int status = OPCT_NO_MEMORY;
    float *xt = NULL, *yt = NULL, *r = NULL, *tab = NULL, *c1 = NULL;
    int32_t *cls = NULL;
    if ((uint64_t)n > (uint64_t)(INT64_MAX / 2) / (uint64_t)(d1 > k ? d1 : k)) goto done;
    const int64_t np = (n + LANES - 1) / LANES * LANES; /* padded sample count */
    xt = alloc_zeros(d1 * np, sizeof(float)); /* feature-major copy: xt[d * np + i] */
    r = alloc_zeros(np, sizeof(float));
    tab = alloc_zeros(np, sizeof(float)); /* per-sample 2 ys·diff - sq (recomputed each iteration) */
    if (!xt || !r || !tab) goto done;
    if (labels) {
        cls = alloc_zeros(n, sizeof(int32_t));
        if (!cls) goto done;
        if (k == 2 && !(c1 = alloc_zeros(np, sizeof(float)))) goto done; /* class-1 indicator */
    } else if (!(yt = alloc_zeros(k * np, sizeof(float)))) { /* target-major copy */
        goto done;
    }
    float w[MAX_WIDTH], m1[MAX_WIDTH], m2[MAX_WIDTH], delta[MAX_WIDTH];
    double acc[MAX_WIDTH], total[MAX_WIDTH], sr[MAX_WIDTH];
    float diff[MAX_WIDTH], table[MAX_WIDTH], per_class[MAX_WIDTH];
    /* standardise each feature (mean 0, population std 1; only an exactly constant one keeps
     * std 1, so features of any scale stay usable) and append the bias column */
    for (int64_t d = 0; d < dx; ++d) {
        double mu = 0.0, var = 0.0;
        for (int64_t i = 0; i < n; ++i) mu += x[ROW(i) * dx + d];
        mu /= (double)(n > 0 ? n : 1);
        for (int64_t i = 0; i < n; ++i) {
            const double v = x[ROW(i) * dx + d] - mu;
            var += v * v;
        }
        double sdv = sqrt(var / (double)(n > 0 ? n : 1));
        if (!(sdv > 0.0)) sdv = 1.0;
        xmean[g * dx + d] = mu;
        xstd[g * dx + d] = sdv;
        const float muf = (float)mu, sdf = (float)sdv;
        for (int64_t i = 0; i < n; ++i) xt[d * np + i] = (x[ROW(i) * dx + d] - muf) / sdf;
    }
    for (int64_t i = 0; i < n; ++i) xt[dx * np + i] = 1.0f;
    if (labels) {
        for (int64_t i = 0; i < n; ++i) cls[i] = (int32_t)labels[base + i];
        if (c1)
            for (int64_t i = 0; i < n; ++i) c1[i] = cls[i] == 1 ? 1.0f : 0.0f;
    } else {
        for (int64_t c = 0; c < k; ++c) {
            const float mu = P->lmean[g * k + c], sdf = P->lstd[g * k + c];
            for (int64_t i = 0; i < n; ++i) yt[c * np + i] = (ys[ROW(i) * k + c] - mu) / sdf;
        }
    }
    const float *mean = labels ? P->lmean + g * k : NULL, *sd = labels ? P->lstd + g * k : NULL;
    /* Σ_i ys_i */
    for (int64_t c = 0; c < k; ++c) total[c] = 0.0;
    if (labels) {
        for (int64_t i = 0; i < n; ++i) total[cls[i]] += 1.0;
        for (int64_t c = 0; c < k; ++c) total[c] = (total[c] - (double)mean[c] * n) / sd[c];
    } else {
        for (int64_t c = 0; c < k; ++c) {
            double s = 0.0;
            for (int64_t i = 0; i < n; ++i) s += yt[c * np + i];
            total[c] = s;
        }
    }
    for (int64_t d = 0; d < d1; ++d) {
        w[d] = wb[g * d1 + d];
        m1[d] = m2[d] = 0.0f;
    }
    if (P->init == 2 && !isnan(w[d1 - 1])) { /* a warm start: the raw hyperplane w·x > t as [w, -t] */
        double bias = (double)w[d1 - 1];
        for (int64_t d = 0; d < dx; ++d) { /* into this node's standardised units, in row order */
            bias += (double)w[d] * xmean[g * dx + d];
            w[d] = (float)((double)w[d] * xstd[g * dx + d]);
        }
        w[d1 - 1] = (float)bias;
        float nrm = 0.0f;
        for (int64_t d = 0; d < d1; ++d) nrm += w[d] * w[d];
        nrm = sqrtf(nrm);
        if (nrm > 0.0f)
            for (int64_t d = 0; d < d1; ++d) w[d] /= nrm;
    } else if (P->init && n > 0) { /* bias = -median projection (numpy's median), then L2-normalise */
        w[d1 - 1] = 0.0f;
        for (int64_t i = 0; i < n; ++i) r[i] = 0.0f;
        for (int64_t d = 0; d < d1 - 1; ++d) {
            const float wd = w[d];
            const float *xd = xt + d * np;
            for (int64_t i = 0; i < n; ++i) r[i] += wd * xd[i];
        }
        const float lo_med = select_kth(r, n, (n - 1) / 2);
        float hi_med = lo_med;
        if (n % 2 == 0) { /* the next larger value: the minimum of the upper part */
            hi_med = r[n / 2];
            for (int64_t i = n / 2 + 1; i < n; ++i) hi_med = r[i] < hi_med ? r[i] : hi_med;
        }
        w[d1 - 1] = -(lo_med + hi_med) / 2.0f;
        float nrm = 0.0f;
        for (int64_t d = 0; d < d1; ++d) nrm += w[d] * w[d];
        nrm = sqrtf(nrm);
        for (int64_t d = 0; d < d1; ++d) w[d] /= nrm;
    }
    float b1t = 1.0f, b2t = 1.0f;
    int64_t it = 0, stalled = 0, settled = 0;
    double best_score = -1.0;
    /* two classes: c1 = class-1 indicator; one dense target: c1 = the target itself */
    const float *fused = c1 ? c1 : ((!labels && k == 1) ? yt : NULL);
    while (it < P->max_iter) {
        ++it;
        b1t *= b1;
        b2t *= b2;
        /* pass 1: soft right membership and its sums (fused, vectorised over samples) */
        float s1 = 0.0f;
        const double rsum = pass1(n, np, d1, w, xt, fused, r, &s1);
        if (fused && !labels) {
            sr[0] = s1;
        } else if (c1) {
            sr[1] = ((double)s1 - (double)mean[1] * rsum) / sd[1];
            sr[0] = ((rsum - (double)s1) - (double)mean[0] * rsum) / sd[0];
        } else if (labels) {
            for (int64_t c = 0; c < k; ++c) per_class[c] = 0.0f;
            for (int64_t i = 0; i < n; ++i) per_class[cls[i]] += r[i];
            for (int64_t c = 0; c < k; ++c) sr[c] = ((double)per_class[c] - (double)mean[c] * rsum) / sd[c];
        } else {
            for (int64_t c = 0; c < k; ++c) sr[c] = dot(np, r, yt + c * np);
        }
        const double n_right = rsum + eps, n_left = (n - rsum) + eps;
        double sq = 0.0, md = 0.0, score = 0.0;
        for (int64_t c = 0; c < k; ++c) {
            const double pr = sr[c] / n_right, pl = (total[c] - sr[c]) / n_left;
            diff[c] = (float)(pr - pl);
            sq += pr * pr - pl * pl;
            score += sr[c] * pr + (total[c] - sr[c]) * pl; /* Σ_children n_child |mean_child|² */
            if (labels) md += (double)mean[c] * diff[c] / sd[c];
        }
        if (P->score_tol > 0.0) { /* the score of the current weights, before this step */
            if (score > best_score * (1.0 + P->score_tol) || it == 1) {
                best_score = score > best_score ? score : best_score;
                stalled = 0;
            } else if (++stalled >= SCORE_PATIENCE) {
                --it; /* this iteration made no step */
                break;
            }
        }
        /* pass 2: d score / d proj_i and the gradient Σ_i coef_i xs_i (fused) */
        if (labels) {
            for (int64_t c = 0; c < k; ++c) table[c] = (float)(2.0 * diff[c] / sd[c] - 2.0 * md - sq);
            if (!c1)
                for (int64_t i = 0; i < n; ++i) tab[i] = table[cls[i]];
        } else if (fused) { /* coef_i = 2 diff y_i - sq = t0 + y_i (t1 - t0) */
            table[0] = (float)(-sq);
            table[1] = (float)(2.0 * diff[0] - sq);
        } else {
            for (int64_t i = 0; i < n; ++i) tab[i] = (float)(-sq);
            for (int64_t c = 0; c < k; ++c) {
                const float two_diff = 2.0f * diff[c];
                const float *yc = yt + c * np;
                for (int64_t i = 0; i < n; ++i) tab[i] += two_diff * yc[i];
            }
        }
        pass2(np, d1, xt, r, fused, table[0], (fused || k > 1) ? table[1] : 0.0f, tab, acc);
        /* L½ penalty (spyct's subgradient; bias excluded), Adam ascent, no sign flips */
        float sqrt_sum = 0.0f;
        for (int64_t d = 0; d < d1; ++d) sqrt_sum += sqrtf(fabsf(w[d]));
        const float norm = sqrt_sum * sqrt_sum / (float)d1;
        float step = 0.0f;
        for (int64_t d = 0; d < d1; ++d) {
            float gd = (float)acc[d];
            if (d < d1 - 1 && w[d] != 0.0f) {
                const float pen = sqrtf(norm / fabsf(w[d]));
                gd -= w[d] > 0.0f ? reg * pen : -reg * pen;
            }
            m1[d] = b1 * m1[d] + (1.0f - b1) * gd;
            m2[d] = b2 * m2[d] + (1.0f - b2) * gd * gd;
            float dl = lr * (m1[d] / (1.0f - b1t)) / (sqrtf(m2[d] / (1.0f - b2t)) + eps);
            if (w[d] > 0.0f && w[d] + dl < 0.0f)
                dl = -w[d] - eps;
            else if (w[d] < 0.0f && w[d] + dl > 0.0f)
                dl = -w[d] + eps;
            delta[d] = dl;
            step += fabsf(dl);
        }
        int done_dir = 0;
        if (P->dir_tol > 0.0) { /* 1 - cos(angle) between [w, b] before and after this step */
            double dt = 0.0, n0 = 0.0, n1 = 0.0;
            for (int64_t d = 0; d < d1; ++d) {
                const double a = (double)w[d], b = (double)(w[d] + delta[d]);
                dt += a * b;
                n0 += a * a;
                n1 += b * b;
            }
            const double moved = n0 > 0.0 && n1 > 0.0 ? 1.0 - dt / sqrt(n0 * n1) : 1.0;
            settled = moved < P->dir_tol ? settled + 1 : 0;
            done_dir = settled >= SCORE_PATIENCE;
        }
        for (int64_t d = 0; d < d1; ++d) w[d] += delta[d];
        if (step / ((float)d1 * lr) < tol || done_dir) break;
    }
#undef ROW
    for (int64_t d = 0; d < d1; ++d) wb[g * d1 + d] = w[d];
    iters[g] = it;
    status = OPCT_OK;
done:
    release(xt);
    release(yt);
    release(r);
    release(tab);
    release(cls);
    release(c1);
    return status;
}

/*
 * Optimise the splits of n_seg nodes; returns OPCT_OK, OPCT_NO_MEMORY or OPCT_BAD_ARGUMENT (then
 * the outputs of the nodes not reached are left as they were).
 *
 * x:       [M, d1 - 1] row-major raw inputs, nodes are contiguous row ranges; each node standardises
 *          them (mean 0, population std 1, exactly constant -> std 1) and appends the bias column;
 *          with rows != NULL, sample i of the nodes is row rows[i] of x (and of ys), x [N, d1 - 1]
 * xmean, xstd: [G, d1 - 1] out: the standardisation of each node (float64)
 * ys:      [M, k] raw targets (dense path) or NULL; standardised with tmean/tstd [G, k]
 * labels:  [M] class ids in [0, k) (label path) or NULL; then ys = (onehot - tmean) / tstd
 * offsets: [G + 1] first row of each node
 * wb:      [G, d1] in: initial weights (init = 1: the raw N(0, eps) draws; the node then sets
 *          the bias to minus the median projection and L2-normalises, as spyct does; init = 2: a
 *          row whose last entry is not NaN is a warm start, the raw hyperplane w.x > t as [w, -t],
 *          which the node maps into its standardised units and L2-normalises, the other rows are
 *          draws as for init = 1), out: optimised weights
 * iters:   [G] out: iterations run
 * score_tol: 0: spyct's stopping rule only; > 0: also stop a node whose score stalls
 * dir_tol: 0: off; > 0: also stop a node once each of SCORE_PATIENCE steps in a row turned its
 *          [w, b] by less than this (1 - cos of the angle): the hard split has settled, while the
 *          soft score would keep rising with the weights' scale
 * rows:    [M] or NULL (see x); labels stay one per sample
 */
int opct_optimise(const float *x, double *xmean, double *xstd, const float *ys, const int64_t *labels,
                  const float *lmean, const float *lstd, const int64_t *offsets, float *wb,
                  int64_t *iters, int64_t n_seg, int64_t d1, int64_t k, int64_t max_iter, double lr,
                  double reg, double tol, double eps, double b1, double b2, int init, double score_tol,
                  double dir_tol, const int64_t *rows) {
    if (d1 < 1 || d1 > MAX_WIDTH || k < 1 || k > MAX_WIDTH || n_seg < 0 || (!ys && !labels))
        return OPCT_BAD_ARGUMENT;
    const problem P = {x, ys, lmean, lstd, labels, rows, d1, k, max_iter, (float)lr, (float)reg,
                       (float)tol, (float)eps, (float)b1, (float)b2, score_tol, init, dir_tol};
    fenv_t env;
    fegetenv(&env);
    fesetenv(FE_DFL_ENV); /* round to nearest, no flush-to-zero: the same floats for every caller */
    int status = OPCT_OK;
    for (int64_t g = 0; g < n_seg && status == OPCT_OK; ++g) {
        const int64_t n = offsets[g + 1] - offsets[g];
        status = n < 0 ? OPCT_BAD_ARGUMENT : node(&P, g, offsets[g], n, xmean, xstd, wb, iters);
    }
    fesetenv(&env);
    return status;
}

/* The hard split of every sample: right[i] = (x_i . w_g > t_g) for the samples [offsets[g],
 * offsets[g+1]) of node g (x [M, d] sorted by node, or with rows != NULL sample i is row rows[i] of
 * x; w [G, d], t [G]), the products and their sum in float32, added left to right: opct.py's
 * _ordered_dot, without gathering a weight row per sample. */
void opct_route(const float *x, const int64_t *rows, const int64_t *offsets, const float *w,
                const float *t, int64_t n_seg, int64_t d, uint8_t *right) {
    fenv_t env;
    fegetenv(&env);
    fesetenv(FE_DFL_ENV);
    for (int64_t g = 0; g < n_seg; ++g) {
        const float *wg = w + g * d;
        const float tg = t[g];
        for (int64_t i = offsets[g]; i < offsets[g + 1]; ++i) {
            const float *xi = x + (rows ? rows[i] : i) * d;
            float p = xi[0] * wg[0];
            for (int64_t j = 1; j < d; ++j) p = p + xi[j] * wg[j];
            right[i] = p > tg;
        }
    }
    fesetenv(&env);
}

/* Per child c = 2 g + right_i of node g (rows [offsets[g], offsets[g+1]), G nodes): the number of
 * rows, and the mean and population std of their targets: y[smp_i] ([N, k] float64; two passes in
 * row order, the same floats as opct.py's _segment_stats, which adds with index_add_ in row order)
 * or, with labels ([M] class of each row), the class frequencies f and sqrt(f (1 - f)) as
 * opct.py's _target_stats. */
void opct_child_stats(const double *y, int64_t k, const int64_t *smp, const int64_t *labels,
                      const int64_t *offsets, const uint8_t *right, int64_t n_seg, int64_t *count,
                      double *mean, double *std) {
    fenv_t env;
    fegetenv(&env);
    fesetenv(FE_DFL_ENV);
    for (int64_t c = 0; c < 2 * n_seg; ++c) {
        count[c] = 0;
        for (int64_t j = 0; j < k; ++j) mean[c * k + j] = 0.0, std[c * k + j] = 0.0;
    }
    for (int64_t g = 0; g < n_seg; ++g)
        for (int64_t i = offsets[g]; i < offsets[g + 1]; ++i) {
            const int64_t c = 2 * g + right[i];
            count[c] += 1;
            if (labels) {
                mean[c * k + labels[i]] += 1.0;
            } else {
                const double *yi = y + smp[i] * k;
                for (int64_t j = 0; j < k; ++j) mean[c * k + j] += yi[j];
            }
        }
    for (int64_t c = 0; c < 2 * n_seg; ++c) {
        const double n = count[c] > 0 ? (double)count[c] : 1.0;
        for (int64_t j = 0; j < k; ++j) mean[c * k + j] = mean[c * k + j] / n;
    }
    if (labels) {
        for (int64_t c = 0; c < 2 * n_seg * k; ++c) std[c] = sqrt(mean[c] * (1 - mean[c]));
    } else {
        for (int64_t g = 0; g < n_seg; ++g)
            for (int64_t i = offsets[g]; i < offsets[g + 1]; ++i) {
                const int64_t c = 2 * g + right[i];
                const double *yi = y + smp[i] * k;
                for (int64_t j = 0; j < k; ++j) {
                    const double dv = yi[j] - mean[c * k + j];
                    std[c * k + j] += dv * dv;
                }
            }
        for (int64_t c = 0; c < 2 * n_seg; ++c) {
            const double n = count[c] > 0 ? (double)count[c] : 1.0;
            for (int64_t j = 0; j < k; ++j) std[c * k + j] = sqrt(std[c * k + j] / n);
        }
    }
    fesetenv(&env);
}

/* Stable partition of each node's rows into its children: the rows [offsets[g], offsets[g+1]) of
 * node g go to [next[2g], next[2g+1]) (lefts, in order) and [next[2g+1], next[2g+2]) (rights, in
 * order); out[j] = order[i] and out_mod[j] = order[i] % n. opct.py's _stable_partition, in O(M). */
void opct_partition(const int64_t *order, const int64_t *offsets, const uint8_t *right, int64_t n_seg,
                    const int64_t *next, int64_t n, int64_t *out, int64_t *out_mod) {
    for (int64_t g = 0; g < n_seg; ++g) {
        int64_t l = next[2 * g], r = next[2 * g + 1];
        for (int64_t i = offsets[g]; i < offsets[g + 1]; ++i) {
            const int64_t j = right[i] ? r++ : l++;
            out[j] = order[i];
            out_mod[j] = order[i] % n;
        }
    }
}
