#include "frame.h"
#ifdef __AVR__
#include <util/crc16.h>
#endif

uint16_t hb_crc16(const uint8_t *data, uint8_t len) {
  uint16_t crc = 0xFFFF;
  for (uint8_t i = 0; i < len; i++) {
#ifdef __AVR__
    crc = _crc_xmodem_update(crc, data[i]); /* poly 0x1021, MSB first: CCITT-FALSE */
#else
    crc ^= (uint16_t)data[i] << 8;
    for (uint8_t b = 0; b < 8; b++)
      crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
#endif
  }
  return crc;
}

uint8_t hb_encode(const uint8_t *payload, uint8_t len, uint8_t *out) {
  uint8_t buf[HB_MAX_PAYLOAD];
  uint8_t n = 0;
  for (; n < len && n < HB_MAX_PAYLOAD - 2; n++) buf[n] = payload[n];
  uint16_t crc = hb_crc16(buf, n);
  buf[n++] = (uint8_t)(crc & 0xFF);
  buf[n++] = (uint8_t)(crc >> 8);
  /* COBS: each run of non-zero bytes is preceded by its length + 1 */
  uint8_t code_at = 0, code = 1, o = 1;
  for (uint8_t i = 0; i < n; i++) {
    if (buf[i] == 0) {
      out[code_at] = code;
      code_at = o++;
      code = 1;
    } else {
      out[o++] = buf[i];
      code++;
    }
  }
  out[code_at] = code;
  out[o++] = 0;
  return o;
}

static int8_t decode(hb_decoder *d, uint8_t *payload, uint8_t *len) {
  uint8_t n = d->n, i = 0, o = 0;
  while (i < n) {
    uint8_t code = d->raw[i++];
    if (code == 0 || i + code - 1 > n) return HB_BAD;
    for (uint8_t k = 1; k < code; k++) payload[o++] = d->raw[i++];
    if (code < 0xFF && i < n) payload[o++] = 0;
  }
  if (o < 4) return HB_BAD; /* type, seq, crc */
  uint16_t crc = (uint16_t)payload[o - 2] | ((uint16_t)payload[o - 1] << 8);
  if (hb_crc16(payload, o - 2) != crc) return HB_BAD;
  *len = o - 2;
  return HB_FRAME;
}

int8_t hb_feed(hb_decoder *d, uint8_t byte, uint8_t *payload, uint8_t *len) {
  if (byte != 0) {
    if (d->n < sizeof d->raw) d->raw[d->n++] = byte;
    else d->overflow = 1;
    return HB_NONE;
  }
  int8_t r;
  if (d->overflow) r = HB_BAD;
  else if (d->n == 0) r = HB_NONE;
  else r = decode(d, payload, len);
  d->n = 0;
  d->overflow = 0;
  return r;
}
