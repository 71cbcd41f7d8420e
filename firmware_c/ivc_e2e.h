/* E2E receiver/transmitter helpers: AUTOSAR E2E Profile 1 style CRC-8 + 4-bit alive counter.
 * Conventions (same as hil/e2e.py): CRC-8 poly 0x1D, effective init 0x00 and final XOR 0x00
 * (Profile 1 cancels the J1850 0xFF/0xFF), data id mode BOTH (low byte, high byte, not
 * transmitted), CRC over all bytes after the CRC byte (CRC at byte 0, counter in byte 1 bits 0..3),
 * counter 0..14 modulo 15.  A rejected frame never updates the receiver state. */
#ifndef IVC_E2E_H
#define IVC_E2E_H

#include <stdint.h>
#include <stddef.h>

typedef enum {
    IVC_E2E_OK = 0,
    IVC_E2E_REPEATED = 1,
    IVC_E2E_WRONG_SEQUENCE = 2,
    IVC_E2E_OK_SOME_LOST = 3,
    IVC_E2E_WRONG_CRC = 4,
    IVC_E2E_MALFORMED_DLC = 5,
    IVC_E2E_UNKNOWN_ID = 6
} ivc_e2e_status_t;

#define IVC_E2E_COUNTER_MOD 15u

typedef struct {
    uint16_t data_id;
    uint8_t length;     /* expected frame length */
    uint8_t max_delta;  /* MaxDeltaCounter: largest accepted counter jump */
    int16_t last;       /* last accepted counter, -1 = not synced */
} ivc_e2e_rx_t;

uint8_t ivc_crc8_p01(uint16_t data_id, const uint8_t *data_after_crc, size_t n);
void ivc_e2e_rx_init(ivc_e2e_rx_t *rx, uint16_t data_id, uint8_t length, uint8_t max_delta);
void ivc_e2e_rx_reset(ivc_e2e_rx_t *rx);
/* Classify one frame; *lost receives the number of frames lost before it (OK_SOME_LOST). */
ivc_e2e_status_t ivc_e2e_check(ivc_e2e_rx_t *rx, const uint8_t *data, size_t len, uint8_t *lost);
/* Write counter (and part index) into byte 1 and the CRC into byte 0. */
void ivc_e2e_protect(uint16_t data_id, uint8_t *data, size_t len, uint8_t counter, uint8_t part_index);
static inline uint8_t ivc_e2e_next_counter(uint8_t c) { return (uint8_t)((c + 1u) % IVC_E2E_COUNTER_MOD); }
static inline int ivc_e2e_accepted(ivc_e2e_status_t s) { return s == IVC_E2E_OK || s == IVC_E2E_OK_SOME_LOST; }

#endif
