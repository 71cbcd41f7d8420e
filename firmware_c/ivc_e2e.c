/* E2E Profile 1 style protection; see ivc_e2e.h for the conventions. */
#include "ivc_e2e.h"

/* Bitwise CRC: 8 shifts per byte is cheap at 1 kHz and avoids a 256-byte table in RAM/flash. */
static uint8_t crc8_update(uint8_t crc, uint8_t byte)
{
    unsigned i;
    unsigned c = (unsigned)(crc ^ byte);
    for (i = 0; i < 8u; ++i) {
        c = (c & 0x80u) ? ((c << 1) ^ 0x1Du) : (c << 1);
    }
    return (uint8_t)(c & 0xFFu);
}

uint8_t ivc_crc8_p01(uint16_t data_id, const uint8_t *data_after_crc, size_t n)
{
    uint8_t crc = 0x00u;
    size_t i;
    crc = crc8_update(crc, (uint8_t)(data_id & 0xFFu));
    crc = crc8_update(crc, (uint8_t)(data_id >> 8));
    for (i = 0; i < n; ++i) {
        crc = crc8_update(crc, data_after_crc[i]);
    }
    return crc;
}

void ivc_e2e_rx_init(ivc_e2e_rx_t *rx, uint16_t data_id, uint8_t length, uint8_t max_delta)
{
    rx->data_id = data_id;
    rx->length = length;
    rx->max_delta = max_delta;
    rx->last = -1;
}

void ivc_e2e_rx_reset(ivc_e2e_rx_t *rx) { rx->last = -1; }

ivc_e2e_status_t ivc_e2e_check(ivc_e2e_rx_t *rx, const uint8_t *data, size_t len, uint8_t *lost)
{
    uint8_t ctr, delta;
    *lost = 0;
    if (len != rx->length || len < 2u) {
        return IVC_E2E_MALFORMED_DLC;
    }
    if (ivc_crc8_p01(rx->data_id, data + 1, len - 1u) != data[0]) {
        return IVC_E2E_WRONG_CRC;
    }
    ctr = (uint8_t)(data[1] & 0x0Fu);
    if (ctr >= IVC_E2E_COUNTER_MOD) {
        return IVC_E2E_WRONG_SEQUENCE;
    }
    if (rx->last < 0) {
        rx->last = ctr;
        return IVC_E2E_OK;
    }
    delta = (uint8_t)((ctr + IVC_E2E_COUNTER_MOD - (uint8_t)rx->last) % IVC_E2E_COUNTER_MOD);
    if (delta == 0u) {
        return IVC_E2E_REPEATED;
    }
    if (delta > rx->max_delta) {
        return IVC_E2E_WRONG_SEQUENCE; /* state untouched: never resync from a rejected frame */
    }
    rx->last = ctr;
    if (delta == 1u) {
        return IVC_E2E_OK;
    }
    *lost = (uint8_t)(delta - 1u);
    return IVC_E2E_OK_SOME_LOST;
}

void ivc_e2e_protect(uint16_t data_id, uint8_t *data, size_t len, uint8_t counter, uint8_t part_index)
{
    data[1] = (uint8_t)((counter & 0x0Fu) | ((part_index & 0x0Fu) << 4));
    data[0] = ivc_crc8_p01(data_id, data + 1, len - 1u);
}
