/* Monotonic microseconds for the node main (the Linux stand-in for an MCU's free-running timer).
 *
 * IVC_CLOCK_SYSTEM reads clock_gettime(CLOCK_MONOTONIC) on every call.  Inside User-Mode Linux
 * that is a system call trapped to the host (no vDSO): tens of microseconds, one of the few
 * system calls of each HIL tick.  IVC_CLOCK_TSC reads the x86 time-stamp counter instead (an
 * instruction, like reading a timer register on the MCU) and converts it with a rate fitted
 * against CLOCK_MONOTONIC: at start-up over IVC_CLOCK_CALIB_NS, then re-anchored every
 * IVC_CLOCK_ANCHOR_NS on a fresh reading with the rate refitted over the whole run, so the
 * error stays within the bracket of one anchor reading.  Readings never go backwards.
 * IVC_CLOCK_AUTO takes the TSC only where it is invariant (CPUID) and clock_gettime is slow
 * (a trap), else the system clock. */
#ifndef IVC_CLOCK_H
#define IVC_CLOCK_H

#include <stddef.h>
#include <stdint.h>

typedef enum { IVC_CLOCK_AUTO = 0, IVC_CLOCK_SYSTEM = 1, IVC_CLOCK_TSC = 2 } ivc_clock_mode_t;

#define IVC_CLOCK_CALIB_NS 100000000ull    /* start-up fit: 100 ms */
#define IVC_CLOCK_ANCHOR_NS 50000000ull    /* a fresh system reading at least every 50 ms */
#define IVC_CLOCK_SLOW_NS 1000u            /* AUTO: a clock_gettime slower than 1 us traps */

/* 0 = ready; -1 = the mode cannot run here (message in err). */
int ivc_clock_init(ivc_clock_mode_t mode, char *err, size_t errlen);
uint64_t ivc_clock_now_us(void);
/* the same reading in nanoseconds (ivc_clock_now_us is this divided by 1000) */
uint64_t ivc_clock_now_ns(void);
/* "system" or "tsc": what ivc_clock_now_us reads */
const char *ivc_clock_source(void);
/* nanoseconds one clock_gettime took at start-up (AUTO's measurement) */
uint32_t ivc_clock_system_cost_ns(void);

#endif
