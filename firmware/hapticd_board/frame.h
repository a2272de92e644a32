/* COBS framing and CRC-16/CCITT-FALSE for the hapticd board protocol (protocol.h).
 * Plain C, no Arduino: the same code builds for the AVR and for a host. */
#ifndef HAPTICD_FRAME_H
#define HAPTICD_FRAME_H

#include <stdint.h>
#include "protocol.h"

#ifdef __cplusplus
extern "C" {
#endif

#define HB_WIRE_MAX (HB_MAX_PAYLOAD + 2) /* COBS adds one byte (< 254), then the 0x00 */

uint16_t hb_crc16(const uint8_t *data, uint8_t len);

/* Frame `len` payload bytes (type, seq, body; the CRC is appended here) into `out`
 * (HB_WIRE_MAX bytes): COBS, then the 0x00. Returns the bytes written. */
uint8_t hb_encode(const uint8_t *payload, uint8_t len, uint8_t *out);

/* The receiver: feed it bytes; at each 0x00 it decodes what came before. */
typedef struct {
  uint8_t raw[HB_WIRE_MAX];
  uint8_t n;        /* raw bytes held */
  uint8_t overflow; /* the frame is too long: dropped at the next 0x00 */
} hb_decoder;

enum { HB_NONE = 0, HB_FRAME = 1, HB_BAD = -1 };

/* One byte in. HB_FRAME: `payload` holds *len bytes (type, seq, body; CRC checked and
 * removed). HB_BAD: a framing error (the bytes since the last 0x00 are dropped).
 * HB_NONE: nothing yet (an empty frame, 0x00 0x00, is no error: a resync). */
int8_t hb_feed(hb_decoder *d, uint8_t byte, uint8_t *payload, uint8_t *len);

#ifdef __cplusplus
}
#endif
#endif
