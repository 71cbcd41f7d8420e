/* ivc_clock.h on Linux: CLOCK_MONOTONIC, or the x86 time-stamp counter fitted against it. */
#include "ivc_clock.h"

#include <errno.h>
#include <stdio.h>
#include <time.h>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define IVC_HAVE_TSC 1
#include <cpuid.h>

static uint64_t read_tsc(void)
{
    uint32_t lo, hi;
    __asm__ __volatile__("rdtsc" : "=a"(lo), "=d"(hi));
    return ((uint64_t)hi << 32) | lo;
}

/* CPUID 0x80000007 EDX bit 8: the counter runs at one rate in every power state and is kept in
 * step across cores, so it can stand for wall time */
static int tsc_invariant(void)
{
    unsigned a, b, c, d;
    if (!__get_cpuid(0x80000007u, &a, &b, &c, &d)) {
        return 0;
    }
    return (int)((d >> 8) & 1u);
}
#else
#define IVC_HAVE_TSC 0
static uint64_t read_tsc(void) { return 0u; }
static int tsc_invariant(void) { return 0; }
#endif

static struct {
    int tsc;
    uint64_t c0, ns0;       /* first anchor: the rate's baseline */
    uint64_t ca, nsa;       /* current anchor */
    uint64_t anchor_ticks;  /* counter ticks between anchors */
    double ns_per_tick;
    uint64_t last_ns;
    uint32_t sys_cost_ns;
} g;

static uint64_t system_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

/* One system reading bracketed by two counter reads, the narrowest of `tries`: the reading was
 * taken somewhere inside its bracket, so the bracket's middle is its counter value to within
 * half the bracket. */
static void anchor_pair(uint64_t *c, uint64_t *ns, int tries)
{
    uint64_t best = UINT64_MAX;
    int i;
    for (i = 0; i < tries; ++i) {
        uint64_t a = read_tsc();
        uint64_t t = system_ns();
        uint64_t b = read_tsc();
        if (b >= a && b - a < best) {
            best = b - a;
            *c = a + (b - a) / 2u;
            *ns = t;
        }
    }
}

static void sleep_ns(uint64_t ns)
{
    struct timespec req, rem;
    req.tv_sec = (time_t)(ns / 1000000000u);
    req.tv_nsec = (long)(ns % 1000000000u);
    while (nanosleep(&req, &rem) != 0 && errno == EINTR) {
        req = rem;
    }
}

static void set_rate(void)
{
    g.ns_per_tick = (double)(g.nsa - g.ns0) / (double)(g.ca - g.c0);
    g.anchor_ticks = (uint64_t)((double)IVC_CLOCK_ANCHOR_NS / g.ns_per_tick);
}

int ivc_clock_init(ivc_clock_mode_t mode, char *err, size_t errlen)
{
    uint64_t best = UINT64_MAX;
    int b, i;

    g.tsc = 0;
    g.last_ns = 0u;
    /* the least of five batches: a preemption inside one (a loaded host) is not the clock's cost */
    for (b = 0; b < 5; ++b) {
        uint64_t t0 = system_ns(), t1;
        for (i = 0; i < 4; ++i) {
            (void)system_ns();
        }
        t1 = system_ns();
        if (t1 - t0 < best) {
            best = t1 - t0;
        }
    }
    g.sys_cost_ns = (uint32_t)(best / 5u);
    if (mode == IVC_CLOCK_SYSTEM || (mode == IVC_CLOCK_AUTO && g.sys_cost_ns < IVC_CLOCK_SLOW_NS)) {
        return 0;
    }
    if (!IVC_HAVE_TSC || !tsc_invariant()) {
        if (mode == IVC_CLOCK_AUTO) {
            return 0;
        }
        snprintf(err, errlen, "--clock tsc: this CPU has no invariant time-stamp counter%s",
                 IVC_HAVE_TSC ? "" : " (x86-64 only)");
        return -1;
    }
    anchor_pair(&g.c0, &g.ns0, 5);
    sleep_ns(IVC_CLOCK_CALIB_NS);
    anchor_pair(&g.ca, &g.nsa, 5);
    if (g.ca <= g.c0 || g.nsa <= g.ns0) {
        if (mode == IVC_CLOCK_AUTO) {
            return 0;
        }
        snprintf(err, errlen, "--clock tsc: the time-stamp counter did not advance with CLOCK_MONOTONIC");
        return -1;
    }
    set_rate();
    g.tsc = 1;
    return 0;
}

uint64_t ivc_clock_now_ns(void)
{
    uint64_t ns;
    if (!g.tsc) {
        ns = system_ns();
    } else {
        uint64_t c = read_tsc();
        if (c < g.ca || c - g.ca >= g.anchor_ticks) {
            /* a fresh anchor; the rate refitted over the whole run, so its error shrinks */
            anchor_pair(&g.ca, &g.nsa, 2);
            set_rate();
            ns = g.nsa;
        } else {
            ns = g.nsa + (uint64_t)((double)(c - g.ca) * g.ns_per_tick);
        }
    }
    if (ns < g.last_ns) {
        ns = g.last_ns; /* a new anchor a little behind the extrapolation: hold, never step back */
    }
    g.last_ns = ns;
    return ns;
}

uint64_t ivc_clock_now_us(void)
{
    return ivc_clock_now_ns() / 1000u;
}

const char *ivc_clock_source(void)
{
    return g.tsc ? "tsc" : "system";
}

uint32_t ivc_clock_system_cost_ns(void)
{
    return g.sys_cost_ns;
}
