/* Controller node logic, independent of the HAL and of main(): feed it received frames and the
 * time, it validates (E2E, DLC, id), runs the controller once per complete sensor group and
 * emits command/status frames through a send callback.
 *
 * Watchdog: once a first valid sensor group has been seen, no valid sensor group for
 * watchdog_ticks * period_us -> ivc_ctrl_fault(WATCHDOG) and the controller's (safe) command is
 * sent immediately.  The watchdog cannot be disabled: ivc_node_init refuses watchdog_ticks
 * outside 1..IVC_NODE_WATCHDOG_MAX_TICKS (and then runs with the default, so a caller that
 * ignores the error still has one).  Rejected frames never reach the controller.  The only way
 * out of FAULT is an explicit ENABLE control command.  ENABLE does not reset the E2E receivers:
 * a command after ENABLE still needs a fresh, in-sequence counter (a replayed frame is REPEATED
 * or WRONG_SEQUENCE); receivers resynchronise by themselves after a burst of loss (ivc_e2e.h).
 *
 * Groups: a group is complete when its last part is accepted (E2E OK/OK_SOME_LOST) and every
 * part of it was accepted since the previous last part with the same group sequence number
 * (every part carries it); any other combination (a part lost, a stale part of an earlier tick)
 * is counted as `incomplete` and dropped.
 *
 * Tolerance for lost sensor groups: up to max_delta - 1 consecutive lost groups, the next group
 * is E2E OK_SOME_LOST and is handed to the controller (counted in rx_some_lost/rx_lost_frames);
 * whether the controller keeps running across the tick gap is its own decision (the generated
 * q31 controller faults, reason WATCHDOG, on any tick that does not advance by one; the test stub
 * continues).  A longer burst is WRONG_SEQUENCE, and the receiver needs IVC_E2E_SYNC_INIT more
 * in-sequence groups before it hands data on again; the watchdog bounds how long that may take.
 * Status counters saturate at 0xFFFF. */
#ifndef IVC_NODE_H
#define IVC_NODE_H

#include <stdint.h>

#include "ivc_bus.h"
#include "ivc_ctrl.h"
#include "ivc_e2e.h"

#define IVC_NODE_WATCHDOG_DEFAULT_TICKS 20u
/* Largest watchdog in ticks: below the group sequence period (240 for Profile 1, 256 for
 * Profile 5), so a partial group can never wait long enough to alias with a later one. */
#define IVC_NODE_WATCHDOG_MAX_TICKS 200u

typedef int (*ivc_node_send_fn)(void *ctx, uint32_t id, const uint8_t *data, uint8_t len);

typedef struct {
    uint32_t period_us;      /* control period: the watchdog's tick */
    uint32_t watchdog_ticks; /* allowed ticks without a valid sensor group */
    uint32_t status_every;   /* status frame every N sensor groups (and on every state change) */
    uint8_t max_delta;       /* E2E MaxDeltaCounter */
} ivc_node_config_t;

typedef struct {
    ivc_node_config_t cfg;
    ivc_ctrl_t ctrl;
    ivc_e2e_rx_t rx[IVC_BUS_NPARTS];
    int32_t part_seq[IVC_BUS_NPARTS]; /* group sequence of the accepted, not yet consumed part; -1 none */
    ivc_sensors_t sensors;      /* group being assembled */
    ivc_sensors_t last_sensors; /* last complete group (input for the safe command) */
    ivc_bus_control_t control;
    ivc_bus_status_t status;
    uint16_t tx_seq[IVC_BUS_NGROUPS];
    uint64_t last_valid_us;
    uint64_t last_status_us;
    int armed;                  /* watchdog armed (a valid sensor group has been seen) */
    int cmd_sent;               /* a command group has been sent since init */
    uint64_t last_cmd_us;       /* when the last command group was sent (FAULT keeps stepping each period) */
    uint32_t groups_since_status;
    uint8_t last_state;
    ivc_node_send_fn send;
    void *send_ctx;
} ivc_node_t;

/* 0 on success; -1 when cfg is out of range (watchdog_ticks not in 1..IVC_NODE_WATCHDOG_MAX_TICKS,
 * period_us 0, max_delta not in 1..IVC_E2E_MAX_DELTA_LIMIT): the node is then initialised with the
 * defaults for the bad fields, never without a watchdog. */
int ivc_node_init(ivc_node_t *n, const ivc_node_config_t *cfg, ivc_node_send_fn send, void *ctx);
/* One received frame at time now_us (monotonic). Returns the E2E/validation class of the frame. */
ivc_e2e_status_t ivc_node_on_frame(ivc_node_t *n, uint32_t id, const uint8_t *data, uint8_t len, uint64_t now_us);
/* Call after every receive (or timeout): watchdog and periodic status. */
void ivc_node_on_time(ivc_node_t *n, uint64_t now_us);
/* Time until the watchdog would trip, to bound the receive timeout (period_us if disarmed). */
uint32_t ivc_node_next_timeout_us(const ivc_node_t *n, uint64_t now_us);

#endif
