/* E2E Profile 1 / Profile 5 protection; see ivc_e2e.h for the conventions. */
#include "ivc_e2e.h"

/* Bitwise CRCs: 8 shifts per byte is cheap at 1 kHz and avoids tables in RAM/flash. */
static uint8_t crc8_update(uint8_t crc, uint8_t byte)
{
    unsigned i;
    unsigned c = (unsigned)(crc ^ byte);
    for (i = 0; i < 8u; ++i) {
        c = (c & 0x80u) ? ((c << 1) ^ 0x1Du) : (c << 1);
    }
    return (uint8_t)(c & 0xFFu);
}

static uint16_t crc16_update(uint16_t crc, uint8_t byte)
{
    unsigned i;
    unsigned c = (unsigned)crc ^ ((unsigned)byte << 8);
    for (i = 0; i < 8u; ++i) {
        c = (c & 0x8000u) ? ((c << 1) ^ 0x1021u) : (c << 1);
    }
    return (uint16_t)(c & 0xFFFFu);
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

uint16_t ivc_crc16_p05(uint16_t data_id, const uint8_t *data_after_crc, size_t n)
{
    uint16_t crc = 0xFFFFu;
    size_t i;
    for (i = 0; i < n; ++i) {
        crc = crc16_update(crc, data_after_crc[i]);
    }
    crc = crc16_update(crc, (uint8_t)(data_id & 0xFFu));
    return crc16_update(crc, (uint8_t)(data_id >> 8));
}

void ivc_e2e_rx_init(ivc_e2e_rx_t *rx, uint16_t data_id, uint8_t length, uint8_t profile, uint8_t max_delta)
{
    rx->data_id = data_id;
    rx->length = length;
    rx->profile = profile == IVC_E2E_P05 ? (uint8_t)IVC_E2E_P05 : (uint8_t)IVC_E2E_P01;
    rx->max_delta = (max_delta == 0u || max_delta > IVC_E2E_MAX_DELTA_LIMIT) ? 1u : max_delta;
    rx->sync_init = IVC_E2E_SYNC_INIT;
    ivc_e2e_rx_reset(rx);
}

void ivc_e2e_rx_reset(ivc_e2e_rx_t *rx)
{
    rx->last = -1;
    rx->sync = 0u;
}

static int crc_ok(const ivc_e2e_rx_t *rx, const uint8_t *data, size_t len)
{
    if (rx->profile == IVC_E2E_P01) {
        return ivc_crc8_p01(rx->data_id, data + 1, len - 1u) == data[0];
    }
    return ivc_crc16_p05(rx->data_id, data + 2, len - 2u) == (uint16_t)(data[0] | ((unsigned)data[1] << 8));
}

ivc_e2e_status_t ivc_e2e_check(ivc_e2e_rx_t *rx, const uint8_t *data, size_t len, uint8_t *lost)
{
    unsigned ctr, delta, mod;
    *lost = 0;
    if (data == NULL) {
        return IVC_E2E_NO_NEW_DATA;
    }
    if (len != rx->length || len < ivc_e2e_header_len(rx->profile)) {
        return IVC_E2E_MALFORMED_DLC;
    }
    if (!crc_ok(rx, data, len)) {
        return IVC_E2E_WRONG_CRC;
    }
    if (rx->profile == IVC_E2E_P01) {
        ctr = data[1] & 0x0Fu;
        mod = IVC_E2E_P01_COUNTER_MOD;
    } else {
        ctr = data[2];
        mod = IVC_E2E_P05_COUNTER_MOD;
    }
    if (ctr >= mod) {
        return IVC_E2E_WRONG_SEQUENCE; /* invalid value (P01 0xF): never adopted */
    }
    if (rx->last < 0) {
        rx->last = (int16_t)ctr;
        return IVC_E2E_INITIAL;
    }
    delta = (ctr + mod - (unsigned)rx->last) % mod;
    if (delta == 0u) {
        return IVC_E2E_REPEATED;
    }
    rx->last = (int16_t)ctr;
    if (delta > rx->max_delta) {
        rx->sync = rx->sync_init; /* resynchronise on the new counter */
        return IVC_E2E_WRONG_SEQUENCE;
    }
    if (rx->sync > 0u) {
        rx->sync--;
        return IVC_E2E_SYNC;
    }
    if (delta == 1u) {
        return IVC_E2E_OK;
    }
    *lost = (uint8_t)(delta - 1u);
    return IVC_E2E_OK_SOME_LOST;
}

void ivc_e2e_protect(uint8_t profile, uint16_t data_id, uint8_t *data, size_t len, uint16_t seq)
{
    seq = (uint16_t)(seq % ivc_e2e_seq_mod(profile));
    if (profile == IVC_E2E_P01) {
        data[1] = (uint8_t)((seq % 15u) | ((seq / 15u) << 4));
        data[0] = ivc_crc8_p01(data_id, data + 1, len - 1u);
    } else {
        uint16_t c;
        data[2] = (uint8_t)seq;
        c = ivc_crc16_p05(data_id, data + 2, len - 2u);
        data[0] = (uint8_t)(c & 0xFFu);
        data[1] = (uint8_t)(c >> 8);
    }
}

uint16_t ivc_e2e_seq(uint8_t profile, const uint8_t *data)
{
    if (profile == IVC_E2E_P01) {
        return (uint16_t)((data[1] & 0x0Fu) + 15u * (data[1] >> 4));
    }
    return data[2];
}
