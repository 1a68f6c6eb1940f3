/* Centre before drive: see centring.h (and server/devices/sim/centring.py, line for line). */
#include "centring.h"

int hfrr_centring_begin(hfrr_centring *c, hfrr_sdft *e, hfrr_real vbus, hfrr_real x0_m)
{
    hfrr_ctrl_params *p = &c->p;
    p->kind = HFRR_KIND_PI;
    p->frequency_hz = HFRR_R(HFRR_RELAX_HZ);
    p->amplitude_m = HFRR_R(0.0);
    p->ramp_s = HFRR_R(0.0);
    p->kp = HFRR_R(HFRR_CENTRE_KP);
    p->ki = HFRR_R(HFRR_CENTRE_KI);
    p->kpb = p->kib = p->v_open = HFRR_R(0.0);
    p->vbus = vbus;
    p->hamming = 0;
    p->antiwindup = 1;
    p->period_s = HFRR_R(HFRR_PERIOD_S);
    p->t0_s = HFRR_R(0.0);
    (void)hfrr_ctrl_derive(p); /* 50 Hz fits every ring */
    hfrr_ctrl_reset(p, &c->s, e);
    c->n = c->inside = c->burst_start = c->bursts = 0u;
    c->bursting = 0;
    c->relaxed_v = HFRR_R(HFRR_PLANT_R_OHM) *
                   (HFRR_R(HFRR_PLANT_SIGMA0_N_PER_M) + HFRR_R(HFRR_PLANT_K_N_PER_M)) *
                   HFRR_R(HFRR_CENTRE_TOLERANCE_M) / HFRR_R(HFRR_PLANT_KS_N_PER_A);
    c->holding_v = HFRR_R(0.0);
    c->start_x = c->last_x = x0_m;
    c->centred = !(x0_m > HFRR_R(HFRR_CENTRE_TOLERANCE_M) ||
                   x0_m < -HFRR_R(HFRR_CENTRE_TOLERANCE_M));
    return !c->centred;
}

/* Centring.feed's decision at the end of a step. */
static void decide(hfrr_centring *c)
{
    hfrr_real h = c->holding_v < HFRR_R(0.0) ? -c->holding_v : c->holding_v;
    if (c->bursting) {
        uint32_t done = c->n - c->burst_start;
        if (done >= HFRR_RELAX_TICKS) {
            c->bursting = 0;
            c->p.amplitude_m = HFRR_R(0.0);
            c->inside = 0u;
        } else {
            c->p.amplitude_m = HFRR_R(HFRR_RELAX_AMPLITUDE_M) *
                               (HFRR_R(1.0) - (hfrr_real)done / (hfrr_real)HFRR_RELAX_TICKS);
        }
    } else if (c->inside >= HFRR_CENTRE_HOLD_TICKS) {
        if (h <= c->relaxed_v) {
            c->centred = 1;
        } else if (c->n < HFRR_CENTRE_TIMEOUT_TICKS) {
            c->bursts++;
            c->bursting = 1;
            c->burst_start = c->n;
            c->p.amplitude_m = HFRR_R(HFRR_RELAX_AMPLITUDE_M);
        }
    }
}

hfrr_ctrl_out hfrr_centring_step(hfrr_centring *c, hfrr_sdft *e, hfrr_real x_m)
{
    hfrr_ctrl_out out;
    hfrr_real ax = x_m < HFRR_R(0.0) ? -x_m : x_m;
    if (c->bursting && c->n == c->burst_start) { /* apply_reference: the burst's phase */
        c->p.t0_s = (hfrr_real)c->burst_start * c->p.period_s;
        (void)hfrr_ctrl_derive(&c->p);
    }
    out = hfrr_ctrl_sample(&c->p, &c->s, e, c->n, x_m, HFRR_R(1.0));
    c->inside = ax <= HFRR_R(HFRR_CENTRE_TOLERANCE_M) ? c->inside + 1u : 0u;
    c->n++;
    c->holding_v = c->p.ki * c->s.i1;
    c->last_x = x_m;
    if (c->n % HFRR_CENTRE_STEP == 0u) decide(c);
    return out;
}

int hfrr_centring_done(const hfrr_centring *c)
{
    return c->centred || c->n >= HFRR_CENTRE_TIMEOUT_TICKS;
}
