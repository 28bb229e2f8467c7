/* Elman network baseline: 2 inputs, 4 tanh hidden units, context layer = hidden
 * outputs of the previous step, linear output. Fixed weights, no online training:
 * the output weights are solved so the network's small-signal gain equals a PD law
 * that balances the default plant (docs/controllers.md, "Elman"). */
#include "control/fx.h"
#include "control/laws.h"

#include <string.h>

static const float el_w[CTL_EL_H][2] = {{1.0f, 0.0f}, {0.0f, 1.0f}, {0.5f, 0.5f}, {0.5f, -0.5f}};
static const float el_v34[2] = {1.0f, 0.5f}; /* output weights of the two mixing units */

static float tanh_fx(float x)
{
    float ax = x < 0.0f ? -x : x;
    float e = fx_expf_neg(2.0f * ax);
    float t = (1.0f - e) / (1.0f + e);
    return x < 0.0f ? -t : t;
}

static void elman_build(ctl_elman_t *n)
{
    /* Linearised around 0 with context weight c: h = W·x/(1 − c), so the output gain
     * on x_i is Σ_j v_j W_ji/(1 − c); solve v_1, v_2 for (kp·th_s, kd·dth_s). */
    memcpy(n->w, el_w, sizeof n->w);
    float g = 1.0f - n->ctx;
    n->vout[2] = el_v34[0];
    n->vout[3] = el_v34[1];
    n->vout[0] = g * n->kp * n->th_s - 0.5f * (el_v34[0] + el_v34[1]);
    n->vout[1] = g * n->kd * n->dth_s - 0.5f * (el_v34[0] - el_v34[1]);
}

void elman_defaults(ctl_elman_t *n)
{
    n->kp = 150.0f;
    n->kd = 18.0f;
    n->th_s = 0.05f;
    n->dth_s = 0.5f;
    n->ctx = 0.25f;
    memset(n->h, 0, sizeof n->h);
    elman_build(n);
}

void elman_reset(ctl_elman_t *n) { memset(n->h, 0, sizeof n->h); }

int elman_set_param(ctl_elman_t *n, uint8_t index, float v)
{
    switch (index) {
    case 0: if (!(v >= 0.0f && v <= 1e4f)) return -2; n->kp = v; break;
    case 1: if (!(v >= 0.0f && v <= 1e3f)) return -2; n->kd = v; break;
    case 2: if (!(v >= 1e-3f && v <= 1.0f)) return -2; n->th_s = v; break;
    case 3: if (!(v >= 1e-2f && v <= 20.0f)) return -2; n->dth_s = v; break;
    case 4: if (!(v >= 0.0f && v <= 0.9f)) return -2; n->ctx = v; break;
    default: return -1;
    }
    elman_build(n);
    return 0;
}

float elman_step(ctl_elman_t *n, const ctl_meas_t *m)
{
    float x0 = (m->theta - m->theta_ref) / n->th_s;
    float x1 = m->theta_dot / n->dth_s;
    float out = 0.0f;
    for (uint8_t j = 0; j < CTL_EL_H; ++j) {
        float h = tanh_fx(n->w[j][0] * x0 + n->w[j][1] * x1 + n->ctx * n->h[j]);
        n->h[j] = h;
        out += n->vout[j] * h;
    }
    return out;
}
