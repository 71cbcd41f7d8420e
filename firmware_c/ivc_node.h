/* Controller node logic, independent of the HAL and of main(): feed it received frames and the
 * time, it validates (E2E, DLC, id), runs the controller once per complete sensor group and
 * emits command/status frames through a send callback.
 *
 * Watchdog: once a first valid sensor group has been seen, no valid sensor group for
 * watchdog_ticks * period_us -> ivc_ctrl_fault(WATCHDOG) and the controller's (safe) command is
 * sent immediately.  Rejected frames never reach the controller.  The only way out of FAULT is an
 * explicit ENABLE control command, which also resynchronises the E2E receivers. */
#ifndef IVC_NODE_H
#define IVC_NODE_H

#include <stdint.h>

#include "ivc_bus.h"
#include "ivc_ctrl.h"
#include "ivc_e2e.h"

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
    int16_t part_counter[IVC_BUS_NPARTS]; /* counter of the accepted, not yet consumed part; -1 none */
    ivc_sensors_t sensors;      /* group being assembled */
    ivc_sensors_t last_sensors; /* last complete group (input for the safe command) */
    ivc_bus_control_t control;
    ivc_bus_status_t status;
    uint8_t tx_counter[IVC_BUS_NGROUPS];
    uint64_t last_valid_us;
    uint64_t last_status_us;
    int armed;                  /* watchdog armed (a valid sensor group has been seen) */
    uint32_t groups_since_status;
    uint8_t last_state;
    ivc_node_send_fn send;
    void *send_ctx;
} ivc_node_t;

void ivc_node_init(ivc_node_t *n, const ivc_node_config_t *cfg, ivc_node_send_fn send, void *ctx);
/* One received frame at time now_us (monotonic). Returns the E2E/validation class of the frame. */
ivc_e2e_status_t ivc_node_on_frame(ivc_node_t *n, uint32_t id, const uint8_t *data, uint8_t len, uint64_t now_us);
/* Call after every receive (or timeout): watchdog and periodic status. */
void ivc_node_on_time(ivc_node_t *n, uint64_t now_us);
/* Time until the watchdog would trip, to bound the receive timeout (period_us if disarmed). */
uint32_t ivc_node_next_timeout_us(const ivc_node_t *n, uint64_t now_us);

#endif
