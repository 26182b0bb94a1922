/* spyct's GradSplitter (one OPCT node split, Adam on the soft-split variance objective) for many
 * nodes at once; each node runs independently in its own aligned buffers, so a node's result never
 * depends on the other nodes of the call (or on threading). Built and loaded by _kernel.py. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define ALIGN 64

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

static float *alloc_f(int64_t n) {
    size_t bytes = (size_t)((n > 0 ? n : 1) * sizeof(float));
    bytes = (bytes + ALIGN - 1) / ALIGN * ALIGN;
    return (float *)aligned_alloc(ALIGN, bytes);
}

/* pass 1 of an iteration: r_i = sigmoid(w · x_i), returns Σ r_i and (c1 != NULL) Σ c1_i r_i */
static inline __attribute__((always_inline)) float pass1(int64_t n, const int64_t D1, const float *w,
                                                         const float *xt, const float *c1, float *r,
                                                         float *s1_out) {
    float rs = 0.0f, s1 = 0.0f;
    for (int64_t i = 0; i < n; ++i) {
        float p = 0.0f;
        for (int64_t d = 0; d < D1; ++d) p += w[d] * xt[d * n + i];
        p = fminf(fmaxf(p, -80.0f), 80.0f);
        const float ri = 1.0f / (1.0f + expf(-p));
        r[i] = ri;
        rs += ri;
        if (c1) s1 += c1[i] * ri;
    }
    *s1_out = s1;
    return rs;
}

/* pass 2: grad_d = Σ_i coef_i x_id with coef_i = (t0 + c1_i (t1 - t0)) r_i (1 - r_i) when c1 != NULL
 * (two classes), else coef_i = tab_i r_i (1 - r_i) */
static inline __attribute__((always_inline)) void pass2(int64_t n, const int64_t D1, const float *xt,
                                                        const float *r, const float *c1, float t0,
                                                        float t1, const float *tab, double *acc) {
    float g[64];
    for (int64_t d = 0; d < D1; ++d) g[d] = 0.0f;
    const float dt = t1 - t0;
    for (int64_t i = 0; i < n; ++i) {
        const float base = c1 ? t0 + c1[i] * dt : tab[i];
        const float c = base * r[i] * (1.0f - r[i]);
        for (int64_t d = 0; d < D1; ++d) g[d] += c * xt[d * n + i];
    }
    for (int64_t d = 0; d < D1; ++d) acc[d] = g[d];
}

#define SPECIALISE(D)                                                                              \
    static float pass1_##D(int64_t n, const float *w, const float *xt, const float *c1, float *r,   \
                           float *s1) {                                                            \
        return pass1(n, D, w, xt, c1, r, s1);                                                      \
    }                                                                                              \
    static void pass2_##D(int64_t n, const float *xt, const float *r, const float *c1, float t0,    \
                          float t1, const float *tab, double *acc) {                               \
        pass2(n, D, xt, r, c1, t0, t1, tab, acc);                                                  \
    }
SPECIALISE(2)
SPECIALISE(3)
SPECIALISE(4)
SPECIALISE(5)
SPECIALISE(6)
SPECIALISE(7)
SPECIALISE(8)
SPECIALISE(9)
SPECIALISE(10)

static float run_pass1(int64_t n, int64_t d1, const float *w, const float *xt, const float *c1,
                       float *r, float *s1) {
    switch (d1) {
        case 2: return pass1_2(n, w, xt, c1, r, s1);
        case 3: return pass1_3(n, w, xt, c1, r, s1);
        case 4: return pass1_4(n, w, xt, c1, r, s1);
        case 5: return pass1_5(n, w, xt, c1, r, s1);
        case 6: return pass1_6(n, w, xt, c1, r, s1);
        case 7: return pass1_7(n, w, xt, c1, r, s1);
        case 8: return pass1_8(n, w, xt, c1, r, s1);
        case 9: return pass1_9(n, w, xt, c1, r, s1);
        case 10: return pass1_10(n, w, xt, c1, r, s1);
        default: return pass1(n, d1, w, xt, c1, r, s1);
    }
}

static void run_pass2(int64_t n, int64_t d1, const float *xt, const float *r, const float *c1, float t0,
                      float t1, const float *tab, double *acc) {
    switch (d1) {
        case 2: pass2_2(n, xt, r, c1, t0, t1, tab, acc); break;
        case 3: pass2_3(n, xt, r, c1, t0, t1, tab, acc); break;
        case 4: pass2_4(n, xt, r, c1, t0, t1, tab, acc); break;
        case 5: pass2_5(n, xt, r, c1, t0, t1, tab, acc); break;
        case 6: pass2_6(n, xt, r, c1, t0, t1, tab, acc); break;
        case 7: pass2_7(n, xt, r, c1, t0, t1, tab, acc); break;
        case 8: pass2_8(n, xt, r, c1, t0, t1, tab, acc); break;
        case 9: pass2_9(n, xt, r, c1, t0, t1, tab, acc); break;
        case 10: pass2_10(n, xt, r, c1, t0, t1, tab, acc); break;
        default: pass2(n, d1, xt, r, c1, t0, t1, tab, acc);
    }
}

/*
 * x:       [M, d1 - 1] row-major raw inputs, nodes are contiguous row ranges; each node standardises
 *          them (mean 0, population std 1, std < 1e-8 -> 1) and appends the bias column
 * xmean, xstd: [G, d1 - 1] out: the standardisation of each node (float64)
 * ys:      [M, k] raw targets (dense path) or NULL; standardised with tmean/tstd [G, k]
 * labels:  [M] class ids (label path) or NULL; then ys = (onehot - tmean) / tstd
 * offsets: [G + 1] first row of each node
 * wb:      [G, d1] in: initial weights (init = 1: the raw N(0, eps) draws; the node then sets
 *          the bias to minus the median projection and L2-normalises, as spyct does), out: optimised
 *          weights
 * iters:   [G] out: iterations run
 */
void opct_optimise(const float *x, double *xmean, double *xstd, const float *ys, const int64_t *labels,
                   const float *lmean, const float *lstd, const int64_t *offsets, float *wb,
                   int64_t *iters, int64_t n_seg,
                   int64_t d1, int64_t k, int64_t max_iter, double lr_, double reg_, double tol_,
                   double eps_, double b1_, double b2_, int init, int n_threads) {
    const float lr = (float)lr_, reg = (float)reg_, tol = (float)tol_, eps = (float)eps_;
    const float b1 = (float)b1_, b2 = (float)b2_;
#pragma omp parallel for schedule(dynamic, 1) num_threads(n_threads)
    for (int64_t g = 0; g < n_seg; ++g) {
        const int64_t base = offsets[g], n = offsets[g + 1] - offsets[g];
        float *xt = alloc_f(d1 * n); /* feature-major copy: xt[d * n + i] */
        float *yt = alloc_f(k * n);  /* target-major copy (dense path) */
        float *r = alloc_f(n);
        float *tab = alloc_f(n); /* per-sample 2 ys·diff - sq (recomputed each iteration) */
        int32_t *cls = labels ? (int32_t *)aligned_alloc(ALIGN, ((size_t)(n > 0 ? n : 1) * 4 + ALIGN - 1) / ALIGN * ALIGN) : NULL;
        float *c1 = (labels && k == 2) ? alloc_f(n) : NULL; /* 1.0f for class 1, two-class nodes */
        float w[64], m1[64], m2[64], delta[64];
        double acc[64], total[64], sr[64];
        float diff[64], table[64];
        const int64_t dx = d1 - 1;
        for (int64_t d = 0; d < dx; ++d) {
            double mu = 0.0, var = 0.0;
            for (int64_t i = 0; i < n; ++i) mu += x[(base + i) * dx + d];
            mu /= (double)(n > 0 ? n : 1);
            for (int64_t i = 0; i < n; ++i) {
                const double v = x[(base + i) * dx + d] - mu;
                var += v * v;
            }
            double sdv = sqrt(var / (double)(n > 0 ? n : 1));
            if (sdv < 1e-8) sdv = 1.0;
            xmean[g * dx + d] = mu;
            xstd[g * dx + d] = sdv;
            const float muf = (float)mu, sdf = (float)sdv;
            for (int64_t i = 0; i < n; ++i) xt[d * n + i] = (x[(base + i) * dx + d] - muf) / sdf;
        }
        for (int64_t i = 0; i < n; ++i) xt[dx * n + i] = 1.0f;
        if (labels) {
            for (int64_t i = 0; i < n; ++i) cls[i] = (int32_t)labels[base + i];
            if (c1)
                for (int64_t i = 0; i < n; ++i) c1[i] = cls[i] == 1 ? 1.0f : 0.0f;
        } else {
            for (int64_t c = 0; c < k; ++c) {
                const float mu = lmean[g * k + c], sdf = lstd[g * k + c];
                for (int64_t i = 0; i < n; ++i) yt[c * n + i] = (ys[(base + i) * k + c] - mu) / sdf;
            }
        }
        const float *mean = labels ? lmean + g * k : NULL, *sd = labels ? lstd + g * k : NULL;
        /* Σ_i ys_i */
        for (int64_t c = 0; c < k; ++c) total[c] = 0.0;
        if (labels) {
            for (int64_t i = 0; i < n; ++i) total[cls[i]] += 1.0;
            for (int64_t c = 0; c < k; ++c) total[c] = (total[c] - (double)mean[c] * n) / sd[c];
        } else {
            for (int64_t c = 0; c < k; ++c) {
                double s = 0.0;
                for (int64_t i = 0; i < n; ++i) s += yt[c * n + i];
                total[c] = s;
            }
        }
        for (int64_t d = 0; d < d1; ++d) {
            w[d] = wb[g * d1 + d];
            m1[d] = m2[d] = 0.0f;
        }
        if (init && n > 0) { /* bias = -median projection (numpy's median), then L2-normalise */
            w[d1 - 1] = 0.0f;
            for (int64_t i = 0; i < n; ++i) r[i] = 0.0f;
            for (int64_t d = 0; d < d1 - 1; ++d) {
                const float wd = w[d];
                const float *xd = xt + d * n;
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
        int64_t it = 0;
        while (it < max_iter) {
            ++it;
            b1t *= b1;
            b2t *= b2;
            /* pass 1: soft right membership and its sums (fused, vectorised over samples) */
            float s1 = 0.0f;
            /* two classes: c1 = class-1 indicator; one dense target: c1 = the target itself */
            const float *fused = c1 ? c1 : ((!labels && k == 1) ? yt : NULL);
            const double rsum = run_pass1(n, d1, w, xt, fused, r, &s1);
            if (fused && !labels) {
                sr[0] = s1;
            } else if (c1) {
                sr[1] = ((double)s1 - (double)mean[1] * rsum) / sd[1];
                sr[0] = ((rsum - (double)s1) - (double)mean[0] * rsum) / sd[0];
            } else if (labels) {
                for (int64_t c = 0; c < k; ++c) {
                    float s = 0.0f;
                    for (int64_t i = 0; i < n; ++i) s += cls[i] == c ? r[i] : 0.0f;
                    sr[c] = ((double)s - (double)mean[c] * rsum) / sd[c];
                }
            } else {
                for (int64_t c = 0; c < k; ++c) {
                    float s = 0.0f;
                    const float *yc = yt + c * n;
                    for (int64_t i = 0; i < n; ++i) s += r[i] * yc[i];
                    sr[c] = s;
                }
            }
            const double n_right = rsum + eps, n_left = (n - rsum) + eps;
            double sq = 0.0, md = 0.0;
            for (int64_t c = 0; c < k; ++c) {
                const double pr = sr[c] / n_right, pl = (total[c] - sr[c]) / n_left;
                diff[c] = (float)(pr - pl);
                sq += pr * pr - pl * pl;
                if (labels) md += (double)mean[c] * diff[c] / sd[c];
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
                    const float *yc = yt + c * n;
                    for (int64_t i = 0; i < n; ++i) tab[i] += two_diff * yc[i];
                }
            }
            run_pass2(n, d1, xt, r, fused, table[0], (fused || k > 1) ? table[1] : 0.0f, tab, acc);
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
            for (int64_t d = 0; d < d1; ++d) w[d] += delta[d];
            if (step / ((float)d1 * lr) < tol) break;
        }
        for (int64_t d = 0; d < d1; ++d) wb[g * d1 + d] = w[d];
        iters[g] = it;
        free(xt);
        free(yt);
        free(r);
        free(tab);
        free(cls);
        free(c1);
    }
}
