/* The DSP firmware core: protocol v2 (docs/dsp-protocol.md), the state machine of section
 * 10, the interlocks the DSP owns (travel, bus voltage, heartbeat, over-temperature, heater
 * fault, temperature sensor), the bath heater loop and the 10 kHz control step.
 *
 *   hfrr_dsp_init(d, opts)   once at boot (sends 0x00 + HELLO with seq 0)
 *   hfrr_dsp_tick(d)         from the 10 kHz timer interrupt: encoder -> control law ->
 *                            coil, interlocks, one SAMPLES record
 *   hfrr_dsp_poll(d)         from the background loop, as often as possible: UART receive,
 *                            commands, STATUS cadence, UART transmit
 *
 * All storage is inside hfrr_dsp (fixed sizes, no allocation); one instance per board.
 */
#ifndef HFRR_DSP_H
#define HFRR_DSP_H

#include "../include/hfrr_protocol.h"
#include "centring.h"
#include "control.h"
#include "heater.h"
#include "hfrr_types.h"

#ifndef HFRR_PAGE_RING
#define HFRR_PAGE_RING 32u  /* SAMPLES pages buffered for the UART: 32 KiB, 155 ms at 10 kHz */
#endif
#define HFRR_REPLY_RING 16u /* ACK/NACK waiting */
#define HFRR_STATUS_RING 4u /* STATUS snapshots waiting */
#define HFRR_SLOW_RING 8u   /* SLOW snapshots waiting */
#define HFRR_CENTRING_RING 4u /* CENTRING messages waiting */
#define HFRR_ACCEPTED_CAPS                                                                   \
    (HFRR_CAP_OPEN_LOOP | HFRR_CAP_PI | HFRR_CAP_PR | HFRR_CAP_DAC | HFRR_CAP_FRICTION_SENSOR | \
     HFRR_CAP_NORMAL_FORCE_SENSOR | HFRR_CAP_DECIMATION | HFRR_CAP_TEMPERATURE_SENSOR |       \
     HFRR_CAP_HEATER | HFRR_CAP_AMBIENT_SENSOR | HFRR_CAP_CENTRING)
#define HFRR_SLOW_PERIOD_TICKS (HFRR_SAMPLE_RATE_HZ / HFRR_SLOW_RATE_HZ)

/* A CONFIGURE as received (float fields are the f32 values of the wire). */
typedef struct {
    uint32_t controller, flags, decimation, heartbeat_timeout_ms;
    float kp, ki, kpb, kib, frequency_hz, amplitude_m, voltage_amplitude_v, ramp_s;
    float travel_limit_m, voltage_limit_v;
    float heater_setpoint_c, temperature_limit_c, heater_kp_per_k, heater_ti_s;
} hfrr_config;

typedef struct {
    uint32_t acked_seq, acked_type, error, detail; /* error 0 = ACK */
} hfrr_reply;

/* A ring of encoded payloads of one small message type (STATUS, SLOW, CENTRING): a push
 * overwrites the oldest when the ring is full; the background sends from tail. */
#define HFRR_SMALL_RING_MAX 8u
#define HFRR_SMALL_PAYLOAD_MAX HFRR_SLOW_LEN /* the longest of the three: 32 octets */
typedef struct {
    uint32_t type, len, capacity; /* message type, payload octets, slots used (<= MAX) */
    uint32_t head, tail;
    hfrr_octet payload[HFRR_SMALL_RING_MAX][HFRR_SMALL_PAYLOAD_MAX];
} hfrr_small_ring;

/* The small rings in the order they are sent. */
enum { HFRR_RING_CENTRING, HFRR_RING_STATUS, HFRR_RING_SLOW, HFRR_SMALL_RINGS };

typedef struct {
    uint64_t first_sample_index;
    uint32_t count, decimation;
    hfrr_octet records[HFRR_MAX_SAMPLES_PER_PAGE * HFRR_SAMPLE_RECORD_LEN];
} hfrr_page;

/* Events for the port's log (hal_event); the host port prints them like hfrr dsp-emulator. */
typedef enum {
    HFRR_EV_BOOT,
    HFRR_EV_CONFIGURE,
    HFRR_EV_NACK_CONFIGURE, /* value = payload offset */
    HFRR_EV_START,
    HFRR_EV_START_MOTION,
    HFRR_EV_STOP,           /* value = state it stopped from */
    HFRR_EV_TRIP,           /* value = trip bit */
    HFRR_EV_HEARTBEAT_LOST, /* value = silent ticks */
    HFRR_EV_OUTPUT_OFF,     /* a ramp-down reached 0 */
    HFRR_EV_CENTRING,       /* the centring move started (value 0) or ended (value 1) */
} hfrr_event;

typedef struct {
    const char *firmware_id;       /* HELLO firmware id (<= 32 printable ASCII) */
    uint32_t heartbeat_timeout_ms; /* 0: the one in CONFIGURE */
    int ignore_heartbeats;         /* test hook: HEARTBEAT does not feed the watchdog */
    int no_amplitude_band;         /* test hook (controller traces): no amplitude-band trip */
} hfrr_dsp_options;

typedef struct hfrr_dsp {
    hfrr_dsp_options opt;
    /* configuration and run state (shared: background writes under hal_critical) */
    int configured;
    hfrr_config cfg;
    uint32_t state, trip_mask;
    int driving;
    hfrr_ctrl_params cp;
    hfrr_ctrl_state cs;
    hfrr_sdft es;
    uint64_t k;               /* ticks since START */
    uint64_t motion_k;        /* k of the motion start (HFRR_MOTION_NOT_STARTED before) */
    int centring;             /* the centring move before the drive runs (flag CENTRE) */
    uint64_t centre_k;        /* k of the move's first tick */
    hfrr_centring cen;
    uint64_t bath_k;          /* heater-step ticks since START (= k of the same tick) */
    hfrr_heater heater;       /* bath heater loop (10 Hz) */
    hfrr_temp_checks tchk;
    hfrr_real last_fluid_c, last_ambient_c, last_rh_pct;
    uint32_t tick;            /* ticks since boot (wraps) */
    volatile uint32_t last_host_tick;
    int ramping_down;         /* soft stop or heartbeat-loss ramp in progress */
    uint64_t ramp_k0;         /* k at the start of the ramp-down */
    hfrr_real ramp_r0;        /* effective ramp factor when it started */
    hfrr_real ramp_cap;       /* cap passed to the control law */
    hfrr_real vbus;           /* output clamp: min(voltage_limit_v, bus) */
    uint32_t timeout_ticks;   /* heartbeat watchdog */
    uint32_t per_page;
    uint64_t band_since;      /* k + 1 of the first out-of-band tick, 0 = in band */
    uint64_t band_start_k;
    uint32_t coil_over_ticks;
    hfrr_real last_u;         /* applied coil voltage, V */
    hfrr_real last_u_cmd;     /* control law output before the clamp, V */
    hfrr_real last_amp;       /* amplitude estimate, m */
    /* streaming: the tick fills pages[page_head]; background sends from page_tail */
    hfrr_page pages[HFRR_PAGE_RING];
    volatile uint32_t page_head, page_tail;
    uint32_t page_fill;
    uint64_t samples_sent;
    uint32_t samples_dropped;
    /* outgoing small frames (written under hal_critical) */
    hfrr_reply replies[HFRR_REPLY_RING];
    uint32_t reply_head, reply_tail;
    hfrr_small_ring small[HFRR_SMALL_RINGS];
    uint32_t hello_pending;
    uint32_t last_status_tick;
    uint32_t seq;
    hfrr_octet tx_raw[HFRR_MAX_RAW_FRAME_LEN];
    hfrr_octet tx_wire[HFRR_MAX_WIRE_FRAME_LEN];
    size_t tx_len, tx_pos;
    /* receiving */
    hfrr_octet rx_buf[HFRR_MAX_ENCODED_FRAME_LEN];
    hfrr_octet rx_raw[HFRR_MAX_ENCODED_FRAME_LEN];
    size_t rx_len;
    int rx_overflow;
    /* counters */
    uint32_t rx_errors;       /* saturating, as in STATUS */
    uint64_t rx_frames_ok, rx_bad[9]; /* by error code (index 0 unused) */
    uint64_t frames_sent, bytes_sent, nacks_sent;
} hfrr_dsp;

void hfrr_dsp_init(hfrr_dsp *d, const hfrr_dsp_options *opt);
void hfrr_dsp_tick(hfrr_dsp *d);
void hfrr_dsp_poll(hfrr_dsp *d);
/* Feed received octets directly (what hfrr_dsp_poll does with hal_uart_read's output). */
void hfrr_dsp_receive(hfrr_dsp *d, const hfrr_octet *data, size_t n);
/* Switch the coil off at once (shutdown path of the port). */
void hfrr_dsp_coil_off(hfrr_dsp *d);

/* Supplied by the port: log an event (may be a no-op). Called from both contexts. */
void hal_event(const hfrr_dsp *d, hfrr_event ev, uint32_t value);

/* The bath side, every tick: at 10 Hz while a test streams, the temperature checks, the
 * heater loop (hal_heater_write) and a SLOW message; the heater is off otherwise. */
void hfrr_heater_step(hfrr_dsp *d);

#endif
