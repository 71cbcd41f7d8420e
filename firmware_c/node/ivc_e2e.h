/* E2E receiver/transmitter helpers: AUTOSAR E2E Profile 1 (CRC-8) and Profile 5 (CRC-16).
 * Conventions (same as hil/e2e.py, which documents them in full; hil/protocol.py picks the
 * profile of each group and the generated ivc_bus.h carries it per part):
 *
 * Profile 1 (frames <= 8 bytes): CRC-8 poly 0x1D, effective init 0x00 and final XOR 0x00,
 *   data id mode BOTH (low byte, high byte, not transmitted), CRC at byte 0 over all bytes after
 *   it, counter in byte 1 bits 0..3 (0..14, modulo 15), group sequence extension in bits 4..7.
 * Profile 5 (longer frames): CRC-16/CCITT-FALSE (0x1021, init 0xFFFF, no reflection, no final
 *   XOR) over the bytes after the CRC, then the data id low and high byte; CRC little endian in
 *   bytes 0..1, 8-bit counter (0..255) in byte 2.
 *
 * Group sequence number (all parts of one group and tick carry the same one): P05 the counter,
 * P01 counter + 15 * extension (period 240).
 *
 * Receiver: AUTOSAR E2E check status.  MALFORMED_DLC/WRONG_CRC/REPEATED/NO_NEW_DATA never
 * change the state.  The first valid frame after init/reset is INITIAL (counter adopted, data
 * not used).  delta 1 OK, 2..max_delta OK_SOME_LOST, larger WRONG_SEQUENCE: the new counter is
 * adopted and SyncCounter (sync_init) in-sequence frames are reported SYNC (data not used)
 * before OK again. Only OK and OK_SOME_LOST frames may be used (ivc_e2e_accepted). */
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
    IVC_E2E_UNKNOWN_ID = 6,
    IVC_E2E_INITIAL = 7,
    IVC_E2E_SYNC = 8,
    IVC_E2E_NO_NEW_DATA = 9
} ivc_e2e_status_t;

#define IVC_E2E_P01 1u
#define IVC_E2E_P05 5u
#define IVC_E2E_P01_COUNTER_MOD 15u
#define IVC_E2E_P05_COUNTER_MOD 256u
#define IVC_E2E_P01_SEQ_MOD 240u
#define IVC_E2E_P05_SEQ_MOD 256u
#define IVC_E2E_MAX_DELTA_LIMIT 14u /* MaxDeltaCounter must stay below the smaller counter modulus */
#define IVC_E2E_SYNC_INIT 1u

typedef struct {
    uint16_t data_id;
    uint8_t length;     /* expected frame length */
    uint8_t profile;    /* IVC_E2E_P01 or IVC_E2E_P05 */
    uint8_t max_delta;  /* MaxDeltaCounter: largest accepted counter jump */
    uint8_t sync_init;  /* SyncCounterInit: in-sequence frames needed after WRONG_SEQUENCE */
    uint8_t sync;       /* SyncCounter */
    int16_t last;       /* last valid counter, -1 = waiting for the first frame */
} ivc_e2e_rx_t;

uint8_t ivc_crc8_p01(uint16_t data_id, const uint8_t *data_after_crc, size_t n);
uint16_t ivc_crc16_p05(uint16_t data_id, const uint8_t *data_after_crc, size_t n);
void ivc_e2e_rx_init(ivc_e2e_rx_t *rx, uint16_t data_id, uint8_t length, uint8_t profile, uint8_t max_delta);
void ivc_e2e_rx_reset(ivc_e2e_rx_t *rx);
/* Classify one frame (data == NULL: no new data); *lost receives the number of frames lost
 * before it (OK_SOME_LOST). */
ivc_e2e_status_t ivc_e2e_check(ivc_e2e_rx_t *rx, const uint8_t *data, size_t len, uint8_t *lost);
/* Write the header for group sequence number seq (counter derived from it) and the CRC. */
void ivc_e2e_protect(uint8_t profile, uint16_t data_id, uint8_t *data, size_t len, uint16_t seq);
/* Group sequence number carried by a frame of the given profile (len >= header). */
uint16_t ivc_e2e_seq(uint8_t profile, const uint8_t *data);
static inline uint16_t ivc_e2e_seq_mod(uint8_t profile)
{
    return (uint16_t)(profile == IVC_E2E_P01 ? IVC_E2E_P01_SEQ_MOD : IVC_E2E_P05_SEQ_MOD);
}
static inline uint16_t ivc_e2e_next_seq(uint8_t profile, uint16_t s)
{
    return (uint16_t)((s + 1u) % ivc_e2e_seq_mod(profile));
}
static inline unsigned ivc_e2e_header_len(uint8_t profile) { return profile == IVC_E2E_P01 ? 2u : 3u; }
static inline int ivc_e2e_accepted(ivc_e2e_status_t s) { return s == IVC_E2E_OK || s == IVC_E2E_OK_SOME_LOST; }

#endif
