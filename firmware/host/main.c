/* hfrr-dsp-host: the firmware core on the host, against the Table I plant.
 *
 *   hfrr-dsp-host --pty [options]     real time, 10 kHz, over a pseudo-terminal; the first
 *                                     stdout line is "PTY /dev/pts/N" (as hfrr dsp-emulator)
 *   hfrr-dsp-host --trace             stdin: CONFIGURE payload (64 octets), u32 n, n x i32
 *                                     encoder counts; stdout: n x (f64 u_cmd V, f64 amp m)
 *   hfrr-dsp-host --heater-trace      stdin: f64 setpoint degC, f64 kp 1/K, f64 ti s, u32
 *                                     antiwindup, u32 n, n x f64 readings degC; stdout:
 *                                     n x f64 heater duty (the loop at 10 Hz)
 *   hfrr-dsp-host --feed              stdin octets into the receiver (ticking; 100 ms more
 *                                     after the end of the input);
 *                                     stdout: the DSP's wire octets; stderr: counters, JSON
 *   hfrr-dsp-host --bench N           N ticks of DAC 50 Hz / 200 um: cost of one step
 *   hfrr-dsp-host --codec             stdin lines "enc HEX" / "dec HEX" / "crc HEX": the
 *                                     core's COBS and CRC-32, one result line each
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "../src/cobs.h"
#include "../src/crc32.h"
#include "../src/hal.h"
#include "../src/wire.h"
#include "host_hal.h"

#if defined(__x86_64__) || defined(__i386__)
#include <x86intrin.h>
#define HAVE_TSC 1
#endif

static hfrr_dsp g_dsp;
static volatile sig_atomic_t g_exit;

static void on_signal(int sig)
{
    (void)sig;
    g_exit = 1;
}

static void usage(void)
{
    fputs("usage: hfrr-dsp-host (--pty | --trace | --heater-trace | --feed | --codec | --bench N)\n"
          "       [--baud N] [--heartbeat-timeout-ms N] [--normal-force-n F] [--bus-voltage-v V]\n"
          "       [--firmware-id TEXT] [--ignore-heartbeats] [--heater-stuck-on]\n",
          stderr);
}

/* A host -> DSP frame (header, payload, CRC, COBS, delimiter) into out; returns its length. */
static size_t host_frame(uint32_t type, uint32_t seq, const hfrr_octet *payload, size_t n,
                         hfrr_octet *out)
{
    hfrr_octet raw[HFRR_MAX_RAW_FRAME_LEN];
    size_t i, len;
    hfrr_put_u8(raw, HFRR_PROTOCOL_VERSION);
    hfrr_put_u8(raw + 1, type);
    hfrr_put_u16(raw + 2, (uint32_t)n);
    hfrr_put_u32(raw + 4, seq);
    for (i = 0; i < n; ++i) raw[HFRR_HEADER_LEN + i] = payload[i];
    hfrr_put_u32(raw + HFRR_HEADER_LEN + n, hfrr_crc32(raw, HFRR_HEADER_LEN + n));
    len = hfrr_cobs_encode(raw, HFRR_HEADER_LEN + n + HFRR_CRC_LEN, out);
    out[len++] = 0;
    return len;
}

static void send_to_dsp(uint32_t type, uint32_t seq, const hfrr_octet *payload, size_t n)
{
    hfrr_octet wire[HFRR_MAX_WIRE_FRAME_LEN];
    size_t len = host_frame(type, seq, payload, n, wire);
    hfrr_dsp_receive(&g_dsp, wire, len);
}

/* Configure and start from a CONFIGURE payload; returns 0 if the DSP is running. */
static int configure_and_start(const hfrr_octet *cfg)
{
    send_to_dsp(HFRR_MSG_CONFIGURE, 1, cfg, HFRR_CONFIGURE_LEN);
    send_to_dsp(HFRR_MSG_START, 2, NULL, 0);
    send_to_dsp(HFRR_MSG_START_MOTION, 3, NULL, 0);
    return g_dsp.state == HFRR_STATE_RUNNING && g_dsp.driving ? 0 : -1;
}

static int run_trace(void)
{
    unsigned char head[HFRR_CONFIGURE_LEN + 4];
    hfrr_octet cfg[HFRR_CONFIGURE_LEN];
    uint32_t n, j;
    size_t i;
    if (fread(head, sizeof head, 1, stdin) != 1) return 2;
    for (i = 0; i < HFRR_CONFIGURE_LEN; ++i) cfg[i] = head[i];
    n = hfrr_get_u32((hfrr_octet *)head + HFRR_CONFIGURE_LEN);
    g_host.trace = 1;
    if (configure_and_start(cfg)) {
        fprintf(stderr, "trace: the DSP refused the configuration (rx_errors=%u)\n",
                g_dsp.rx_errors);
        return 3;
    }
    for (j = 0; j < n; ++j) {
        unsigned char c4[4];
        double out[2];
        if (fread(c4, 4, 1, stdin) != 1) return 2;
        g_host.trace_count = (int32_t)hfrr_get_u32((hfrr_octet *)c4);
        hfrr_dsp_tick(&g_dsp);
        out[0] = (double)g_dsp.last_u_cmd;
        out[1] = (double)g_dsp.last_amp;
        if (!g_dsp.driving) out[0] = out[1] = NAN;
        if (fwrite(out, sizeof out, 1, stdout) != 1) return 2;
    }
    return 0;
}

static int run_heater_trace(void)
{
    unsigned char head[3 * 8 + 2 * 4];
    hfrr_heater h;
    uint32_t n, j;
    double v[3];
    if (fread(head, sizeof head, 1, stdin) != 1) return 2;
    memcpy(v, head, sizeof v);
    h.setpoint_c = (hfrr_real)v[0];
    h.kp_per_k = (hfrr_real)v[1];
    h.ti_s = (hfrr_real)v[2];
    h.antiwindup = hfrr_get_u32((hfrr_octet *)head + 24) ? 1 : 0;
    h.enabled = 1;
    hfrr_heater_reset(&h);
    n = hfrr_get_u32((hfrr_octet *)head + 28);
    for (j = 0; j < n; ++j) {
        double r, duty;
        if (fread(&r, sizeof r, 1, stdin) != 1) return 2;
        duty = (double)hfrr_heater_update(&h, HFRR_R(1.0) / HFRR_R(HFRR_SLOW_RATE_HZ), (hfrr_real)r);
        if (fwrite(&duty, sizeof duty, 1, stdout) != 1) return 2;
    }
    return 0;
}

static int run_feed(void)
{
    unsigned char buf[512];
    hfrr_octet oct[512];
    ssize_t n;
    size_t i;
    int k;
    g_host.uart = HOST_UART_FD;
    g_host.rx_fd = -1;
    g_host.tx_fd = 1;
    g_host.baud = 1e12; /* unpaced */
    while ((n = read(0, buf, sizeof buf)) > 0) {
        for (i = 0; i < (size_t)n; ++i) oct[i] = buf[i];
        hfrr_dsp_receive(&g_dsp, oct, (size_t)n);
        for (k = 0; k < 5; ++k) hfrr_dsp_tick(&g_dsp);
        hfrr_dsp_poll(&g_dsp);
    }
    for (k = 0; k < 1000; ++k) { /* 100 ms more of control ticks after the input ends */
        hfrr_dsp_tick(&g_dsp);
        if (k % 10 == 9) hfrr_dsp_poll(&g_dsp);
    }
    fprintf(stderr,
            "{\"frames_ok\": %llu, \"rx_errors\": %u, \"nacks_sent\": %llu, "
            "\"frames_sent\": %llu, \"bad_crc\": %llu, \"bad_version\": %llu, "
            "\"bad_length\": %llu, \"unknown_type\": %llu, \"bad_value\": %llu, "
            "\"busy\": %llu, \"not_configured\": %llu, \"bad_framing\": %llu, \"state\": %u}\n",
            (unsigned long long)g_dsp.rx_frames_ok, g_dsp.rx_errors,
            (unsigned long long)g_dsp.nacks_sent, (unsigned long long)g_dsp.frames_sent,
            (unsigned long long)g_dsp.rx_bad[1], (unsigned long long)g_dsp.rx_bad[2],
            (unsigned long long)g_dsp.rx_bad[3], (unsigned long long)g_dsp.rx_bad[4],
            (unsigned long long)g_dsp.rx_bad[5], (unsigned long long)g_dsp.rx_bad[6],
            (unsigned long long)g_dsp.rx_bad[7], (unsigned long long)g_dsp.rx_bad[8],
            g_dsp.state);
    return 0;
}

static int hex_in(const char *s, hfrr_octet *out, size_t cap, size_t *n)
{
    unsigned v;
    *n = 0;
    while (*s == ' ') ++s;
    while (s[0] && s[0] != '\n') {
        if (*n == cap || sscanf(s, "%2x", &v) != 1) return -1;
        out[(*n)++] = (hfrr_octet)v;
        s += 2;
    }
    return 0;
}

static void hex_out(const hfrr_octet *p, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) printf("%02x", (unsigned)p[i]);
    printf("\n");
}

static int run_codec(void)
{
    static char line[8192];
    static hfrr_octet in[4000], out[4100];
    size_t n, m;
    while (fgets(line, sizeof line, stdin)) {
        if (hex_in(line + 3, in, sizeof in, &n)) {
            printf("ERR\n");
        } else if (!strncmp(line, "enc", 3)) {
            hex_out(out, hfrr_cobs_encode(in, n, out));
        } else if (!strncmp(line, "dec", 3)) {
            m = hfrr_cobs_decode(in, n, out, sizeof out);
            if (m == 0) printf("ERR\n");
            else hex_out(out, m);
        } else if (!strncmp(line, "crc", 3)) {
            printf("%08x\n", hfrr_crc32(in, n));
        } else {
            printf("ERR\n");
        }
    }
    fflush(stdout);
    return 0;
}

/* CONFIGURE payload of DAC 50 Hz / 200 um with the default gains (server/controllers). */
/* the simulated rig's heater loop defaults (server/devices/sim/thermal.py HeaterLoop) */
#define HEATER_KP_PER_K 0.10f
#define HEATER_TI_S 120.0f

static void dac_config(hfrr_octet *p)
{
    memset(p, 0, HFRR_CONFIGURE_LEN);
    hfrr_put_u8(p + HFRR_CONFIGURE_CONTROLLER, HFRR_CTRL_DAC);
    hfrr_put_u8(p + HFRR_CONFIGURE_FLAGS, HFRR_CFG_ANTIWINDUP | HFRR_CFG_HEATER);
    hfrr_put_u16(p + HFRR_CONFIGURE_DECIMATION, 1);
    hfrr_put_f32(p + HFRR_CONFIGURE_HEATER_SETPOINT_C, 60.0f); /* heater loop on, at 10 Hz */
    hfrr_put_f32(p + HFRR_CONFIGURE_TEMPERATURE_LIMIT_C, 80.0f);
    hfrr_put_f32(p + HFRR_CONFIGURE_HEATER_KP_PER_K, HEATER_KP_PER_K);
    hfrr_put_f32(p + HFRR_CONFIGURE_HEATER_TI_S, HEATER_TI_S);
    hfrr_put_u32(p + HFRR_CONFIGURE_HEARTBEAT_TIMEOUT_MS, 60000);
    hfrr_put_f32(p + HFRR_CONFIGURE_KP, 5.0e3f);
    hfrr_put_f32(p + HFRR_CONFIGURE_KI, 7.0e5f);
    hfrr_put_f32(p + HFRR_CONFIGURE_KPB, 3.0e3f);
    hfrr_put_f32(p + HFRR_CONFIGURE_KIB, 3.0e4f);
    hfrr_put_f32(p + HFRR_CONFIGURE_FREQUENCY_HZ, 50.0f);
    hfrr_put_f32(p + HFRR_CONFIGURE_AMPLITUDE_M, 200e-6f);
    hfrr_put_f32(p + HFRR_CONFIGURE_RAMP_S, 0.3f);
    hfrr_put_f32(p + HFRR_CONFIGURE_TRAVEL_LIMIT_M, 1e-3f);
    hfrr_put_f32(p + HFRR_CONFIGURE_VOLTAGE_LIMIT_V, 42.0f);
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

#define BENCH_MAX 600000
static int32_t g_counts[BENCH_MAX];

static int run_bench(long n)
{
    hfrr_octet cfg[HFRR_CONFIGURE_LEN];
    hfrr_dsp_options opt = g_dsp.opt;
    double t0, t_loop, t_step, t_poll = 0.0, amp = 0.0;
    long j;
#ifdef HAVE_TSC
    unsigned long long c0, cycles;
#endif
    if (n < 1 || n > BENCH_MAX) {
        fprintf(stderr, "--bench N: 1 <= N <= %d\n", BENCH_MAX);
        return 2;
    }
    dac_config(cfg);
    g_host.events = NULL;
    if (configure_and_start(cfg)) return 3;
    t0 = now_s(); /* closed loop: firmware step + plant, recording the encoder */
    for (j = 0; j < n; ++j) {
        g_counts[j] = hal_encoder_counts();
        hfrr_dsp_tick(&g_dsp);
        hfrr_plant_advance(&g_host.plant, &g_host.xs, g_host.u, HFRR_PERIOD_S);
        if (j % 50 == 49) {
            double p0 = now_s();
            hfrr_dsp_poll(&g_dsp);
            t_poll += now_s() - p0;
        }
    }
    t_loop = now_s() - t0;
    amp = (double)g_dsp.last_amp;
    hfrr_dsp_init(&g_dsp, &opt); /* replay the same encoder sequence: the step alone */
    g_host.trace = 1;
    if (configure_and_start(cfg)) return 3;
    t0 = now_s();
#ifdef HAVE_TSC
    c0 = __rdtsc();
#endif
    for (j = 0; j < n; ++j) {
        g_host.trace_count = g_counts[j];
        hfrr_dsp_tick(&g_dsp);
    }
#ifdef HAVE_TSC
    cycles = __rdtsc() - c0;
#endif
    t_step = now_s() - t0;
    printf("closed loop (step + Table I plant): %.1f ns per tick; amplitude %.3f um after %.2f s\n",
           1e9 * t_loop / (double)n, amp * 1e6, (double)n / HFRR_SAMPLE_RATE_HZ);
    printf("UART service (CRC + COBS of a 50-record page): %.1f ns per tick\n",
           1e9 * t_poll / (double)n);
#ifdef HAVE_TSC
    printf("step: %.1f TSC cycles per tick\n", (double)cycles / (double)n);
#endif
    printf("step_ns=%.1f poll_ns_per_tick=%.1f loop_ns=%.1f ticks=%ld\n", 1e9 * t_step / (double)n,
           1e9 * t_poll / (double)n, 1e9 * t_loop / (double)n, n);
    return 0;
}

static int open_pty(int *master, int *slave, char *path, size_t cap)
{
    struct termios tio;
    const char *name;
    *master = posix_openpt(O_RDWR | O_NOCTTY);
    if (*master < 0 || grantpt(*master) || unlockpt(*master)) return -1;
    name = ptsname(*master);
    if (!name || strlen(name) >= cap) return -1;
    strcpy(path, name);
    *slave = open(path, O_RDWR | O_NOCTTY);
    if (*slave < 0) return -1;
    if (tcgetattr(*slave, &tio)) return -1;
    cfmakeraw(&tio);
    if (tcsetattr(*slave, TCSANOW, &tio)) return -1;
    return fcntl(*master, F_SETFL, fcntl(*master, F_GETFL) | O_NONBLOCK);
}

/* Real time: ticks due by the clock, in batches; the background loop between them. */
static int run_pty(void)
{
    int master, slave;
    char path[128];
    double t0, t_now;
    uint64_t done = 0, overruns = 0;
    struct pollfd pfd;
    if (open_pty(&master, &slave, path, sizeof path)) {
        fprintf(stderr, "hfrr-dsp-host: cannot open a pty: %s\n", strerror(errno));
        return 2;
    }
    printf("PTY %s\n", path);
    fflush(stdout);
    hal_event(&g_dsp, HFRR_EV_BOOT, 0u);
    g_host.uart = HOST_UART_FD;
    g_host.rx_fd = g_host.tx_fd = master;
    g_host.budget_us = hal_clock_us();
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    t0 = now_s();
    while (!g_exit) {
        double due_f;
        long due;
        t_now = now_s();
        due_f = (t_now - t0) * HFRR_SAMPLE_RATE_HZ - (double)done;
        if (due_f > 0.1 * HFRR_SAMPLE_RATE_HZ) { /* more than 100 ms behind: re-base */
            overruns++;
            t0 = t_now - (double)done / HFRR_SAMPLE_RATE_HZ;
            due_f = 10.0;
        }
        for (due = (long)due_f; due > 0; --due) {
            hfrr_dsp_tick(&g_dsp);
            hfrr_plant_advance(&g_host.plant, &g_host.xs, g_host.u, HFRR_PERIOD_S);
            host_bath_tick();
            if (++done % 10u == 0u) hfrr_dsp_poll(&g_dsp);
        }
        hfrr_dsp_poll(&g_dsp);
        pfd.fd = master;
        pfd.events = POLLIN;
        {
            double next = t0 + (double)(done + 10u) / HFRR_SAMPLE_RATE_HZ - now_s();
            struct timespec ts;
            if (next < 0.0) next = 0.0;
            ts.tv_sec = 0;
            ts.tv_nsec = (long)(next * 1e9);
            ppoll(&pfd, 1, &ts, NULL);
        }
    }
    hfrr_dsp_coil_off(&g_dsp);
    printf("EXIT t=%.4f frames_sent=%llu bytes_sent=%llu rx_errors=%u overruns=%llu "
           "driving=False\n",
           (double)(hal_clock_us() - g_host.boot_us) * 1e-6,
           (unsigned long long)g_dsp.frames_sent, (unsigned long long)g_dsp.bytes_sent,
           g_dsp.rx_errors, (unsigned long long)overruns);
    fflush(stdout);
    close(slave);
    close(master);
    return 0;
}

int main(int argc, char **argv)
{
    hfrr_dsp_options opt;
    enum { NONE, PTY, TRACE, HEATER_TRACE, FEED, BENCH, CODEC } mode = NONE;
    long bench_n = 0;
    double normal_force = 6.0, bus_v = HFRR_BUS_VOLTAGE_V, baud = 3e6;
    int i;
    memset(&opt, 0, sizeof opt);
    opt.firmware_id = "hfrr-dsp-host 1.0.0";
    for (i = 1; i < argc; ++i) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--pty")) mode = PTY;
        else if (!strcmp(a, "--trace")) mode = TRACE;
        else if (!strcmp(a, "--heater-trace")) mode = HEATER_TRACE;
        else if (!strcmp(a, "--heater-stuck-on")) g_host.heater_stuck_on = 1;
        else if (!strcmp(a, "--feed")) mode = FEED;
        else if (!strcmp(a, "--codec")) mode = CODEC;
        else if (!strcmp(a, "--ignore-heartbeats")) opt.ignore_heartbeats = 1;
        else if (v && !strcmp(a, "--bench")) mode = BENCH, bench_n = atol(v), ++i;
        else if (v && !strcmp(a, "--baud")) baud = atof(v), ++i;
        else if (v && !strcmp(a, "--heartbeat-timeout-ms")) opt.heartbeat_timeout_ms = (uint32_t)atol(v), ++i;
        else if (v && !strcmp(a, "--normal-force-n")) normal_force = atof(v), ++i;
        else if (v && !strcmp(a, "--bus-voltage-v")) bus_v = atof(v), ++i;
        else if (v && !strcmp(a, "--firmware-id")) opt.firmware_id = v, ++i;
        else {
            fprintf(stderr, "hfrr-dsp-host: unknown or incomplete option '%s'\n", a);
            usage();
            return 2;
        }
    }
    if (mode == NONE || !(baud >= 1200.0) || !(normal_force >= 0.0) ||
        opt.heartbeat_timeout_ms > HFRR_MAX_HEARTBEAT_TIMEOUT_MS ||
        strlen(opt.firmware_id) > HFRR_FIRMWARE_ID_LEN) {
        usage();
        return 2;
    }
    host_hal_init(normal_force);
    g_host.bus_v = bus_v;
    g_host.baud = baud;
    if (mode == TRACE) {
        opt.heartbeat_timeout_ms = 3600000u; /* no host frames during a trace */
        opt.no_amplitude_band = 1;
    }
    g_host.events = mode == PTY ? stdout : NULL;
    if (mode == PTY) {
        /* the port line comes first, then BOOT: init after opening the pty */
        int rc;
        g_host.events = NULL;
        hfrr_dsp_init(&g_dsp, &opt);
        g_host.events = stdout;
        rc = run_pty();
        return rc;
    }
    hfrr_dsp_init(&g_dsp, &opt);
    if (mode == TRACE) return run_trace();
    if (mode == HEATER_TRACE) return run_heater_trace();
    if (mode == FEED) return run_feed();
    if (mode == CODEC) return run_codec();
    return run_bench(bench_n);
}
