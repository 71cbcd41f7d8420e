/* Controller node logic; see ivc_node.h. */
#include "ivc_node.h"

#include <string.h>

static uint16_t inc16(uint16_t v) { return (uint16_t)(v == 0xFFFFu ? v : v + 1u); } /* saturate */
static uint16_t add16(uint16_t v, unsigned d) { return (uint16_t)(v + d > 0xFFFFu ? 0xFFFFu : v + d); }

static void send_group_command(ivc_node_t *n, const ivc_command_t *cmd, uint32_t tick)
{
    ivc_bus_command_msg_t msg;
    uint8_t buf[IVC_BUS_MAX_LEN];
    unsigned i;
    uint16_t seq = n->tx_seq[IVC_BUS_GROUP_COMMAND];
    msg.cmd = *cmd;
    msg.tick = tick;
    for (i = 0; i < IVC_BUS_COMMAND_NPARTS; ++i) {
        const ivc_bus_part_desc_t *p = &ivc_bus_parts[IVC_BUS_COMMAND_FIRST_PART + i];
        memset(buf, 0, sizeof buf);
        ivc_bus_pack_command(i, &msg, buf);
        ivc_e2e_protect(p->profile, p->data_id, buf, p->len, seq);
        (void)n->send(n->send_ctx, p->id, buf, p->len);
    }
    n->tx_seq[IVC_BUS_GROUP_COMMAND] = ivc_e2e_next_seq(IVC_BUS_COMMAND_PROFILE, seq);
}

static void send_status(ivc_node_t *n, uint64_t now_us)
{
    uint8_t buf[IVC_BUS_MAX_LEN];
    unsigned i;
    uint16_t seq = n->tx_seq[IVC_BUS_GROUP_STATUS];
    n->status.state = n->ctrl.state;
    n->status.fault_reason = n->ctrl.fault_reason;
    n->status.tick = n->last_sensors.tick;
    for (i = 0; i < IVC_BUS_STATUS_NPARTS; ++i) {
        const ivc_bus_part_desc_t *p = &ivc_bus_parts[IVC_BUS_STATUS_FIRST_PART + i];
        memset(buf, 0, sizeof buf);
        ivc_bus_pack_status(i, &n->status, buf);
        ivc_e2e_protect(p->profile, p->data_id, buf, p->len, seq);
        (void)n->send(n->send_ctx, p->id, buf, p->len);
    }
    n->tx_seq[IVC_BUS_GROUP_STATUS] = ivc_e2e_next_seq(IVC_BUS_STATUS_PROFILE, seq);
    n->last_status_us = now_us;
    n->groups_since_status = 0;
    n->last_state = n->ctrl.state;
}

/* Forget every accepted, not yet consumed part (they can never complete a later group). */
static void drop_partial_groups(ivc_node_t *n)
{
    unsigned i;
    for (i = 0; i < IVC_BUS_NPARTS; ++i) {
        n->part_seq[i] = -1;
    }
}

int ivc_node_init(ivc_node_t *n, const ivc_node_config_t *cfg, ivc_node_send_fn send, void *ctx)
{
    unsigned i;
    int rc = 0;
    memset(n, 0, sizeof *n);
    n->cfg = *cfg;
    if (n->cfg.period_us == 0u) {
        n->cfg.period_us = 1000u;
        rc = -1;
    }
    if (n->cfg.watchdog_ticks == 0u || n->cfg.watchdog_ticks > IVC_NODE_WATCHDOG_MAX_TICKS) {
        n->cfg.watchdog_ticks = IVC_NODE_WATCHDOG_DEFAULT_TICKS; /* refused: never run without one */
        rc = -1;
    }
    if (n->cfg.status_every == 0u) {
        n->cfg.status_every = 10u;
    }
    if (n->cfg.max_delta == 0u || n->cfg.max_delta > IVC_E2E_MAX_DELTA_LIMIT) {
        n->cfg.max_delta = 2u;
        rc = -1;
    }
    n->send = send;
    n->send_ctx = ctx;
    ivc_ctrl_init(&n->ctrl);
    for (i = 0; i < IVC_BUS_NPARTS; ++i) {
        ivc_e2e_rx_init(&n->rx[i], ivc_bus_parts[i].data_id, ivc_bus_parts[i].len, ivc_bus_parts[i].profile,
                        n->cfg.max_delta);
    }
    drop_partial_groups(n);
    n->last_state = n->ctrl.state;
    return rc;
}

/* All parts of a group accepted (since the previous last part) with the sequence of its last part? */
static int group_complete(ivc_node_t *n, unsigned first, unsigned count, int32_t seq)
{
    unsigned i;
    int ok = 1;
    for (i = 0; i < count; ++i) {
        if (n->part_seq[first + i] != seq) {
            ok = 0;
        }
    }
    for (i = 0; i < count; ++i) {
        n->part_seq[first + i] = -1; /* consumed (or discarded) either way */
    }
    return ok;
}

static void on_sensor_group(ivc_node_t *n, uint64_t now_us)
{
    ivc_command_t cmd;
    n->last_sensors = n->sensors;
    n->last_valid_us = now_us;
    n->armed = 1;
    ivc_ctrl_step(&n->ctrl, &n->sensors, &cmd);
    send_group_command(n, &cmd, n->sensors.tick);
    n->cmd_sent = 1;
    n->last_cmd_us = now_us;
    if (++n->groups_since_status >= n->cfg.status_every || n->ctrl.state != n->last_state) {
        send_status(n, now_us);
    }
}

static void on_control(ivc_node_t *n, uint64_t now_us)
{
    switch (n->control.cmd) {
    case IVC_BUS_CMD_START:
        (void)ivc_ctrl_start(&n->ctrl);
        break;
    case IVC_BUS_CMD_STOP:
        if (n->ctrl.state != IVC_STATE_FAULT) {
            ivc_ctrl_fault(&n->ctrl, IVC_FAULT_COMMAND);
        }
        break;
    case IVC_BUS_CMD_ENABLE:
        if (ivc_ctrl_enable(&n->ctrl) == 0) {
            /* explicit recovery: re-arm the watchdog on the next valid group.  The E2E receivers
             * are NOT reset: a reset would accept any counter next, i.e. a replayed frame. */
            drop_partial_groups(n);
            n->armed = 0;
        }
        break;
    case IVC_BUS_CMD_FAULT_RESET:
        n->status.wd_trips = 0;
        n->status.rej_crc = n->status.rej_sequence = n->status.rej_repeated = 0;
        n->status.rej_dlc = n->status.rej_unknown_id = n->status.incomplete = 0;
        n->status.rx_sync = 0;
        break;
    default:
        break;
    }
    send_status(n, now_us); /* acknowledge every control command */
}

ivc_e2e_status_t ivc_node_on_frame(ivc_node_t *n, uint32_t id, const uint8_t *data, uint8_t len, uint64_t now_us)
{
    int idx = ivc_bus_part_lookup(id);
    const ivc_bus_part_desc_t *p;
    ivc_e2e_status_t st;
    uint8_t lost = 0;

    if (idx < 0) {
        n->status.rej_unknown_id = inc16(n->status.rej_unknown_id);
        return IVC_E2E_UNKNOWN_ID;
    }
    p = &ivc_bus_parts[idx];
    if (p->group != IVC_BUS_GROUP_SENSOR && p->group != IVC_BUS_GROUP_CONTROL) {
        /* our own tx ids sent by someone else: not for us */
        n->status.rej_unknown_id = inc16(n->status.rej_unknown_id);
        return IVC_E2E_UNKNOWN_ID;
    }
    st = ivc_e2e_check(&n->rx[idx], data, len, &lost);
    switch (st) {
    case IVC_E2E_OK:
        n->status.rx_ok = inc16(n->status.rx_ok);
        break;
    case IVC_E2E_OK_SOME_LOST:
        n->status.rx_ok = inc16(n->status.rx_ok);
        n->status.rx_some_lost = inc16(n->status.rx_some_lost);
        n->status.rx_lost_frames = add16(n->status.rx_lost_frames, lost);
        break;
    case IVC_E2E_INITIAL:
    case IVC_E2E_SYNC:
        /* valid frame, counter (re)synchronised, data not used */
        n->status.rx_sync = inc16(n->status.rx_sync);
        return st;
    case IVC_E2E_REPEATED:
        n->status.rej_repeated = inc16(n->status.rej_repeated);
        return st;
    case IVC_E2E_WRONG_SEQUENCE:
        n->status.rej_sequence = inc16(n->status.rej_sequence);
        return st;
    case IVC_E2E_WRONG_CRC:
        n->status.rej_crc = inc16(n->status.rej_crc);
        return st;
    case IVC_E2E_MALFORMED_DLC:
    default:
        n->status.rej_dlc = inc16(n->status.rej_dlc);
        return st;
    }
    /* accepted: unpack this part, act when the group is complete */
    n->part_seq[idx] = (int32_t)ivc_e2e_seq(p->profile, data);
    if (p->group == IVC_BUS_GROUP_SENSOR) {
        ivc_bus_unpack_sensor(p->index, data, &n->sensors);
        if (p->is_last) {
            if (group_complete(n, IVC_BUS_SENSOR_FIRST_PART, IVC_BUS_SENSOR_NPARTS, n->part_seq[idx])) {
                on_sensor_group(n, now_us);
            } else {
                n->status.incomplete = inc16(n->status.incomplete);
            }
        }
    } else {
        ivc_bus_unpack_control(p->index, data, &n->control);
        if (p->is_last) {
            if (group_complete(n, IVC_BUS_CONTROL_FIRST_PART, IVC_BUS_CONTROL_NPARTS, n->part_seq[idx])) {
                on_control(n, now_us);
            } else {
                n->status.incomplete = inc16(n->status.incomplete);
            }
        }
    }
    return st;
}

static uint64_t watchdog_span_us(const ivc_node_t *n)
{
    return (uint64_t)n->cfg.watchdog_ticks * n->cfg.period_us;
}

void ivc_node_on_time(ivc_node_t *n, uint64_t now_us)
{
    if (n->armed && n->ctrl.state != IVC_STATE_FAULT && now_us - n->last_valid_us >= watchdog_span_us(n)) {
        ivc_command_t cmd;
        ivc_ctrl_fault(&n->ctrl, IVC_FAULT_WATCHDOG);
        n->status.wd_trips = inc16(n->status.wd_trips);
        /* the controller decides what safe torque is: ask it, with the last valid input */
        ivc_ctrl_step(&n->ctrl, &n->last_sensors, &cmd);
        send_group_command(n, &cmd, n->last_sensors.tick);
        n->cmd_sent = 1;
        n->last_cmd_us = now_us;
        send_status(n, now_us);
        drop_partial_groups(n);
        n->armed = 0;
        return;
    }
    /* FAULT ramps to its safe torque by one controller step per command: without sensor groups
     * the node steps it once per period (last valid input), so the ramp completes and the drive
     * keeps receiving the safe command */
    if (n->ctrl.state == IVC_STATE_FAULT && n->cmd_sent && now_us - n->last_cmd_us >= n->cfg.period_us &&
        now_us - n->last_valid_us >= n->cfg.period_us) {
        ivc_command_t cmd;
        ivc_ctrl_step(&n->ctrl, &n->last_sensors, &cmd);
        send_group_command(n, &cmd, n->last_sensors.tick);
        n->last_cmd_us = now_us;
    }
    /* keep the heartbeat alive while no sensor data arrives */
    if (now_us - n->last_status_us >= (uint64_t)n->cfg.status_every * n->cfg.period_us) {
        send_status(n, now_us);
    }
}

uint32_t ivc_node_next_timeout_us(const ivc_node_t *n, uint64_t now_us)
{
    uint64_t t = n->cfg.period_us;
    if (n->armed && n->ctrl.state != IVC_STATE_FAULT) {
        uint64_t deadline = n->last_valid_us + watchdog_span_us(n);
        uint64_t left = deadline > now_us ? deadline - now_us : 0u;
        if (left < t) {
            t = left;
        }
    }
    return (uint32_t)(t < 100u ? 100u : t);
}
