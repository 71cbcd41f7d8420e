/* libFuzzer harness over the node's inputs: received frames (ivc_node_on_frame) and time
 * (ivc_node_on_time), linked with a generated controller (hil/fuzz.py builds it:
 * clang -fsanitize=fuzzer,address,undefined).
 *
 * The input is a little program of events:
 *   op 0  raw frame: part (or an unknown id), length 0..64, bytes as given (mostly bad CRC/DLC)
 *   op 1  E2E-protected frame of one part with a fuzzer-chosen sequence number and payload
 *   op 2  sensor group in sequence (harness counter): a fuzzer-chosen sensor struct, or (mode bit
 *         0x20) the design's start state (exact: q, qd; robust: encoder counts) plus small
 *         fuzzer-chosen offsets; tick next or
 *         arbitrary, some parts optionally withheld or sent twice, counter jumps
 *   op 3  control command in sequence (START/STOP/ENABLE/FAULT_RESET/NONE/unknown)
 *   op 4  time passes (0..65 ms, or up to 65 s)
 * After every event the time is fed to ivc_node_on_time and the invariants are checked; a
 * violation aborts (libFuzzer reports it with the input):
 *   - every command group the node sends: each joint's torque within +-IVC_U_LIMIT and within
 *     IVC_DU_LIMIT of the previous command (no jump, in any state, across ENABLE too); in FAULT the
 *     torque is one ramp step from the previous command toward one of the controller's safe
 *     torques (exact: ivc_safe_torque; robust: ivc_poses' hold torques), the safe torque itself
 *     on the first command; outside FAULT inside
 *     IVC_FUZZ_U_MIN..IVC_FUZZ_U_MAX raw (default: not on a saturation rail; a test plants a
 *     violation by making it empty)
 *   - the node only leaves FAULT while handling an accepted ENABLE control frame
 *   - the state reported in command/status frames is the controller's state
 *   - the node never sends a frame of a group it does not own, or of the wrong length. */
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ivc_fixmath.h"
#include "ivc_fuzz_seed.h" /* ivc_fuzz_q0: the design's start state (hil/fuzz.py writes it) */
#include "ivc_internal.h"
#include "ivc_node.h"

/* the FAULT torques the controller may ramp to: the exact structure's two ends, the robust
 * structure's pose table (hold torque of the measured pose) */
#ifdef IVC_N_JOINTS
#define IVC_FUZZ_N_SAFE IVC_POSE_N
#define IVC_FUZZ_SAFE(row, j) (ivc_poses[(row)].u_hold[(j)])
#else
#define IVC_FUZZ_N_SAFE 2
#define IVC_FUZZ_SAFE(row, j) (ivc_safe_torque[(row)][(j)])
#endif

#ifndef IVC_FUZZ_U_MIN
#define IVC_FUZZ_U_MIN (INT32_MIN + 1)
#endif
#ifndef IVC_FUZZ_U_MAX
#define IVC_FUZZ_U_MAX (INT32_MAX - 1)
#endif

typedef struct {
    const uint8_t *d;
    size_t n;
} reader_t;

static uint8_t take1(reader_t *r)
{
    uint8_t v = 0;
    if (r->n > 0u) {
        v = *r->d++;
        r->n--;
    }
    return v;
}

static uint16_t take2(reader_t *r)
{
    uint16_t lo = take1(r);
    return (uint16_t)(lo | ((uint16_t)take1(r) << 8));
}

static void take(reader_t *r, uint8_t *out, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        out[i] = take1(r);
    }
}

static ivc_node_t g_node;
static ivc_bus_command_msg_t g_cmd;
static int32_t g_prev_u[2];   /* torque of the previous command group the node sent */
static int g_have_prev;
static const int32_t g_u_limit[2] = { IVC_U_LIMIT_0, IVC_U_LIMIT_1 };
static const int32_t g_du_limit[2] = { IVC_DU_LIMIT_0, IVC_DU_LIMIT_1 };

#define FAIL(...) do { fprintf(stderr, "ivc_node_fuzz: invariant violated: " __VA_ARGS__); fputc('\n', stderr); abort(); } while (0)

static void check_command(const ivc_command_t *c)
{
    if (c->state != g_node.ctrl.state) {
        FAIL("command state %u but controller state %u", (unsigned)c->state, (unsigned)g_node.ctrl.state);
    }
    {
        int j;
        for (j = 0; j < 2; ++j) {
            const int64_t step = (int64_t)c->u[j] - (int64_t)g_prev_u[j];
            if (c->u[j] > g_u_limit[j] || c->u[j] < -g_u_limit[j]) {
                FAIL("torque u[%d] = %ld beyond the torque limit %ld in state %u", j, (long)c->u[j],
                     (long)g_u_limit[j], (unsigned)c->state);
            }
            if (g_have_prev && (step > g_du_limit[j] || step < -(int64_t)g_du_limit[j])) {
                FAIL("torque u[%d] jumped %lld (limit %ld per command) in state %u", j, (long long)step,
                     (long)g_du_limit[j], (unsigned)c->state);
            }
        }
    }
    if (c->state == IVC_STATE_FAULT) {
        int row, ok = 0;
        for (row = 0; row < IVC_FUZZ_N_SAFE; ++row) {
            int32_t want[2];
            int j;
            for (j = 0; j < 2; ++j) {
                want[j] = g_have_prev ? ivc_step_toward(g_prev_u[j], IVC_FUZZ_SAFE(row, j), g_du_limit[j])
                                      : IVC_FUZZ_SAFE(row, j);
            }
            ok |= c->u[0] == want[0] && c->u[1] == want[1];
        }
        if (!ok) {
            FAIL("FAULT command torque (%ld, %ld) is not a ramp step from (%ld, %ld) toward a safe torque",
                 (long)c->u[0], (long)c->u[1], (long)g_prev_u[0], (long)g_prev_u[1]);
        }
    } else {
        int j;
        for (j = 0; j < 2; ++j) {
            if (c->u[j] < IVC_FUZZ_U_MIN || c->u[j] > IVC_FUZZ_U_MAX) {
                FAIL("torque u[%d] = %ld outside the controller's output range in state %u", j, (long)c->u[j],
                     (unsigned)c->state);
            }
        }
    }
}

static int on_send(void *ctx, uint32_t id, const uint8_t *data, uint8_t len)
{
    int idx = ivc_bus_part_lookup(id);
    const ivc_bus_part_desc_t *p;
    (void)ctx;
    if (idx < 0) {
        FAIL("node sent unknown id 0x%03X", (unsigned)id);
    }
    p = &ivc_bus_parts[idx];
    if (len != p->len) {
        FAIL("node sent id 0x%03X with %u bytes, layout says %u", (unsigned)id, (unsigned)len, (unsigned)p->len);
    }
    if (p->group == IVC_BUS_GROUP_COMMAND) {
        ivc_bus_unpack_command(p->index, data, &g_cmd);
        if (p->is_last) {
            check_command(&g_cmd.cmd);
            g_prev_u[0] = g_cmd.cmd.u[0];
            g_prev_u[1] = g_cmd.cmd.u[1];
            g_have_prev = 1;
        }
    } else if (p->group == IVC_BUS_GROUP_STATUS) {
        ivc_bus_status_t st;
        memset(&st, 0, sizeof st);
        ivc_bus_unpack_status(p->index, data, &st);
        if (p->index == 0u && st.state != g_node.ctrl.state) {
            FAIL("status state %u but controller state %u", (unsigned)st.state, (unsigned)g_node.ctrl.state);
        }
    } else {
        FAIL("node sent a frame of group %u it does not own", (unsigned)p->group);
    }
    return 0;
}

static void send_part(unsigned idx, uint8_t *buf, uint16_t seq, uint64_t now, int *control_accepted)
{
    const ivc_bus_part_desc_t *p = &ivc_bus_parts[idx];
    ivc_e2e_status_t st;
    ivc_e2e_protect(p->profile, p->data_id, buf, p->len, seq);
    st = ivc_node_on_frame(&g_node, p->id, buf, p->len, now);
    if (p->group == IVC_BUS_GROUP_CONTROL && ivc_e2e_accepted(st)) {
        *control_accepted = 1;
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    reader_t r = { data, size };
    ivc_node_config_t cfg;
    uint64_t now = 1000u;
    uint16_t seq_sensor = 0, seq_control = 0;
    uint32_t tick = 0;
    unsigned events = 0;

    cfg.period_us = 500u;
    cfg.watchdog_ticks = 1u + take1(&r) % IVC_NODE_WATCHDOG_MAX_TICKS;
    cfg.status_every = 1u + take1(&r) % 20u;
    cfg.max_delta = (uint8_t)(1u + take1(&r) % IVC_E2E_MAX_DELTA_LIMIT);
    g_have_prev = 0;
    if (ivc_node_init(&g_node, &cfg, on_send, NULL) != 0) {
        FAIL("valid configuration refused");
    }
    while (r.n > 0u && events++ < 4096u) {
        uint8_t op = take1(&r);
        uint8_t prev_state = g_node.ctrl.state;
        int control_accepted = 0;
        uint8_t buf[IVC_BUS_MAX_LEN];
        unsigned i;
        memset(buf, 0, sizeof buf);
        switch (op % 5u) {
        case 0: { /* raw frame */
            unsigned part = take1(&r) % (IVC_BUS_NPARTS + 1u);
            uint32_t id = part < IVC_BUS_NPARTS ? ivc_bus_parts[part].id : (uint32_t)(take2(&r) & 0x7FFu);
            uint8_t len = (uint8_t)(take1(&r) % (IVC_BUS_MAX_LEN + 1u));
            ivc_e2e_status_t st;
            take(&r, buf, len);
            st = ivc_node_on_frame(&g_node, id, buf, len, now);
            if (part < IVC_BUS_NPARTS && ivc_bus_parts[part].group == IVC_BUS_GROUP_CONTROL && ivc_e2e_accepted(st)) {
                control_accepted = 1;
            }
            break;
        }
        case 1: { /* protected frame, fuzzer-chosen sequence */
            unsigned part = take1(&r) % IVC_BUS_NPARTS;
            uint16_t seq = take2(&r);
            unsigned hdr = ivc_e2e_header_len(ivc_bus_parts[part].profile);
            take(&r, buf + hdr, ivc_bus_parts[part].len - hdr);
            send_part(part, buf, seq, now, &control_accepted);
            break;
        }
        case 2: { /* sensor group in sequence */
            ivc_sensors_t s;
            uint8_t mode = take1(&r);
            uint8_t withhold = take1(&r);
            if (mode & 0x20u) {
                unsigned sh = 4u + 4u * (unsigned)(mode >> 6);
#ifdef IVC_N_JOINTS
                for (i = 0; i < IVC_N_JOINTS; ++i) {   /* robust: encoder counts about the start pose */
                    s.enc[i] = (int32_t)((int64_t)ivc_fuzz_q0[i] + (int64_t)(int8_t)take1(&r) * ((int64_t)1 << sh));
                }
#else
                for (i = 0; i < IVC_NX; ++i) {
                    s.q[i] = (int32_t)((int64_t)ivc_fuzz_q0[i] + (int64_t)(int8_t)take1(&r) * ((int64_t)1 << sh));
                    s.qd[i] = (int32_t)((int64_t)(int8_t)take1(&r) * ((int64_t)1 << sh));
                }
#endif
            } else {
                take(&r, (uint8_t *)&s, sizeof s);
            }
            tick = (mode & 1u) ? (uint32_t)take2(&r) | ((uint32_t)take2(&r) << 16) : tick + 1u;
            s.tick = tick;
            for (i = 0; i < IVC_BUS_SENSOR_NPARTS; ++i) {
                const ivc_bus_part_desc_t *p = &ivc_bus_parts[IVC_BUS_SENSOR_FIRST_PART + i];
                if ((mode & 2u) != 0u && ((withhold >> (i % 8u)) & 1u) != 0u) {
                    continue;
                }
                memset(buf, 0, sizeof buf);
                ivc_bus_pack_sensor(i, &s, buf);
                send_part(IVC_BUS_SENSOR_FIRST_PART + i, buf, seq_sensor, now, &control_accepted);
                if (mode & 4u) {
                    send_part(IVC_BUS_SENSOR_FIRST_PART + i, buf, seq_sensor, now, &control_accepted);
                }
            }
            seq_sensor = ivc_e2e_next_seq(IVC_BUS_SENSOR_PROFILE, (uint16_t)(seq_sensor + ((mode >> 3) & 3u)));
            break;
        }
        case 3: { /* control command in sequence */
            ivc_bus_control_t c;
            c.cmd = (uint8_t)(take1(&r) % 6u);
            c.arg = take1(&r);
            for (i = 0; i < IVC_BUS_CONTROL_NPARTS; ++i) {
                memset(buf, 0, sizeof buf);
                ivc_bus_pack_control(i, &c, buf);
                send_part(IVC_BUS_CONTROL_FIRST_PART + i, buf, seq_control, now, &control_accepted);
            }
            seq_control = ivc_e2e_next_seq(IVC_BUS_CONTROL_PROFILE, seq_control);
            break;
        }
        default: { /* time */
            uint16_t dt = take2(&r);
            now += (take1(&r) & 1u) ? (uint64_t)dt * 1000u : dt;
            break;
        }
        }
        if (prev_state == IVC_STATE_FAULT && g_node.ctrl.state != IVC_STATE_FAULT) {
            /* only an accepted control group whose command is ENABLE may get here (op 0/1 frames can
             * carry an ENABLE the fuzzer built; the node's own last control command says which) */
            if (!control_accepted || g_node.control.cmd != IVC_BUS_CMD_ENABLE) {
                FAIL("left FAULT (to state %u) without an accepted ENABLE (op %u)", (unsigned)g_node.ctrl.state,
                     (unsigned)(op % 5u));
            }
        }
        prev_state = g_node.ctrl.state;
        ivc_node_on_time(&g_node, now);
        if (prev_state == IVC_STATE_FAULT && g_node.ctrl.state != IVC_STATE_FAULT) {
            FAIL("left FAULT in ivc_node_on_time");
        }
        if (g_node.armed && g_node.ctrl.state != IVC_STATE_FAULT &&
            now - g_node.last_valid_us > (uint64_t)g_node.cfg.watchdog_ticks * g_node.cfg.period_us) {
            FAIL("watchdog overdue: %llu us since the last valid group, span %llu us",
                 (unsigned long long)(now - g_node.last_valid_us),
                 (unsigned long long)g_node.cfg.watchdog_ticks * g_node.cfg.period_us);
        }
    }
    return 0;
}
