#define _GNU_SOURCE
#include "host_hal.h"

#include <errno.h>
#include <math.h>
#include <time.h>
#include <unistd.h>

#include "../src/hal.h"

host_hal g_host;

static const char *const CONTROLLERS[4] = {"open-loop", "pi", "pr", "dac"};
static const char *const STATES[4] = {"idle", "running", "stopping", "tripped"};

void host_hal_init(double normal_force_n)
{
    hfrr_plant_default(&g_host.plant, normal_force_n);
    g_host.normal_force_n = normal_force_n;
    g_host.bus_v = HFRR_BUS_VOLTAGE_V;
    g_host.baud = 3e6;
    g_host.boot_us = hal_clock_us();
    g_host.budget_us = g_host.boot_us;
    hfrr_bath_default(&g_host.bath, 22.0);
    g_host.reading_c = hfrr_bath_reading(&g_host.bath);
}

void host_bath_tick(void)
{
    if (++g_host.bath_ticks % (HFRR_SAMPLE_RATE_HZ / HFRR_SLOW_RATE_HZ) != 0u) return;
    hfrr_bath_advance(&g_host.bath, 1.0 / HFRR_SLOW_RATE_HZ,
                      g_host.heater_stuck_on ? 1.0 : g_host.heater_duty);
    g_host.reading_c = hfrr_bath_reading(&g_host.bath);
}

uint64_t hal_clock_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

int32_t hal_encoder_counts(void)
{
    double c;
    if (g_host.trace) return g_host.trace_count;
    c = floor(g_host.xs.x / HFRR_POSITION_COUNT_M + 0.5); /* kernel.quantise */
    if (!(c > -2147483648.0)) return INT32_MIN;
    if (!(c < 2147483647.0)) return INT32_MAX;
    return (int32_t)c;
}

hfrr_real hal_adc_read(hfrr_adc_channel ch)
{
    switch (ch) {
    case HFRR_ADC_FRICTION_N:
        return (hfrr_real)hfrr_plant_contact_friction(&g_host.plant, &g_host.xs);
    case HFRR_ADC_NORMAL_FORCE_N: return (hfrr_real)g_host.normal_force_n;
    case HFRR_ADC_BUS_V: return (hfrr_real)g_host.bus_v;
    case HFRR_ADC_COIL_V: return (hfrr_real)g_host.u;
    case HFRR_ADC_FLUID_TEMPERATURE_C: return (hfrr_real)g_host.reading_c;
    case HFRR_ADC_AMBIENT_TEMPERATURE_C: return (hfrr_real)g_host.bath.ambient_c;
    case HFRR_ADC_COIL_TEMPERATURE_C: return HFRR_R(25.0);
    case HFRR_ADC_HUMIDITY_PCT: return (hfrr_real)g_host.bath.rh_pct;
    default: return (hfrr_real)NAN;
    }
}

void hal_coil_write(hfrr_real volts, hfrr_real bus_v, int enable)
{
    (void)bus_v;
    g_host.u = enable ? volts : 0.0;
}

void hal_heater_write(hfrr_real duty) { g_host.heater_duty = (double)duty; }

size_t hal_uart_read(hfrr_octet *buf, size_t cap)
{
    unsigned char tmp[256];
    ssize_t n;
    size_t i;
    if (g_host.uart != HOST_UART_FD || g_host.rx_fd < 0) return 0;
    if (cap > sizeof tmp) cap = sizeof tmp;
    n = read(g_host.rx_fd, tmp, cap);
    if (n <= 0) return 0;
    for (i = 0; i < (size_t)n; ++i) buf[i] = tmp[i];
    return (size_t)n;
}

size_t hal_uart_write(const hfrr_octet *buf, size_t n)
{
    unsigned char tmp[HFRR_MAX_WIRE_FRAME_LEN];
    uint64_t now;
    double cap;
    ssize_t w;
    size_t i;
    if (g_host.uart == HOST_UART_NONE) return n;
    now = hal_clock_us();
    cap = 2.0 * HFRR_MAX_WIRE_FRAME_LEN;
    if (0.02 * g_host.baud / 10.0 > cap) cap = 0.02 * g_host.baud / 10.0;
    g_host.budget += (double)(now - g_host.budget_us) * 1e-6 * g_host.baud / 10.0;
    if (g_host.budget > cap) g_host.budget = cap;
    g_host.budget_us = now;
    if (g_host.budget < (double)n) n = (size_t)g_host.budget;
    if (n > sizeof tmp) n = sizeof tmp;
    if (n == 0) return 0;
    for (i = 0; i < n; ++i) tmp[i] = (unsigned char)buf[i];
    w = write(g_host.tx_fd, tmp, n);
    if (w < 0) return 0; /* EAGAIN: the pty is full (no host reading) */
    g_host.budget -= (double)w;
    return (size_t)w;
}

void hal_critical_enter(void) {}
void hal_critical_exit(void) {}

void hal_event(const hfrr_dsp *d, hfrr_event ev, uint32_t value)
{
    FILE *f = g_host.events;
    double t = (double)(hal_clock_us() - g_host.boot_us) * 1e-6;
    const char *drv = d->driving ? "True" : "False";
    if (!f) return;
    switch (ev) {
    case HFRR_EV_BOOT:
        fprintf(f, "BOOT t=%.4f firmware='%s' protocol=%u rate_hz=%u\n", t, d->opt.firmware_id,
                HFRR_PROTOCOL_VERSION, HFRR_SAMPLE_RATE_HZ);
        break;
    case HFRR_EV_CONFIGURE:
        fprintf(f,
                "CONFIGURE t=%.4f controller=%s f_hz=%g a_um=%g ramp_s=%g travel_um=%g "
                "heartbeat_ms=%u decimation=%u\n",
                t, CONTROLLERS[d->cfg.controller & 3u], (double)d->cfg.frequency_hz,
                (double)d->cfg.amplitude_m * 1e6, (double)d->cfg.ramp_s,
                (double)d->cfg.travel_limit_m * 1e6, d->cfg.heartbeat_timeout_ms,
                d->cfg.decimation);
        break;
    case HFRR_EV_NACK_CONFIGURE:
        fprintf(f, "NACK CONFIGURE bad_value offset=%u t=%.4f\n", value, t);
        break;
    case HFRR_EV_START:
        g_host.start_tick = d->tick;
        fprintf(f, "START t=%.4f k=%u heater=%s\n", t, d->tick, d->heater.enabled ? "on" : "off");
        break;
    case HFRR_EV_START_MOTION:
        fprintf(f, "START_MOTION t=%.4f run_t=%.4f\n", t, (double)d->k / HFRR_SAMPLE_RATE_HZ);
        break;
    case HFRR_EV_STOP:
        fprintf(f, "STOP t=%.4f from=%s driving=%s\n", t, STATES[value & 3u], drv);
        break;
    case HFRR_EV_TRIP: {
        const char *why = value == HFRR_TRIP_TRAVEL           ? "travel"
                          : value == HFRR_TRIP_OVERVOLTAGE    ? "overvoltage"
                          : value == HFRR_TRIP_HEARTBEAT_LOST ? "heartbeat_lost"
                          : value == HFRR_TRIP_AMPLITUDE_BAND ? "amplitude_band"
                          : value == HFRR_TRIP_OVER_TEMPERATURE ? "over_temperature"
                          : value == HFRR_TRIP_HEATER_FAULT ? "heater_fault"
                          : value == HFRR_TRIP_TEMPERATURE_SENSOR ? "temperature_sensor"
                                                              : "internal";
        fprintf(f, "TRIP %s t=%.4f driving=%s heater=%s fluid_c=%.3f\n", why, t, drv,
                d->heater.enabled ? "on" : "off", (double)d->last_fluid_c);
        break;
    }
    case HFRR_EV_HEARTBEAT_LOST:
        fprintf(f,
                "HEARTBEAT_LOST t=%.4f run_t=%.4f silent_ms=%.1f timeout_ms=%u driving=%s "
                "ramp_s=%g\n",
                t, (double)d->k / HFRR_SAMPLE_RATE_HZ, value / 10.0, d->timeout_ticks / 10u, drv,
                d->driving ? (double)d->cfg.ramp_s : 0.0);
        break;
    case HFRR_EV_OUTPUT_OFF:
        fprintf(f, "OUTPUT_OFF t=%.4f run_t=%.4f driving=%s\n", t,
                (double)d->k / HFRR_SAMPLE_RATE_HZ, drv);
        break;
    case HFRR_EV_CENTRING:
        if (value == 0u) {
            fprintf(f, "CENTRING t=%.4f x0_um=%.1f\n", t, (double)d->cen.start_x * 1e6);
        } else {
            fprintf(f,
                    "CENTRED t=%.4f result=%s x0_um=%.1f x_um=%.1f holding_v=%.3f "
                    "duration_s=%.4f bursts=%u\n",
                    t, d->cen.centred ? "centred" : "timeout", (double)d->cen.start_x * 1e6,
                    (double)d->cen.last_x * 1e6, (double)d->cen.holding_v,
                    (double)d->cen.n / HFRR_SAMPLE_RATE_HZ, d->cen.bursts);
        }
        break;
    }
    fflush(f);
}
