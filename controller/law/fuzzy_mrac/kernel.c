/* One tick of the six fuzzy_mrac channels: law.py's passes, written out again in C.
 *
 * law.py (FuzzyMracChannels) is the reference and the documentation: each statement here is
 * one of its statements, with the same operands in the same order, so that with
 * -ffp-contract=off (hal/native.py) every double rounds as Python's does and the results are
 * bit-identical (tests/unit/test_fuzzy_mrac_kernel.py compares them). Change the maths there
 * first, then here.
 *
 * Everything lives in one block of doubles (FIELDS, below): gains fixed at construction,
 * filter states, θ, and the tick's inputs r, y and output u. kernel.py reads the layout from
 * fmrac_names and fmrac_counts, so the two cannot drift apart. No allocation, no libm call.
 */

#include <stdint.h>

#define N 6
#define P 7 /* adaptive parameters per leg: k+, k-, b1..b3, kc+, kc- */

#define FIELDS(X)                                                                          \
    X(inv_t, 1) X(c1, 1) X(wn2, 1) X(two_zeta_wn, 1) X(v_ext, 1) X(v_ret_neg, 1)           \
    X(fv_ext, 1) X(fv_ret, 1) X(half_stroke, 1) X(p11, 1) X(p12, 1) X(p21, 1) X(p22, 1)    \
    X(g1, 1) X(g2, 1) X(sixth, 1) X(frozen, 1) X(c2, 1) X(known, 1)                        \
    X(r_in, N) X(y_in, N) X(u_out, N) X(known_r_m, N) X(known_v_m_s, N) X(known_a_m_s2, N) \
    X(prefilter, N) X(alpha_v, N) X(alpha_a, N) X(a_max, N) X(c_acc, N) X(lead, N)         \
    X(r_prev_m, N) X(rdot_prev_m_s, N) X(rdot1_m_s, N) X(rdot2_m_s, N) X(rddot_m_s2, N)    \
    X(r_model_m, N) X(w_m_s, N) X(a_m_s2, N) X(model_y, N) X(model_v, N) X(ym_m, N)        \
    X(kp, N) X(kp_far, N) X(inv_far, N) X(kd, N) X(alpha, N) X(alpha_p, N) X(near, N)      \
    X(e_m, N) X(edot_m_s, N) X(edot1_m_s, N) X(e_filtered_m, N) X(feedback_scale, N)       \
    X(u_fb_v, N) X(gate_m, N) X(dead_zone_m, N)                                            \
    X(tau_c, N) X(inv_wc, N) X(inv_wf, N) X(alpha_c, N) X(c_filtered, N) X(hold_decay, N)  \
    X(inv_wb, N) X(moved_m_s, N) X(rho, N) X(stroke_ratio, N) X(limit, N) X(adapting, N)   \
    X(hp_a, N) X(margin_amp, N) X(margin_gap, N) X(margin_confirm, N) X(backoff, N)        \
    X(scale_min, N) X(period_lo, N) X(period_hi, N) X(band, N * 7)                         \
    X(direction_ff, N * 3) X(direction_c, N * 3) X(keep, N)                                \
    X(theta, N * P) X(lo, N * P) X(hi, N * P) X(pull, N * P) X(gain_mean, N * P)           \
    X(gain_own, N * P) X(drive, N * P)

#define DECLARE(name, count) double name[count];
typedef struct {
    FIELDS(DECLARE)
} Law;

#define NAME(name, count) #name " "
#define COUNT(name, count) count,

/* The block's layout, in order: the fields' names (space-separated) and their lengths. */
const char fmrac_names[] = FIELDS(NAME);
const int fmrac_counts[] = {FIELDS(COUNT)};
const int fmrac_fields = sizeof fmrac_counts / sizeof fmrac_counts[0];

static void prefilter(Law *b) {
    const double inv_t = b->inv_t[0], c1 = b->c1[0], wn2 = b->wn2[0], tzw = b->two_zeta_wn[0];
    const double v_ext = b->v_ext[0], v_ret = b->v_ret_neg[0];
    const double fv_ext = b->fv_ext[0], fv_ret = b->fv_ret[0], c2 = b->c2[0];
    const int exact = b->known[0] != 0.0;
    b->known[0] = 0.0;
    for (int n = 0; n < N; n++) {
        double r = b->r_in[n];
        if (exact) {
            r = b->known_r_m[n];
            double rd = b->known_v_m_s[n], rdd;
            if (rd > fv_ext || rd < fv_ret) { /* a jump (a step motion): the model shapes it */
                rd = 0.0;
                rdd = 0.0;
            } else if (rd > v_ext) {
                rd = v_ext;
                rdd = 0.0;
            } else if (rd < v_ret) {
                rd = v_ret;
                rdd = 0.0;
            } else { /* ṙ rises at most a_max a tick: a motion may start at speed */
                double am = b->a_max[n];
                rdd = b->known_a_m_s2[n];
                rdd = rdd > am ? am : (rdd < -am ? -am : rdd);
                double rise = am / inv_t, prev = b->rdot_prev_m_s[n];
                if (rd > prev + rise) {
                    rd = prev + rise;
                    rdd = am;
                } else if (rd < prev - rise) {
                    rd = prev - rise;
                    rdd = -am;
                }
            }
            b->rdot1_m_s[n] = rd;
            b->rdot2_m_s[n] = rd;
            b->rddot_m_s2[n] = rdd;
            b->r_prev_m[n] = r;
            b->rdot_prev_m_s[n] = rd;
            if (b->prefilter[n] != 0.0)
                r = r + c1 * rd + c2 * rdd;
        } else if (b->prefilter[n] != 0.0) {
            double a = b->alpha_v[n];
            double rd = (r - b->r_prev_m[n]) * inv_t;
            rd = rd > fv_ext ? fv_ext : (rd < fv_ret ? fv_ret : rd);
            rd = b->rdot1_m_s[n] = b->rdot1_m_s[n] + a * (rd - b->rdot1_m_s[n]);
            rd = b->rdot2_m_s[n] = b->rdot2_m_s[n] + a * (rd - b->rdot2_m_s[n]);
            rd = rd > v_ext ? v_ext : (rd < v_ret ? v_ret : rd);
            double rdd = b->rddot_m_s2[n] =
                b->rddot_m_s2[n]
                + b->alpha_a[n] * ((rd - b->rdot_prev_m_s[n]) * inv_t - b->rddot_m_s2[n]);
            double am = b->a_max[n];
            rdd = rdd > am ? am : (rdd < -am ? -am : rdd);
            b->r_prev_m[n] = r;
            b->rdot_prev_m_s[n] = rd;
            r = r + c1 * rd + b->c_acc[n] * rdd;
        }
        b->r_model_m[n] = r;
        double vm = b->model_v[n];
        double am = b->a_m_s2[n] = wn2 * (r - b->model_y[n]) - tzw * vm;
        b->w_m_s[n] = vm + b->lead[n] * am;
    }
}

static void model_step(Law *b) {
    const double p11 = b->p11[0], p12 = b->p12[0], p21 = b->p21[0], p22 = b->p22[0];
    const double g1 = b->g1[0], g2 = b->g2[0];
    for (int n = 0; n < N; n++) {
        double yn = b->model_y[n], vn = b->model_v[n], rn = b->r_model_m[n];
        b->ym_m[n] = yn;
        b->model_y[n] = p11 * yn + p12 * vn + g1 * rn;
        b->model_v[n] = p21 * yn + p22 * vn + g2 * rn;
    }
}

static void feedback(Law *b) {
    const double inv_t = b->inv_t[0];
    for (int n = 0; n < N; n++) {
        double e = b->ym_m[n] - b->y_in[n];
        double a = b->alpha[n];
        double edot = b->edot1_m_s[n] =
            b->edot1_m_s[n] + a * ((e - b->e_m[n]) * inv_t - b->edot1_m_s[n]);
        edot = b->edot_m_s[n] = b->edot_m_s[n] + a * (edot - b->edot_m_s[n]);
        b->e_m[n] = e;
        double e_p = b->e_filtered_m[n] =
            b->e_filtered_m[n] + b->alpha_p[n] * (e - b->e_filtered_m[n]);
        double x = e_p * b->inv_far[n];
        double lam = x * x / (1.0 + x * x);
        b->u_fb_v[n] = (((1.0 - lam) * b->kp[n] + lam * b->kp_far[n]) * e_p + b->kd[n] * edot)
                       * b->feedback_scale[n];
        b->gate_m[n] = e * (b->near[n] + lam * (1.0 - b->near[n]));
    }
}

static void feedforward(Law *b) {
    const double half = b->half_stroke[0];
    for (int n = 0; n < N; n++) {
        double w = b->w_m_s[n];
        double c = (w + b->tau_c[n] * b->a_m_s2[n]) * b->inv_wc[n];
        c = c > 0.0 ? c / (1.0 + c) : c / (1.0 - c);
        c = b->c_filtered[n] = b->c_filtered[n] + b->alpha_c[n] * (c - b->c_filtered[n]);
        double wp = w > 0.0 ? w : 0.0;
        double wn = w - wp;
        double speed = wp - wn;
        double q = b->moved_m_s[n] * b->hold_decay[n];
        q = b->moved_m_s[n] = speed > q ? speed : q;
        q *= b->inv_wb[n];
        b->rho[n] = 1.0 / (1.0 + q * q);
        double s = b->y_in[n] / half;
        s = s > 1.0 ? 1.0 : (s < -1.0 ? -1.0 : s);
        double m0, m1, m2;
        if (s >= 0.0) {
            m0 = 0.0;
            m1 = 1.0 - s;
            m2 = s;
        } else {
            m0 = -s;
            m1 = 1.0 + s;
            m2 = 0.0;
        }
        double cp = c > 0.0 ? c : 0.0;
        double cn = c - cp;
        b->stroke_ratio[n] = s;
        const double *th = b->theta + n * P;
        double u = b->u_fb_v[n];
        u += th[0] * wp + th[1] * wn + th[2] * m0 + th[3] * m1 + th[4] * m2;
        u += th[5] * cp + th[6] * cn;
        double lim = b->limit[n];
        if (u > lim) {
            u = lim;
            b->adapting[n] = 0.0;
        } else if (u < -lim) {
            u = -lim;
            b->adapting[n] = 0.0;
        } else {
            b->adapting[n] = 1.0;
        }
        b->u_out[n] = u;
        double *x = b->band + n * 7;
        double a = b->hp_a[n];
        double h1 = a * (x[1] + u - x[0]);
        double h = a * (x[2] + h1 - x[1]);
        x[0] = u;
        x[1] = h1;
        x[2] = h;
        double since = x[4] = x[4] + 1.0;
        double amp = b->margin_amp[n];
        if ((h > amp && x[3] <= 0.0) || (h < -amp && x[3] >= 0.0)) {
            x[3] = h > 0.0 ? 1.0 : -1.0;
            double last = x[6];
            if (since <= b->margin_gap[n]
                && (x[5] < 2.0
                    || (since >= b->period_lo[n] * last && since <= b->period_hi[n] * last))) {
                x[5] += 1.0;
                if (x[5] >= b->margin_confirm[n]) {
                    double sc = b->feedback_scale[n] * b->backoff[n];
                    b->feedback_scale[n] = sc > b->scale_min[n] ? sc : b->scale_min[n];
                }
            } else {
                x[5] = 1.0;
            }
            x[6] = since;
            x[4] = 0.0;
        }
    }
}

static void adapt(Law *b) {
    double sum[P] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0}; /* the drives' sums, in leg order */
    for (int n = 0; n < N; n++) {
        if (b->adapting[n] == 0.0)
            continue;
        double *d = b->drive + n * P;
        double g = b->gate_m[n] * b->feedback_scale[n];
        double gd = b->gate_m[n], dz = b->dead_zone_m[n];
        double gz = (gd > dz ? gd - dz : (gd < -dz ? gd + dz : 0.0)) * b->feedback_scale[n];
        double w = b->w_m_s[n];
        double wp = w > 0.0 ? w : 0.0;
        double x0 = gz * wp;
        double x1 = gz * (w - wp);
        const double *m = b->direction_ff + n * 3;
        sum[0] += d[0] = m[0] * x0 + m[1] * x1;
        sum[1] += d[1] = m[1] * x0 + m[2] * x1;
        double g_rho = g * b->rho[n];
        double x = b->stroke_ratio[n];
        if (x >= 0.0) {
            sum[2] += d[2] = g_rho * 0.0;
            sum[3] += d[3] = g_rho * (1.0 - x);
            sum[4] += d[4] = g_rho * x;
        } else {
            sum[2] += d[2] = g_rho * -x;
            sum[3] += d[3] = g_rho * (1.0 + x);
            sum[4] += d[4] = g_rho * 0.0;
        }
        double c = b->c_filtered[n];
        double cp = c > 0.0 ? c : 0.0;
        double q = w * b->inv_wf[n];
        double gzc = gz / (1.0 + q * q);
        x0 = gzc * cp;
        x1 = gzc * (c - cp);
        m = b->direction_c + n * 3;
        sum[5] += d[5] = m[0] * x0 + m[1] * x1;
        sum[6] += d[6] = m[1] * x0 + m[2] * x1;
    }
    double mean[P];
    for (int k = 0; k < P; k++)
        mean[k] = sum[k] * b->sixth[0];
    for (int n = 0; n < N; n++) {
        if (b->adapting[n] == 0.0)
            continue;
        double *th = b->theta + n * P;
        const double *lo = b->lo + n * P, *hi = b->hi + n * P, *d = b->drive + n * P;
        const double *pull = b->pull + n * P, *a = b->gain_mean + n * P;
        const double *own = b->gain_own + n * P, keep = b->keep[n];
        for (int k = 0; k < P; k++) {
            double v = th[k] * keep + pull[k] + a[k] * mean[k] + own[k] * d[k];
            th[k] = v > hi[k] ? hi[k] : (v < lo[k] ? lo[k] : v);
        }
    }
}

/* The block's address in two halves, each below 2^31: ctypes passes a Python int as a C int
 * without allocating, while a pointer argument costs a converter object on every call. */
void fmrac_update(int low31, int high) {
    Law *b = (Law *)(((uintptr_t)(unsigned)high << 31) | (uintptr_t)(unsigned)low31);
    prefilter(b);
    model_step(b);
    feedback(b);
    feedforward(b);
    if (b->frozen[0] == 0.0)
        adapt(b);
}
