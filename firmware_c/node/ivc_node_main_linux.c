/* Controller node executable for Linux/SocketCAN.
 *
 * usage: ivc_node [--iface NAME] [--fd|--classic] [--period-us N] [--watchdog-ticks N (1..200)]
 *                 [--status-every N] [--max-delta N] [--timeout-s S] [--clock auto|system|tsc]
 * exit codes: 0 clean shutdown (SIGINT/SIGTERM or --timeout-s elapsed), 2 usage error,
 *             3 CAN interface error, 4 I/O error while running. */
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "ivc_can_hal.h"
#include "ivc_clock.h"
#include "ivc_node.h"

#define EXIT_USAGE 2
#define EXIT_IFACE 3
#define EXIT_IO 4
/* frames taken by one receive before the watchdog is judged again (a few groups of the largest layout) */
#define IVC_NODE_DRAIN_MAX 64u

static volatile sig_atomic_t g_stop = 0;

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

static int send_cb(void *ctx, uint32_t id, const uint8_t *data, uint8_t len)
{
    ivc_can_frame_t f;
    f.id = id;
    f.len = len;
    memcpy(f.data, data, len);
    return ivc_can_send((ivc_can_hal_t *)ctx, &f);
}

static int parse_u32(const char *s, unsigned long max, uint32_t *out)
{
    char *end = NULL;
    unsigned long v;
    errno = 0;
    v = strtoul(s, &end, 10);
    if (errno != 0 || end == s || *end != '\0' || v > max) {
        return -1;
    }
    *out = (uint32_t)v;
    return 0;
}

static void usage(const char *argv0)
{
    fprintf(stderr, "usage: %s [--iface NAME] [--fd|--classic] [--period-us N] [--watchdog-ticks N]\n"
                    "          [--status-every N] [--max-delta N] [--timeout-s S] [--clock auto|system|tsc]\n",
            argv0);
}

int main(int argc, char **argv)
{
    const char *iface = "vcan0";
    int fd_mode = IVC_BUS_FD;
    ivc_clock_mode_t clock_mode = IVC_CLOCK_AUTO;
    uint32_t timeout_s = 0, max_delta = 2;
    ivc_node_config_t cfg;
    ivc_can_hal_t hal;
    ivc_node_t node;
    struct sigaction sa;
    char err[256];
    static ivc_can_frame_t frames[IVC_NODE_DRAIN_MAX];
    uint64_t t_end = 0, t;
    int i, rc = 0;

    cfg.period_us = 1000u;
    cfg.watchdog_ticks = IVC_NODE_WATCHDOG_DEFAULT_TICKS;
    cfg.status_every = 10u;
    for (i = 1; i < argc; ++i) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        int bad = 0;
        if (strcmp(a, "--fd") == 0) {
            fd_mode = 1;
            continue;
        } else if (strcmp(a, "--classic") == 0) {
            fd_mode = 0;
            continue;
        } else if (strcmp(a, "--help") == 0) {
            usage(argv[0]);
            return 0;
        }
        if (v == NULL) {
            fprintf(stderr, "ivc_node: %s needs a value\n", a);
            usage(argv[0]);
            return EXIT_USAGE;
        }
        if (strcmp(a, "--iface") == 0) {
            iface = v;
        } else if (strcmp(a, "--period-us") == 0) {
            bad = parse_u32(v, 10000000ul, &cfg.period_us) || cfg.period_us == 0u;
        } else if (strcmp(a, "--watchdog-ticks") == 0) {
            if (parse_u32(v, IVC_NODE_WATCHDOG_MAX_TICKS, &cfg.watchdog_ticks) != 0 || cfg.watchdog_ticks == 0u) {
                fprintf(stderr, "ivc_node: bad value '%s' for --watchdog-ticks: must be a whole number of control "
                                "periods in 1..%u (the watchdog cannot be disabled)\n", v,
                        (unsigned)IVC_NODE_WATCHDOG_MAX_TICKS);
                return EXIT_USAGE;
            }
        } else if (strcmp(a, "--status-every") == 0) {
            bad = parse_u32(v, 1000000ul, &cfg.status_every) || cfg.status_every == 0u;
        } else if (strcmp(a, "--max-delta") == 0) {
            bad = parse_u32(v, IVC_E2E_MAX_DELTA_LIMIT, &max_delta) || max_delta == 0u;
        } else if (strcmp(a, "--timeout-s") == 0) {
            bad = parse_u32(v, 86400ul, &timeout_s);
        } else if (strcmp(a, "--clock") == 0) {
            if (strcmp(v, "auto") == 0) {
                clock_mode = IVC_CLOCK_AUTO;
            } else if (strcmp(v, "system") == 0) {
                clock_mode = IVC_CLOCK_SYSTEM;
            } else if (strcmp(v, "tsc") == 0) {
                clock_mode = IVC_CLOCK_TSC;
            } else {
                fprintf(stderr, "ivc_node: bad value '%s' for --clock: must be auto, system or tsc\n", v);
                return EXIT_USAGE;
            }
        } else {
            fprintf(stderr, "ivc_node: unknown option %s\n", a);
            usage(argv[0]);
            return EXIT_USAGE;
        }
        if (bad) {
            fprintf(stderr, "ivc_node: bad value '%s' for %s\n", v, a);
            return EXIT_USAGE;
        }
        ++i;
    }
    if (fd_mode != IVC_BUS_FD) {
        fprintf(stderr, "ivc_node: built for %s frames (layout 0x%08X) but %s requested; rebuild with the "
                        "matching protocol\n", IVC_BUS_FD ? "CAN FD" : "classic CAN", (unsigned)IVC_BUS_LAYOUT_HASH,
                fd_mode ? "--fd" : "--classic");
        return EXIT_USAGE;
    }
    cfg.max_delta = (uint8_t)max_delta;

    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = 0; /* no SA_RESTART: a signal interrupts select so the loop sees g_stop at once */
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    if (ivc_clock_init(clock_mode, err, sizeof err) != 0) {
        fprintf(stderr, "ivc_node: %s\n", err);
        return EXIT_USAGE;
    }
    if (ivc_can_open(&hal, iface, fd_mode, err, sizeof err) != 0) {
        fprintf(stderr, "ivc_node: %s\n", err);
        return EXIT_IFACE;
    }
    if (ivc_node_init(&node, &cfg, send_cb, &hal) != 0) {
        fprintf(stderr, "ivc_node: node configuration out of range (period %u us, watchdog %u ticks, max delta %u)\n",
                (unsigned)cfg.period_us, (unsigned)cfg.watchdog_ticks, (unsigned)cfg.max_delta);
        ivc_can_close(&hal);
        return EXIT_USAGE;
    }
    fprintf(stderr, "ivc_node: running on %s (%s, layout 0x%08X), period %u us, watchdog %u ticks, clock %s "
                    "(clock_gettime %u ns)\n", iface, fd_mode ? "CAN FD" : "classic CAN", (unsigned)IVC_BUS_LAYOUT_HASH,
            (unsigned)cfg.period_us, (unsigned)cfg.watchdog_ticks, ivc_clock_source(),
            (unsigned)ivc_clock_system_cost_ns());
    if (timeout_s > 0u) {
        t_end = ivc_clock_now_us() + (uint64_t)timeout_s * 1000000u;
    }
    /* One clock read per wake-up: the time after a receive returns stamps its frames and then
     * sets the next wait.  That wait is thus long by this pass's own work (the control step and
     * the command's send, tens of microseconds against a watchdog span of whole ticks), and the
     * watchdog is judged on a fresh reading when the wait ends.  Inside User-Mode Linux each
     * clock_gettime traps to the host, as the receive does: there --clock auto reads the TSC. */
    t = ivc_clock_now_us();
    while (!g_stop) {
        int r;
        if (t_end != 0u && t >= t_end) {
            break;
        }
        r = ivc_can_recv(&hal, frames, IVC_NODE_DRAIN_MAX, ivc_node_next_timeout_us(&node, t));
        t = ivc_clock_now_us();
        if (r < 0) {
            fprintf(stderr, "ivc_node: receive on %s failed: %s\n", iface, strerror(errno));
            rc = EXIT_IO;
            break;
        }
        /* Judge silence only on an empty queue: after this process was descheduled, frames
         * that arrived meanwhile are not silence (one frame, then the watchdog check, tripped
         * it with the rest of a group queued).  The receive takes what is queued, bounded so a
         * flood cannot starve the check. */
        for (i = 0; i < r; ++i) {
            (void)ivc_node_on_frame(&node, frames[i].id, frames[i].data, frames[i].len, t);
        }
        ivc_node_on_time(&node, t);
    }
    ivc_can_close(&hal);
    fprintf(stderr, "ivc_node: stopped (%s), state %u\n", g_stop ? "signal" : (rc ? "error" : "timeout"),
            (unsigned)node.ctrl.state);
    return rc;
}
