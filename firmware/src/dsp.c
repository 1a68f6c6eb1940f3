/* The DSP firmware core: see dsp.h. Section numbers refer to docs/dsp-protocol.md. */
#include "dsp.h"

#include <math.h>

#include "cobs.h"
#include "crc32.h"
#include "hal.h"
#include "wire.h"

#define TICKS_PER_MS (HFRR_SAMPLE_RATE_HZ / 1000u)
#define STATUS_PERIOD_TICKS (HFRR_SAMPLE_RATE_HZ / HFRR_STATUS_RATE_HZ)
#define OVERVOLTAGE_TICKS 10u

static const char DEFAULT_FIRMWARE_ID[] = "hfrr-dsp 1.0.0";

/* ---------------------------------------------------------------------------------------
 * Queues (background side under hal_critical; the tick only pushes STATUS and pages)
 * --------------------------------------------------------------------------------------- */

static void push_reply(hfrr_dsp *d, uint32_t seq, uint32_t type, uint32_t error, uint32_t detail)
{
    uint32_t next = (d->reply_head + 1u) % HFRR_REPLY_RING;
    if (error != 0u) {
        d->nacks_sent++;
        d->rx_bad[error < 9u ? error : 0u]++;
        if (d->rx_errors != 0xFFFFFFFFu) d->rx_errors++;
    }
    if (next == d->reply_tail) return; /* host flooding us: drop the reply, counted above */
    d->replies[d->reply_head].acked_seq = seq;
    d->replies[d->reply_head].acked_type = type & 0xFFu;
    d->replies[d->reply_head].error = error;
    d->replies[d->reply_head].detail = detail > 0xFFFFu ? 0xFFFFu : detail;
    d->reply_head = next;
}

_Static_assert(HFRR_STATUS_RING <= HFRR_SMALL_RING_MAX && HFRR_SLOW_RING <= HFRR_SMALL_RING_MAX &&
                   HFRR_CENTRING_RING <= HFRR_SMALL_RING_MAX,
               "a small ring is longer than HFRR_SMALL_RING_MAX");
_Static_assert(HFRR_STATUS_LEN <= HFRR_SMALL_PAYLOAD_MAX &&
                   HFRR_CENTRING_LEN <= HFRR_SMALL_PAYLOAD_MAX,
               "a small payload is longer than HFRR_SMALL_PAYLOAD_MAX");

static void small_ring_init(hfrr_small_ring *r, uint32_t type, uint32_t len, uint32_t capacity)
{
    r->type = type;
    r->len = len;
    r->capacity = capacity;
}

/* The slot of the next message of ring r (the oldest is dropped when the ring is full). */
static hfrr_octet *small_ring_push(hfrr_small_ring *r)
{
    hfrr_octet *p = r->payload[r->head];
    uint32_t next = (r->head + 1u) % r->capacity;
    if (next == r->tail) r->tail = (r->tail + 1u) % r->capacity;
    r->head = next;
    return p;
}

static void push_status(hfrr_dsp *d)
{
    hfrr_octet *p = small_ring_push(&d->small[HFRR_RING_STATUS]);
    uint32_t flags = (d->configured ? HFRR_STATUS_FLAG_CONFIGURED : 0u) |
                     (d->driving ? HFRR_STATUS_FLAG_OUTPUT_ACTIVE : 0u) |
                     (d->heater.enabled ? HFRR_STATUS_FLAG_HEATER_ACTIVE : 0u);
    hfrr_put_u8(p + HFRR_STATUS_STATE, d->state);
    hfrr_put_u8(p + HFRR_STATUS_FLAGS, flags);
    hfrr_put_u16(p + HFRR_STATUS_TRIP_MASK, d->trip_mask);
    hfrr_put_u32(p + HFRR_STATUS_RX_ERRORS, d->rx_errors);
    hfrr_put_u64(p + HFRR_STATUS_SAMPLES_SENT, d->samples_sent);
    hfrr_put_u32(p + HFRR_STATUS_SAMPLES_DROPPED, d->samples_dropped);
}

static void push_slow(hfrr_dsp *d, uint64_t k, hfrr_real fluid_c)
{
    hfrr_octet *p = small_ring_push(&d->small[HFRR_RING_SLOW]);
    hfrr_put_u64(p + HFRR_SLOW_SAMPLE_INDEX, k);
    hfrr_put_u64(p + HFRR_SLOW_MOTION_START_INDEX, d->motion_k);
    hfrr_put_f32(p + HFRR_SLOW_FLUID_TEMPERATURE_C, (float)fluid_c);
    hfrr_put_f32(p + HFRR_SLOW_HEATER_DUTY, (float)d->heater.duty);
    hfrr_put_f32(p + HFRR_SLOW_AMBIENT_TEMPERATURE_C, (float)d->last_ambient_c);
    hfrr_put_f32(p + HFRR_SLOW_AMBIENT_RH_PCT, (float)d->last_rh_pct);
}

/* CENTRING (section 8.5b): the move started (drive index not yet known) or ended. */
static void push_centring(hfrr_dsp *d, int ended)
{
    const hfrr_centring *c = &d->cen;
    hfrr_octet *p = small_ring_push(&d->small[HFRR_RING_CENTRING]);
    hfrr_put_u64(p + HFRR_CENTRING_START_INDEX, d->centre_k);
    hfrr_put_u64(p + HFRR_CENTRING_DRIVE_INDEX,
                 ended ? d->centre_k + c->n : HFRR_MOTION_NOT_STARTED);
    hfrr_put_f32(p + HFRR_CENTRING_START_OFFSET_M, (float)c->start_x);
    hfrr_put_f32(p + HFRR_CENTRING_OFFSET_M, (float)c->last_x);
    hfrr_put_f32(p + HFRR_CENTRING_HOLDING_V, (float)c->holding_v);
    hfrr_put_u8(p + HFRR_CENTRING_RESULT,
                !ended ? HFRR_CENTRING_MOVING
                       : (c->centred ? HFRR_CENTRING_CENTRED : HFRR_CENTRING_TIMEOUT));
    hfrr_put_u8(p + HFRR_CENTRING_BURSTS, c->bursts > 255u ? 255u : c->bursts);
    hal_event(d, HFRR_EV_CENTRING, ended ? 1u : 0u);
}

static void heater_off(hfrr_dsp *d)
{
    d->heater.enabled = 0;
    hfrr_heater_reset(&d->heater);
    hal_heater_write(HFRR_R(0.0));
}

/* Close the page being filled and hand it to the UART (or drop it: ring full). */
static void publish_page(hfrr_dsp *d)
{
    hfrr_page *pg = &d->pages[d->page_head];
    uint32_t next = (d->page_head + 1u) % HFRR_PAGE_RING;
    if (d->page_fill == 0u) return;
    pg->count = d->page_fill;
    d->page_fill = 0u;
    if (next == d->page_tail) {
        d->samples_dropped += pg->count;
        return;
    }
    d->samples_sent += pg->count;
    d->page_head = next;
}

/* ---------------------------------------------------------------------------------------
 * Output and trips (tick context, or background inside hal_critical)
 * --------------------------------------------------------------------------------------- */

void hfrr_dsp_coil_off(hfrr_dsp *d)
{
    d->driving = 0;
    d->centring = 0;
    d->ramping_down = 0;
    d->last_u = HFRR_R(0.0);
    hal_coil_write(HFRR_R(0.0), d->vbus, 0);
    publish_page(d);
}

static void begin_ramp_down(hfrr_dsp *d)
{
    hfrr_real t = (hfrr_real)(d->k - d->motion_k) * d->cp.period_s;
    hfrr_real r = hfrr_ramp_factor(&d->cp, t);
    d->ramping_down = 1;
    d->ramp_k0 = d->k;
    d->ramp_r0 = r < d->ramp_cap ? r : d->ramp_cap;
}

static void trip(hfrr_dsp *d, uint32_t bit, int ramp)
{
    d->trip_mask |= bit;
    d->state = HFRR_STATE_TRIPPED;
    heater_off(d);
    if (ramp && d->driving && !d->centring && d->cfg.ramp_s > 0.0f) {
        if (!d->ramping_down) begin_ramp_down(d);
    } else if (d->driving) {
        hfrr_dsp_coil_off(d);
    }
    push_status(d);
    hal_event(d, HFRR_EV_TRIP, bit);
}

/* Soft stop (section 10.2): the effective ramp factor falls linearly from its present value
 * to 0 over ramp_s; returns 1 when it has reached 0. */
static int ramp_down_step(hfrr_dsp *d)
{
    hfrr_real ticks = (hfrr_real)d->cfg.ramp_s * (hfrr_real)HFRR_SAMPLE_RATE_HZ;
    hfrr_real left = HFRR_R(1.0) - (hfrr_real)(d->k - d->ramp_k0) / ticks;
    if (left <= HFRR_R(0.0)) {
        d->ramp_cap = HFRR_R(0.0);
        return 1;
    }
    d->ramp_cap = d->ramp_r0 * left;
    return 0;
}

/* ---------------------------------------------------------------------------------------
 * Control tick (10 kHz)
 * --------------------------------------------------------------------------------------- */

static void record(hfrr_dsp *d, int32_t counts, hfrr_real u, hfrr_real amp)
{
    hfrr_page *pg;
    hfrr_octet *r;
    uint32_t dec = d->cfg.decimation;
    if (d->k % dec != 0u) return;
    pg = &d->pages[d->page_head];
    if (d->page_fill == 0u) {
        pg->first_sample_index = d->k;
        pg->decimation = dec;
    }
    r = pg->records + (size_t)d->page_fill * HFRR_SAMPLE_RECORD_LEN;
    hfrr_put_u32(r + HFRR_SAMPLE_RECORD_POSITION_COUNTS, (uint32_t)counts);
    hfrr_put_f32(r + HFRR_SAMPLE_RECORD_VOLTAGE_V, (float)u);
    hfrr_put_f32(r + HFRR_SAMPLE_RECORD_FRICTION_N, (float)hal_adc_read(HFRR_ADC_FRICTION_N));
    hfrr_put_f32(r + HFRR_SAMPLE_RECORD_NORMAL_FORCE_N, (float)hal_adc_read(HFRR_ADC_NORMAL_FORCE_N));
    hfrr_put_f32(r + HFRR_SAMPLE_RECORD_AMPLITUDE_M, (float)amp);
    hfrr_put_f32(r + HFRR_SAMPLE_RECORD_CONTACT_POTENTIAL_V,
                 (float)hal_adc_read(HFRR_ADC_CONTACT_POTENTIAL_V));
    if (++d->page_fill >= d->per_page) publish_page(d);
}

/* Amplitude band (trip bit 3): closed loop, from ramp_s + 1 s, out of band for 0.5 s. */
static int band_lost(hfrr_dsp *d, hfrr_real amp)
{
    hfrr_real a = (hfrr_real)d->cfg.amplitude_m, band = HFRR_R(0.5) * a, err;
    if (d->cfg.controller == HFRR_CTRL_OPEN_LOOP || d->state != HFRR_STATE_RUNNING ||
        d->opt.no_amplitude_band)
        return 0;
    if (d->motion_k == HFRR_MOTION_NOT_STARTED || d->k < d->band_start_k) return 0;
    if (band < HFRR_R(HFRR_BAND_MIN_M)) band = HFRR_R(HFRR_BAND_MIN_M);
    err = amp - a;
    if (!(err > band || err < -band)) {
        d->band_since = 0u;
        return 0;
    }
    if (d->band_since == 0u) d->band_since = d->k + 1u;
    return (hfrr_real)(d->k + 1u - d->band_since) >=
           HFRR_R(HFRR_BAND_DWELL_S) * (hfrr_real)HFRR_SAMPLE_RATE_HZ;
}

static void interlocks_before(hfrr_dsp *d, hfrr_real x)
{
    hfrr_real bus = hal_adc_read(HFRR_ADC_BUS_V);
    uint32_t silent = d->tick - d->last_host_tick;
    if (bus > HFRR_R(HFRR_BUS_RATING_V)) trip(d, HFRR_TRIP_OVERVOLTAGE, 0);
    if ((d->state == HFRR_STATE_RUNNING || d->state == HFRR_STATE_STOPPING) &&
        silent > d->timeout_ticks) {
        trip(d, HFRR_TRIP_HEARTBEAT_LOST, 1);
        hal_event(d, HFRR_EV_HEARTBEAT_LOST, silent);
    }
    if (d->driving && (x > (hfrr_real)d->cfg.travel_limit_m ||
                       x < -(hfrr_real)d->cfg.travel_limit_m))
        trip(d, HFRR_TRIP_TRAVEL, 0);
}

/* The measured coil voltage beyond 1.1 x the clamp for OVERVOLTAGE_TICKS ticks. */
static int coil_over(hfrr_dsp *d)
{
    hfrr_real coil = hal_adc_read(HFRR_ADC_COIL_V);
    d->coil_over_ticks =
        (coil > HFRR_R(1.1) * d->vbus || coil < -HFRR_R(1.1) * d->vbus) ? d->coil_over_ticks + 1u
                                                                       : 0u;
    return d->coil_over_ticks >= OVERVOLTAGE_TICKS;
}

static void start_drive(hfrr_dsp *d);

/* Drive the coil with a control output clamped to the bus and record the tick; 0 when the
 * output is not finite (INTERNAL trip: the tick is recorded at rest and its page published). */
static int drive_output(hfrr_dsp *d, int32_t counts, hfrr_ctrl_out out)
{
    hfrr_real u;
    d->last_u_cmd = out.u_cmd;
    d->last_amp = out.amp_m;
    u = out.u_cmd > d->vbus ? d->vbus : (out.u_cmd < -d->vbus ? -d->vbus : out.u_cmd);
    if (!isfinite(u) || !isfinite(out.amp_m)) {
        trip(d, HFRR_TRIP_INTERNAL, 0);
        record(d, counts, HFRR_R(0.0), HFRR_R(0.0));
        publish_page(d);
        return 0;
    }
    hal_coil_write(u, d->vbus, 1);
    d->last_u = u;
    record(d, counts, u, out.amp_m);
    return 1;
}

/* A tick of the centring move (section 8.5b) after the interlocks; returns 0 when the move
 * was not needed (the drive takes this tick). The move ends on a page of its own. */
static int centring_tick(hfrr_dsp *d, int32_t counts, hfrr_real x)
{
    if (d->centring == 1) { /* the first tick after START_MOTION */
        d->centring = 2;
        if (!hfrr_centring_begin(&d->cen, &d->es, d->vbus, x)) {
            push_centring(d, 1);
            start_drive(d);
            return 0;
        }
        push_centring(d, 0);
    }
    if (!drive_output(d, counts, hfrr_centring_step(&d->cen, &d->es, x))) return 1;
    if (coil_over(d)) trip(d, HFRR_TRIP_OVERVOLTAGE, 0);
    d->k++;
    if (d->driving && hfrr_centring_done(&d->cen)) {
        publish_page(d);
        push_centring(d, 1);
        start_drive(d);
    }
    return 1;
}

void hfrr_dsp_tick(hfrr_dsp *d)
{
    int32_t counts;
    hfrr_real x;
    hfrr_ctrl_out out;
    d->tick++;
    if (!d->driving) {
        hal_coil_write(HFRR_R(0.0), d->vbus, 0);
        if (d->state == HFRR_STATE_RUNNING) { /* a test before START_MOTION: stream at rest */
            counts = hal_encoder_counts();
            interlocks_before(d, (hfrr_real)counts * HFRR_R(HFRR_POSITION_COUNT_M));
            record(d, counts, HFRR_R(0.0), HFRR_R(0.0));
            if (d->state == HFRR_STATE_RUNNING) d->k++;
            else publish_page(d);
        }
        hfrr_heater_step(d);
        return;
    }
    counts = hal_encoder_counts();
    x = (hfrr_real)counts * HFRR_R(HFRR_POSITION_COUNT_M);
    interlocks_before(d, x);
    if (!d->driving) { /* tripped off in this tick: the tick's record goes out with u = 0 */
        record(d, counts, HFRR_R(0.0), d->last_amp);
        publish_page(d);
        hfrr_heater_step(d);
        return;
    }
    if (d->centring && centring_tick(d, counts, x)) {
        hfrr_heater_step(d);
        return;
    }
    if (d->ramping_down && ramp_down_step(d)) {
        hfrr_dsp_coil_off(d);
        if (d->state == HFRR_STATE_STOPPING) {
            d->state = HFRR_STATE_IDLE;
        }
        push_status(d);
        hal_event(d, HFRR_EV_OUTPUT_OFF, 0u);
        hfrr_heater_step(d);
        return;
    }
    out = hfrr_ctrl_sample(&d->cp, &d->cs, &d->es, d->k - d->motion_k, x, d->ramp_cap);
    if (!drive_output(d, counts, out)) return;
    if (coil_over(d)) trip(d, HFRR_TRIP_OVERVOLTAGE, 0);
    else if (band_lost(d, out.amp_m)) trip(d, HFRR_TRIP_AMPLITUDE_BAND, 0);
    d->k++;
    hfrr_heater_step(d);
}

/* 10 Hz while a test streams (bath tick b since START, b = k of the same tick): the SLOW of
 * the readings and the duty of the last period, the checks of section 9.4 (a failed sensor
 * first, then the hard limit, then no rise), then the heater loop on the new reading. */
void hfrr_heater_step(hfrr_dsp *d)
{
    uint64_t b;
    hfrr_real t_s, fluid;
    if (d->state != HFRR_STATE_RUNNING && d->state != HFRR_STATE_STOPPING) {
        hal_heater_write(HFRR_R(0.0));
        return;
    }
    b = d->bath_k++;
    if (b % HFRR_SLOW_PERIOD_TICKS != 0u) return;
    t_s = (hfrr_real)(b / HFRR_SLOW_PERIOD_TICKS) / HFRR_R(HFRR_SLOW_RATE_HZ);
    fluid = hal_adc_read(HFRR_ADC_FLUID_TEMPERATURE_C);
    d->last_fluid_c = fluid;
    d->last_ambient_c = hal_adc_read(HFRR_ADC_AMBIENT_TEMPERATURE_C);
    d->last_rh_pct = hal_adc_read(HFRR_ADC_HUMIDITY_PCT);
    if (b > 0u) {
        push_slow(d, b, fluid);
        if (hfrr_sensor_fault(&d->tchk, t_s, fluid)) trip(d, HFRR_TRIP_TEMPERATURE_SENSOR, 0);
        else if (fluid > (hfrr_real)d->cfg.temperature_limit_c)
            trip(d, HFRR_TRIP_OVER_TEMPERATURE, 0);
        else if (d->heater.enabled && hfrr_heater_no_rise(&d->tchk, t_s, d->heater.duty, fluid))
            trip(d, HFRR_TRIP_HEATER_FAULT, 0);
        if (d->state == HFRR_STATE_TRIPPED) return;
    }
    hal_heater_write(hfrr_heater_update(&d->heater, HFRR_R(1.0) / HFRR_R(HFRR_SLOW_RATE_HZ), fluid));
}

/* ---------------------------------------------------------------------------------------
 * Commands (background, under hal_critical)
 * --------------------------------------------------------------------------------------- */

static int finite_f(float v) { return isfinite(v); }

/* Section 8.2 in the order of the host codec (server/devices/dsp/protocol.py Configure),
 * then what only the DSP knows (capabilities, rate, its limits, the gain bounds). Returns
 * the payload offset of the first bad field, or -1. */
static int check_configure(const hfrr_config *c)
{
    const float f4[4] = {c->kp, c->ki, c->kpb, c->kib};
    const int off4[4] = {HFRR_CONFIGURE_KP, HFRR_CONFIGURE_KI, HFRR_CONFIGURE_KPB,
                         HFRR_CONFIGURE_KIB};
    int i;
    size_t n;
    hfrr_real frac;
    if (c->controller > HFRR_CTRL_DAC) return HFRR_CONFIGURE_CONTROLLER;
    if (c->flags & ~(uint32_t)(HFRR_CFG_ANTIWINDUP | HFRR_CFG_HAMMING_WINDOW | HFRR_CFG_HEATER |
                               HFRR_CFG_CENTRE))
        return HFRR_CONFIGURE_FLAGS;
    if (c->decimation < 1u) return HFRR_CONFIGURE_DECIMATION;
    if (c->heartbeat_timeout_ms < 1u) return HFRR_CONFIGURE_HEARTBEAT_TIMEOUT_MS;
    for (i = 0; i < 4; ++i)
        if (!finite_f(f4[i]) || !(f4[i] >= 0.0f)) return off4[i];
    if (!finite_f(c->frequency_hz) || !(c->frequency_hz > 0.0f))
        return HFRR_CONFIGURE_FREQUENCY_HZ;
    if (!finite_f(c->travel_limit_m) || !(c->travel_limit_m > 0.0f))
        return HFRR_CONFIGURE_TRAVEL_LIMIT_M;
    if (!finite_f(c->voltage_limit_v) || !(c->voltage_limit_v > 0.0f))
        return HFRR_CONFIGURE_VOLTAGE_LIMIT_V;
    if (!finite_f(c->amplitude_m) || !(c->amplitude_m >= 0.0f)) return HFRR_CONFIGURE_AMPLITUDE_M;
    if (!finite_f(c->voltage_amplitude_v) || !(c->voltage_amplitude_v >= 0.0f))
        return HFRR_CONFIGURE_VOLTAGE_AMPLITUDE_V;
    if (c->amplitude_m > c->travel_limit_m) return HFRR_CONFIGURE_AMPLITUDE_M;
    if (c->voltage_amplitude_v > c->voltage_limit_v) return HFRR_CONFIGURE_VOLTAGE_AMPLITUDE_V;
    if (!finite_f(c->ramp_s) || !(c->ramp_s >= 0.0f)) return HFRR_CONFIGURE_RAMP_S;
    if (!finite_f(c->heater_setpoint_c) || !(c->heater_setpoint_c >= 0.0f))
        return HFRR_CONFIGURE_HEATER_SETPOINT_C;
    if (!finite_f(c->temperature_limit_c) || !(c->temperature_limit_c > 0.0f))
        return HFRR_CONFIGURE_TEMPERATURE_LIMIT_C;
    if (!finite_f(c->heater_kp_per_k) || !(c->heater_kp_per_k >= 0.0f))
        return HFRR_CONFIGURE_HEATER_KP_PER_K;
    if (!finite_f(c->heater_ti_s) || !(c->heater_ti_s > 0.0f)) return HFRR_CONFIGURE_HEATER_TI_S;
    if (c->flags & HFRR_CFG_HEATER) {
        if (!(c->heater_setpoint_c < c->temperature_limit_c)) return HFRR_CONFIGURE_HEATER_SETPOINT_C;
        if (!(c->heater_kp_per_k > 0.0f)) return HFRR_CONFIGURE_HEATER_KP_PER_K;
    }
    /* DSP side (what hfrr dsp-emulator checks beyond the codec) */
    if (!(HFRR_ACCEPTED_CAPS & (1u << c->controller))) return HFRR_CONFIGURE_CONTROLLER;
    if ((double)c->frequency_hz > (double)HFRR_SAMPLE_RATE_HZ / 4.0)
        return HFRR_CONFIGURE_FREQUENCY_HZ;
    hfrr_samples_per_period((hfrr_real)c->frequency_hz, HFRR_R(HFRR_PERIOD_S), &n, &frac);
    if (n + 2u > HFRR_SDFT_SLOTS) return HFRR_CONFIGURE_FREQUENCY_HZ;
    if ((c->flags & HFRR_CFG_HEATER) && !(HFRR_ACCEPTED_CAPS & HFRR_CAP_HEATER))
        return HFRR_CONFIGURE_FLAGS;
    if (c->decimation > 1u && !(HFRR_ACCEPTED_CAPS & HFRR_CAP_DECIMATION))
        return HFRR_CONFIGURE_DECIMATION;
    if (c->heartbeat_timeout_ms > HFRR_MAX_HEARTBEAT_TIMEOUT_MS)
        return HFRR_CONFIGURE_HEARTBEAT_TIMEOUT_MS;
    if ((double)c->ramp_s > HFRR_MAX_RAMP_S) return HFRR_CONFIGURE_RAMP_S;
    if ((double)c->travel_limit_m > HFRR_MAX_TRAVEL_M) return HFRR_CONFIGURE_TRAVEL_LIMIT_M;
    if (c->controller == HFRR_CTRL_OPEN_LOOP) {
        if ((double)c->voltage_amplitude_v > HFRR_MAX_OPEN_LOOP_V)
            return HFRR_CONFIGURE_VOLTAGE_AMPLITUDE_V;
        return -1;
    }
    if ((double)c->kp > HFRR_MAX_KP) return HFRR_CONFIGURE_KP;
    if ((double)c->ki > HFRR_MAX_KI) return HFRR_CONFIGURE_KI;
    if (c->controller == HFRR_CTRL_DAC) {
        if ((double)c->kpb > HFRR_MAX_KP) return HFRR_CONFIGURE_KPB;
        if ((double)c->kib > HFRR_MAX_KI) return HFRR_CONFIGURE_KIB;
    }
    return -1;
}

static void parse_configure(const hfrr_octet *p, hfrr_config *c)
{
    c->controller = hfrr_get_u8(p + HFRR_CONFIGURE_CONTROLLER);
    c->flags = hfrr_get_u8(p + HFRR_CONFIGURE_FLAGS);
    c->decimation = hfrr_get_u16(p + HFRR_CONFIGURE_DECIMATION);
    c->heartbeat_timeout_ms = hfrr_get_u32(p + HFRR_CONFIGURE_HEARTBEAT_TIMEOUT_MS);
    c->kp = hfrr_get_f32(p + HFRR_CONFIGURE_KP);
    c->ki = hfrr_get_f32(p + HFRR_CONFIGURE_KI);
    c->kpb = hfrr_get_f32(p + HFRR_CONFIGURE_KPB);
    c->kib = hfrr_get_f32(p + HFRR_CONFIGURE_KIB);
    c->frequency_hz = hfrr_get_f32(p + HFRR_CONFIGURE_FREQUENCY_HZ);
    c->amplitude_m = hfrr_get_f32(p + HFRR_CONFIGURE_AMPLITUDE_M);
    c->voltage_amplitude_v = hfrr_get_f32(p + HFRR_CONFIGURE_VOLTAGE_AMPLITUDE_V);
    c->ramp_s = hfrr_get_f32(p + HFRR_CONFIGURE_RAMP_S);
    c->travel_limit_m = hfrr_get_f32(p + HFRR_CONFIGURE_TRAVEL_LIMIT_M);
    c->voltage_limit_v = hfrr_get_f32(p + HFRR_CONFIGURE_VOLTAGE_LIMIT_V);
    c->heater_setpoint_c = hfrr_get_f32(p + HFRR_CONFIGURE_HEATER_SETPOINT_C);
    c->temperature_limit_c = hfrr_get_f32(p + HFRR_CONFIGURE_TEMPERATURE_LIMIT_C);
    c->heater_kp_per_k = hfrr_get_f32(p + HFRR_CONFIGURE_HEATER_KP_PER_K);
    c->heater_ti_s = hfrr_get_f32(p + HFRR_CONFIGURE_HEATER_TI_S);
}

static void on_configure(hfrr_dsp *d, uint32_t seq, const hfrr_octet *payload)
{
    hfrr_config c;
    int bad;
    if (d->state == HFRR_STATE_RUNNING || d->state == HFRR_STATE_STOPPING) {
        push_reply(d, seq, HFRR_MSG_CONFIGURE, HFRR_ERR_BUSY, 0u);
        return;
    }
    parse_configure(payload, &c);
    bad = check_configure(&c);
    if (bad >= 0) {
        push_reply(d, seq, HFRR_MSG_CONFIGURE, HFRR_ERR_BAD_VALUE, (uint32_t)bad);
        hal_event(d, HFRR_EV_NACK_CONFIGURE, (uint32_t)bad);
        return;
    }
    d->cfg = c;
    d->configured = 1;
    push_reply(d, seq, HFRR_MSG_CONFIGURE, 0u, 0u);
    push_status(d);
    hal_event(d, HFRR_EV_CONFIGURE, 0u);
}

static const int KINDS[4] = {HFRR_KIND_OF_CTRL_OPEN_LOOP, HFRR_KIND_OF_CTRL_PI, HFRR_KIND_OF_CTRL_PR,
                             HFRR_KIND_OF_CTRL_DAC};

/* Controller parameters from the stored CONFIGURE (what Controller.__init__ builds). */
static void load_params(hfrr_dsp *d)
{
    const hfrr_config *c = &d->cfg;
    hfrr_ctrl_params *p = &d->cp;
    hfrr_real vlim = (hfrr_real)c->voltage_limit_v;
    p->kind = KINDS[c->controller];
    p->frequency_hz = (hfrr_real)c->frequency_hz;
    p->amplitude_m = (hfrr_real)c->amplitude_m;
    p->ramp_s = (hfrr_real)c->ramp_s;
    p->kp = (hfrr_real)c->kp;
    p->ki = (hfrr_real)c->ki;
    p->kpb = (hfrr_real)c->kpb;
    p->kib = (hfrr_real)c->kib;
    p->v_open = (hfrr_real)c->voltage_amplitude_v;
    p->vbus = vlim < HFRR_R(HFRR_BUS_VOLTAGE_V) ? vlim : HFRR_R(HFRR_BUS_VOLTAGE_V);
    p->hamming = (c->flags & HFRR_CFG_HAMMING_WINDOW) ? 1 : 0;
    p->antiwindup = (c->flags & HFRR_CFG_ANTIWINDUP) ? 1 : 0;
    p->period_s = HFRR_R(HFRR_PERIOD_S);
    p->t0_s = HFRR_R(0.0);
    if (p->kind == HFRR_KIND_OPEN_LOOP) p->kp = p->ki = p->kpb = p->kib = HFRR_R(0.0);
    else if (p->kind != HFRR_KIND_DAC) p->kpb = p->kib = HFRR_R(0.0);
    if (p->kind != HFRR_KIND_OPEN_LOOP) p->v_open = HFRR_R(0.0);
    (void)hfrr_ctrl_derive(p); /* checked in check_configure */
    d->vbus = p->vbus;
}

static void on_start(hfrr_dsp *d, uint32_t seq)
{
    uint32_t ms;
    if (!d->configured) {
        push_reply(d, seq, HFRR_MSG_START, HFRR_ERR_NOT_CONFIGURED, 0u);
        return;
    }
    if (d->state != HFRR_STATE_IDLE) {
        push_reply(d, seq, HFRR_MSG_START, HFRR_ERR_BUSY, 0u);
        return;
    }
    load_params(d);
    hfrr_ctrl_reset(&d->cp, &d->cs, &d->es);
    ms = d->opt.heartbeat_timeout_ms ? d->opt.heartbeat_timeout_ms : d->cfg.heartbeat_timeout_ms;
    d->timeout_ticks = ms * TICKS_PER_MS;
    {
        uint32_t dec = d->cfg.decimation;
        uint32_t in_window = (HFRR_SAMPLE_RATE_HZ * HFRR_PAGE_FLUSH_MS + 1000u * dec - 1u) /
                             (1000u * dec);
        d->per_page = in_window < HFRR_MAX_SAMPLES_PER_PAGE ? in_window
                                                            : HFRR_MAX_SAMPLES_PER_PAGE;
        if (d->per_page < 1u) d->per_page = 1u;
    }
    d->motion_k = HFRR_MOTION_NOT_STARTED;
    d->bath_k = 0u;
    d->heater.setpoint_c = (hfrr_real)d->cfg.heater_setpoint_c;
    d->heater.kp_per_k = (hfrr_real)d->cfg.heater_kp_per_k;
    d->heater.ti_s = (hfrr_real)d->cfg.heater_ti_s;
    d->heater.antiwindup = (d->cfg.flags & HFRR_CFG_ANTIWINDUP) ? 1 : 0;
    d->heater.enabled = (d->cfg.flags & HFRR_CFG_HEATER) ? 1 : 0;
    hfrr_heater_reset(&d->heater);
    hfrr_temp_checks_reset(&d->tchk);
    d->small[HFRR_RING_SLOW].head = d->small[HFRR_RING_SLOW].tail = 0u;
    d->small[HFRR_RING_CENTRING].head = d->small[HFRR_RING_CENTRING].tail = 0u;
    d->centring = 0;
    d->band_since = 0u;
    d->coil_over_ticks = 0u;
    d->k = 0u;
    d->samples_sent = 0u;
    d->samples_dropped = 0u;
    d->page_fill = 0u;
    d->ramping_down = 0;
    d->ramp_cap = HFRR_R(1.0);
    d->last_amp = HFRR_R(0.0);
    d->last_host_tick = d->tick;
    d->state = HFRR_STATE_RUNNING;
    d->driving = 0; /* START_MOTION drives the coil */
    push_reply(d, seq, HFRR_MSG_START, 0u, 0u);
    push_status(d);
    hal_event(d, HFRR_EV_START, 0u);
}

/* The configured controller drives from this tick on (after the centring move, if any). */
static void start_drive(hfrr_dsp *d)
{
    hfrr_ctrl_reset(&d->cp, &d->cs, &d->es);
    d->centring = 0;
    d->motion_k = d->k;
    d->band_start_k = d->k + (uint64_t)floor(((double)d->cfg.ramp_s + HFRR_BAND_SETTLE_S) *
                                                 (double)HFRR_SAMPLE_RATE_HZ + 0.5);
    d->band_since = 0u;
    d->ramp_cap = HFRR_R(1.0);
    d->driving = 1;
    push_slow(d, d->k, d->last_fluid_c); /* announces motion_start_index (section 8.5a) */
    push_status(d);
    hal_event(d, HFRR_EV_START_MOTION, 0u);
}

static void on_start_motion(hfrr_dsp *d, uint32_t seq)
{
    if (d->state != HFRR_STATE_RUNNING) {
        push_reply(d, seq, HFRR_MSG_START_MOTION, HFRR_ERR_BUSY, 0u);
        return;
    }
    push_reply(d, seq, HFRR_MSG_START_MOTION, 0u, 0u);
    if (d->driving) return; /* already driving (or centring) */
    if (d->cfg.flags & HFRR_CFG_CENTRE) { /* the move first, from the next tick (8.5b) */
        publish_page(d);
        d->centring = 1;
        d->centre_k = d->k;
        d->driving = 1;
        push_status(d);
        return;
    }
    start_drive(d);
}

static void on_stop(hfrr_dsp *d, uint32_t seq)
{
    uint32_t was = d->state;
    push_reply(d, seq, HFRR_MSG_STOP, 0u, 0u);
    heater_off(d);
    if (was == HFRR_STATE_IDLE) return;
    if (was == HFRR_STATE_RUNNING) {
        if (!d->driving) { /* the coil was never driven: the test ends here */
            publish_page(d);
            d->state = HFRR_STATE_IDLE;
        } else if (d->cfg.ramp_s > 0.0f && !d->centring) {
            begin_ramp_down(d);
            d->state = HFRR_STATE_STOPPING;
        } else {
            hfrr_dsp_coil_off(d);
            d->state = HFRR_STATE_IDLE;
        }
    } else if (was == HFRR_STATE_TRIPPED) {
        d->trip_mask = 0u;
        d->state = d->driving ? HFRR_STATE_STOPPING : HFRR_STATE_IDLE;
    }
    push_status(d);
    hal_event(d, HFRR_EV_STOP, was);
}

/* ---------------------------------------------------------------------------------------
 * Receiving (section 11: the order of checks)
 * --------------------------------------------------------------------------------------- */

/* A frame rejected before its header can be trusted: counted, never answered. */
static void reject_silently(hfrr_dsp *d, uint32_t code)
{
    d->rx_bad[code]++;
    if (d->rx_errors != 0xFFFFFFFFu) d->rx_errors++;
}

static void on_frame(hfrr_dsp *d)
{
    size_t n = hfrr_cobs_decode(d->rx_buf, d->rx_len, d->rx_raw, sizeof d->rx_raw);
    const hfrr_octet *raw = d->rx_raw, *payload = d->rx_raw + HFRR_HEADER_LEN;
    uint32_t version, type, plen, seq, want, expect;
    if (n == 0u) { /* 1: COBS */
        reject_silently(d, HFRR_ERR_BAD_FRAMING);
        return;
    }
    if (n < HFRR_HEADER_LEN + HFRR_CRC_LEN || n > HFRR_MAX_RAW_FRAME_LEN) { /* 2 */
        reject_silently(d, HFRR_ERR_BAD_LENGTH);
        return;
    }
    version = hfrr_get_u8(raw + HFRR_HEADER_VERSION);
    type = hfrr_get_u8(raw + HFRR_HEADER_MSG_TYPE);
    plen = hfrr_get_u16(raw + HFRR_HEADER_PAYLOAD_LEN);
    seq = hfrr_get_u32(raw + HFRR_HEADER_SEQ);
    want = hfrr_get_u32(raw + n - HFRR_CRC_LEN);
    if (hfrr_crc32(raw, n - HFRR_CRC_LEN) != want) { /* 3 */
        push_reply(d, seq, type, HFRR_ERR_BAD_CRC, 0u);
        return;
    }
    if (!(d->opt.ignore_heartbeats && type == HFRR_MSG_HEARTBEAT))
        d->last_host_tick = d->tick; /* a good CRC: the host is alive */
    if (version != HFRR_PROTOCOL_VERSION) { /* 4 */
        push_reply(d, seq, type, HFRR_ERR_BAD_VERSION, 0u);
        return;
    }
    if (plen != n - HFRR_HEADER_LEN - HFRR_CRC_LEN) { /* 5 */
        push_reply(d, seq, type, HFRR_ERR_BAD_LENGTH, (uint32_t)(n - 12u));
        return;
    }
    switch (type) { /* 6 */
    case HFRR_MSG_CONFIGURE: expect = HFRR_CONFIGURE_LEN; break;
    case HFRR_MSG_START: expect = HFRR_START_LEN; break;
    case HFRR_MSG_STOP: expect = HFRR_STOP_LEN; break;
    case HFRR_MSG_START_MOTION: expect = HFRR_START_MOTION_LEN; break;
    case HFRR_MSG_HEARTBEAT: expect = HFRR_HEARTBEAT_LEN; break;
    default:
        push_reply(d, seq, type, HFRR_ERR_UNKNOWN_TYPE, 0u);
        return;
    }
    if (plen != expect) { /* 7 */
        push_reply(d, seq, type, HFRR_ERR_BAD_LENGTH, plen);
        return;
    }
    if (type == HFRR_MSG_HEARTBEAT) {
        uint32_t fl = hfrr_get_u8(payload);
        if (fl & ~(uint32_t)(HFRR_HB_REQUEST_HELLO | HFRR_HB_REQUEST_STATUS)) { /* 8 */
            push_reply(d, seq, type, HFRR_ERR_BAD_VALUE, 0u);
            return;
        }
        d->rx_frames_ok++;
        if (fl & HFRR_HB_REQUEST_HELLO) d->hello_pending = 1u;
        if (fl & HFRR_HB_REQUEST_STATUS) {
            hal_critical_enter();
            push_status(d);
            hal_critical_exit();
        }
        return;
    }
    d->rx_frames_ok++;
    hal_critical_enter();
    if (type == HFRR_MSG_CONFIGURE) on_configure(d, seq, payload);
    else if (type == HFRR_MSG_START) on_start(d, seq);
    else if (type == HFRR_MSG_START_MOTION) on_start_motion(d, seq);
    else on_stop(d, seq);
    hal_critical_exit();
}

void hfrr_dsp_receive(hfrr_dsp *d, const hfrr_octet *data, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        hfrr_octet b = (hfrr_octet)(data[i] & 0xFFu);
        if (b == 0u) {
            if (d->rx_overflow) d->rx_overflow = 0;
            else if (d->rx_len > 0u) on_frame(d);
            d->rx_len = 0u;
        } else if (d->rx_overflow) {
            continue;
        } else if (d->rx_len == sizeof d->rx_buf) { /* over 1029 octets: drop as they come */
            d->rx_overflow = 1;
            d->rx_len = 0u;
            reject_silently(d, HFRR_ERR_BAD_FRAMING);
        } else {
            d->rx_buf[d->rx_len++] = b;
        }
    }
}

/* ---------------------------------------------------------------------------------------
 * Transmitting: ACK/NACK, then HELLO, then STATUS, then SAMPLES; one frame at a time
 * --------------------------------------------------------------------------------------- */

static size_t build_payload(hfrr_dsp *d, uint32_t *type)
{
    hfrr_octet *p = d->tx_raw + HFRR_HEADER_LEN;
    size_t i, n;
    if (d->reply_tail != d->reply_head) {
        const hfrr_reply *r = &d->replies[d->reply_tail];
        hfrr_put_u32(p + HFRR_ACK_ACKED_SEQ, r->acked_seq);
        hfrr_put_u8(p + HFRR_ACK_ACKED_TYPE, r->acked_type);
        if (r->error == 0u) {
            *type = HFRR_MSG_ACK;
            n = HFRR_ACK_LEN;
        } else {
            hfrr_put_u8(p + HFRR_NACK_ERROR, r->error);
            hfrr_put_u16(p + HFRR_NACK_DETAIL, r->detail);
            *type = HFRR_MSG_NACK;
            n = HFRR_NACK_LEN;
        }
        d->reply_tail = (d->reply_tail + 1u) % HFRR_REPLY_RING;
        return n;
    }
    if (d->hello_pending) {
        const char *id = d->opt.firmware_id;
        d->hello_pending = 0u;
        hfrr_put_u8(p + HFRR_HELLO_PROTOCOL_VERSION, HFRR_PROTOCOL_VERSION);
        for (i = 0; i < HFRR_FIRMWARE_ID_LEN; ++i) {
            uint32_t ch = *id ? (uint32_t)(unsigned char)*id++ : 0u;
            hfrr_put_u8(p + HFRR_HELLO_FIRMWARE_ID + i, (ch >= 0x20u && ch <= 0x7Eu) ? ch : 0u);
        }
        hfrr_put_u32(p + HFRR_HELLO_CAPABILITIES, HFRR_ACCEPTED_CAPS);
        hfrr_put_u32(p + HFRR_HELLO_SAMPLE_RATE_HZ, HFRR_SAMPLE_RATE_HZ);
        *type = HFRR_MSG_HELLO;
        return HFRR_HELLO_LEN;
    }
    for (i = 0; i < HFRR_SMALL_RINGS; ++i) {
        hfrr_small_ring *r = &d->small[i];
        if (r->tail == r->head) continue;
        for (n = 0; n < r->len; ++n) p[n] = r->payload[r->tail][n];
        r->tail = (r->tail + 1u) % r->capacity;
        *type = r->type;
        return r->len;
    }
    if (d->page_tail != d->page_head) {
        const hfrr_page *pg = &d->pages[d->page_tail];
        size_t rec = (size_t)pg->count * HFRR_SAMPLE_RECORD_LEN;
        hfrr_put_u64(p + HFRR_SAMPLES_HEAD_FIRST_SAMPLE_INDEX, pg->first_sample_index);
        hfrr_put_u16(p + HFRR_SAMPLES_HEAD_COUNT, pg->count);
        hfrr_put_u16(p + HFRR_SAMPLES_HEAD_DECIMATION, pg->decimation);
        for (i = 0; i < rec; ++i) p[HFRR_SAMPLES_HEAD_LEN + i] = pg->records[i];
        d->page_tail = (d->page_tail + 1u) % HFRR_PAGE_RING;
        *type = HFRR_MSG_SAMPLES;
        return HFRR_SAMPLES_HEAD_LEN + rec;
    }
    return (size_t)-1;
}

/* Encode the next queued message into tx_wire; 0 if there is none. */
static int next_frame(hfrr_dsp *d)
{
    uint32_t type = 0u, crc;
    size_t plen, raw_len;
    hal_critical_enter();
    plen = build_payload(d, &type);
    hal_critical_exit();
    if (plen == (size_t)-1) return 0;
    hfrr_put_u8(d->tx_raw + HFRR_HEADER_VERSION, HFRR_PROTOCOL_VERSION);
    hfrr_put_u8(d->tx_raw + HFRR_HEADER_MSG_TYPE, type);
    hfrr_put_u16(d->tx_raw + HFRR_HEADER_PAYLOAD_LEN, (uint32_t)plen);
    hfrr_put_u32(d->tx_raw + HFRR_HEADER_SEQ, d->seq);
    raw_len = HFRR_HEADER_LEN + plen;
    crc = hfrr_crc32(d->tx_raw, raw_len);
    hfrr_put_u32(d->tx_raw + raw_len, crc);
    raw_len += HFRR_CRC_LEN;
    d->tx_len = hfrr_cobs_encode(d->tx_raw, raw_len, d->tx_wire);
    d->tx_wire[d->tx_len++] = 0u;
    d->tx_pos = 0u;
    d->seq++;
    d->frames_sent++;
    return 1;
}

static void transmit(hfrr_dsp *d)
{
    for (;;) {
        if (d->tx_pos < d->tx_len) {
            size_t n = hal_uart_write(d->tx_wire + d->tx_pos, d->tx_len - d->tx_pos);
            d->tx_pos += n;
            d->bytes_sent += n;
            if (d->tx_pos < d->tx_len) return;
        }
        if (!next_frame(d)) return;
    }
}

void hfrr_dsp_poll(hfrr_dsp *d)
{
    hfrr_octet buf[256];
    size_t n;
    while ((n = hal_uart_read(buf, sizeof buf)) > 0u) hfrr_dsp_receive(d, buf, n);
    if ((uint32_t)(d->tick - d->last_status_tick) >= STATUS_PERIOD_TICKS) {
        d->last_status_tick = d->tick;
        hal_critical_enter();
        push_status(d);
        hal_critical_exit();
    }
    transmit(d);
}

void hfrr_dsp_init(hfrr_dsp *d, const hfrr_dsp_options *opt)
{
    size_t i;
    unsigned char *raw = (unsigned char *)d;
    for (i = 0; i < sizeof *d; ++i) raw[i] = 0u;
    if (opt) d->opt = *opt;
    if (!d->opt.firmware_id) d->opt.firmware_id = DEFAULT_FIRMWARE_ID;
    hfrr_crc32_init();
    small_ring_init(&d->small[HFRR_RING_CENTRING], HFRR_MSG_CENTRING, HFRR_CENTRING_LEN,
                    HFRR_CENTRING_RING);
    small_ring_init(&d->small[HFRR_RING_STATUS], HFRR_MSG_STATUS, HFRR_STATUS_LEN,
                    HFRR_STATUS_RING);
    small_ring_init(&d->small[HFRR_RING_SLOW], HFRR_MSG_SLOW, HFRR_SLOW_LEN, HFRR_SLOW_RING);
    d->state = HFRR_STATE_IDLE;
    d->vbus = HFRR_R(HFRR_BUS_VOLTAGE_V);
    d->ramp_cap = HFRR_R(1.0);
    d->cfg.decimation = 1u;
    d->per_page = HFRR_MAX_SAMPLES_PER_PAGE;
    d->motion_k = HFRR_MOTION_NOT_STARTED;
    hal_coil_write(HFRR_R(0.0), d->vbus, 0);
    hal_heater_write(HFRR_R(0.0));
    d->hello_pending = 1u; /* section 2: one delimiter after reset, then HELLO (seq 0) */
    (void)next_frame(d);
    for (i = d->tx_len; i > 0u; --i) d->tx_wire[i] = d->tx_wire[i - 1u];
    d->tx_wire[0] = 0u;
    d->tx_len++;
    hal_event(d, HFRR_EV_BOOT, 0u);
}
