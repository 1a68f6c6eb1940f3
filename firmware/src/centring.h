/* Centre before drive: the move of server/devices/sim/centring.py, one tick per call.
 *
 * A position PI (paper eq. (13), kp 1e4 V/m, ki 1e6 V/(m s)) to x = 0, with decisions every
 * HFRR_CENTRE_STEP ticks from the move's start: done when |x| <= 5 um has held for 10 ms and
 * the holding voltage ki * int(e) is at most HFRR_CENTRE_RELAXED_V; when the band holds with a
 * larger voltage, a relaxation burst (reference 100 um * (1 - tau / 0.2 s) sin(2 pi 50 Hz tau),
 * stepped every HFRR_CENTRE_STEP ticks) unloads the friction's bristles and the band is held
 * again; after 2 s the move ends anyway. Same operations in the same order as the Python move,
 * so the commanded voltages equal it to rounding (tests/test_firmware.py).
 */
#ifndef HFRR_CENTRING_H
#define HFRR_CENTRING_H

#include "control.h"
#include "hfrr_types.h"

#define HFRR_CENTRE_TOLERANCE_M 5e-6   /* band, m */
#define HFRR_CENTRE_HOLD_TICKS 100u    /* 10 ms in the band */
#define HFRR_CENTRE_TIMEOUT_TICKS 20000u /* 2 s */
#define HFRR_CENTRE_KP 1.0e4           /* V/m */
#define HFRR_CENTRE_KI 1.0e6           /* V/(m s) */
#define HFRR_CENTRE_STEP 20u           /* ticks between decisions (2 ms) */
#define HFRR_RELAX_HZ 50.0             /* burst frequency, below the 70 Hz pre-sliding resonance */
#define HFRR_RELAX_AMPLITUDE_M 100e-6  /* first amplitude of a burst, m */
#define HFRR_RELAX_TICKS 2000u         /* 10 cycles of 50 Hz */
/* The rig's plant (Table I: R ohm, sigma0 and k N/m, Ks N/A); a board port sets its own. */
#define HFRR_PLANT_R_OHM 5.4
#define HFRR_PLANT_SIGMA0_N_PER_M 1e5
#define HFRR_PLANT_K_N_PER_M 1960.0
#define HFRR_PLANT_KS_N_PER_A 24.0

typedef struct {
    hfrr_ctrl_params p;    /* the PI of the move */
    hfrr_ctrl_state s;
    uint32_t n;            /* ticks of the move so far */
    uint32_t inside;       /* consecutive ticks in the band */
    uint32_t burst_start;  /* n at the running burst's start */
    int bursting;
    int centred;
    uint32_t bursts;
    hfrr_real relaxed_v;   /* R (sigma0 + k) tolerance / Ks, V */
    hfrr_real holding_v;   /* ki * int(e) after the last tick, V */
    hfrr_real start_x, last_x; /* measured positions, m */
} hfrr_centring;

/* Start a move from the measured position x0_m with output limit vbus (V); the estimator
 * e is the drive's (reset here and again when the drive starts). Returns 1 if a move is
 * needed, 0 when x0_m is in the band already (the move is then done: centred). */
int hfrr_centring_begin(hfrr_centring *c, hfrr_sdft *e, hfrr_real vbus, hfrr_real x0_m);

/* One tick of the move at measured position x_m: the PI's output (before the clamp). */
hfrr_ctrl_out hfrr_centring_step(hfrr_centring *c, hfrr_sdft *e, hfrr_real x_m);

/* The move is over (centred, or the timeout): the drive starts on the next tick. */
int hfrr_centring_done(const hfrr_centring *c);

#endif
