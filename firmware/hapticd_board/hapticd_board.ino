/* hapticd reference firmware: an Arduino Uno-class board as hapticd's I/O device.
 *
 * The control loop runs in hapticd on the host; this board only answers: each CMD sets
 * the motor's PWM duty and direction and is answered by one STATE (the sensor's
 * position, the safety status). The wire protocol is protocol.h; docs/hardware/serial.md
 * describes it and the wiring.
 *
 * Hapkit board pin-out: PWM on pin 5 (timer 0, OC0B, at 62.5 kHz), direction on pin 8
 * (HIGH: positive duty), MR sensor on A2 (flip counting); with -DSENSOR_SPI a 14-bit
 * angle sensor on SPI (CS pin 10) instead.
 *
 * Safety on the board, whatever the host does: PWM 0 from reset until a HELLO is
 * accepted and a CMD enables the motor; PWM 0 (latched until the next HELLO) when no
 * valid CMD arrives for the watchdog time the HELLO asked for, and on a framing-error
 * storm (protocol.h); the AVR's own watchdog resets a hung firmware (all pins inputs).
 */
#include <avr/sleep.h>
#include <avr/wdt.h>
#include "frame.h"
#include "protocol.h"
#include "sensor.h"

#ifndef BAUD
#define BAUD 1000000UL /* 16 MHz / (8 x 2), exact with U2X */
#endif
#ifndef BOARD_NAME
#ifdef SENSOR_SPI
#define BOARD_NAME "hapkit3-spi"
#else
#define BOARD_NAME "hapkit3-mr"
#endif
#endif
#define FW_MAJOR 1
#define FW_MINOR 0

const uint8_t PWM_PIN = 5;
const uint8_t DIR_PIN = 8;
const int16_t PWM_MAX = 255;

static volatile uint16_t ticks; /* HB_TICK_US each, from timer 2 */
ISR(TIMER2_COMPA_vect) { ticks++; }
EMPTY_INTERRUPT(ADC_vect); /* a conversion done: wakes the loop */

static uint16_t now_ticks(void) {
  uint8_t s = SREG;
  cli();
  uint16_t t = ticks;
  SREG = s;
  return t;
}

static hb_decoder decoder;
static uint8_t rx[HB_WIRE_MAX], tx[HB_WIRE_MAX], out[HB_WIRE_MAX];
static uint8_t seq, status, bad_frames, storm_bucket, reset_cause;
static uint16_t watchdog_ticks = 20, last_cmd, last_leak;
static uint16_t period_ticks, last_sample; /* board-paced: a STATE every period */
static uint8_t last_ack;
static bool reply_due; /* host-paced: a STATE owed for the last CMD (the newest only) */
static int16_t duty;

static void motor(int16_t d) {
  if (d > PWM_MAX) d = PWM_MAX;
  if (d < -PWM_MAX) d = -PWM_MAX;
  duty = d;
  digitalWrite(DIR_PIN, d >= 0 ? HIGH : LOW);
  analogWrite(PWM_PIN, d >= 0 ? d : -d); /* 0: the pin held LOW, no PWM */
}

static void send_state(uint8_t ack);

static void trip(uint8_t why) {
  motor(0);
  status = (status & ~HB_ST_ENABLED) | why;
  if (period_ticks) send_state(last_ack); /* board-paced: said at once, then silence */
}

static void send(uint8_t type, const uint8_t *body, uint8_t n) {
  /* never wait for the UART: a frame that does not fit whole is not sent (the host
   * counts a missed STATE), so the loop goes on draining what comes in */
  if (Serial.availableForWrite() < (int)(n + 6)) return;
  tx[0] = type;
  tx[1] = seq++;
  for (uint8_t i = 0; i < n; i++) tx[2 + i] = body[i];
  uint8_t len = hb_encode(tx, 2 + n, out);
  Serial.write(out, len);
}

static void put16(uint8_t *p, uint16_t v) { p[0] = v; p[1] = v >> 8; }
static void put32(uint8_t *p, uint32_t v) { put16(p, v); put16(p + 2, v >> 16); }

static void send_ident(uint8_t accepted) {
  uint8_t b[HB_IDENT_LEN] = {0};
  b[0] = HB_PROTOCOL_VERSION;
  b[1] = accepted;
  b[2] = FW_MAJOR;
  b[3] = FW_MINOR;
  const char *name = BOARD_NAME;
  for (uint8_t i = 0; i < HB_BOARD_NAME_LEN && name[i]; i++) b[4 + i] = name[i];
  b[16] = sensor_kind();
  put32(b + 17, sensor_counts_per_rev());
  put16(b + 21, PWM_MAX);
  put16(b + 23, (uint16_t)((uint32_t)watchdog_ticks * HB_TICK_US / 100));
  put32(b + 25, BAUD);
  put16(b + 29, period_ticks * HB_TICK_US);
  send(HB_IDENT, b, HB_IDENT_LEN);
}

static void send_state(uint8_t ack) {
  uint8_t b[HB_STATE_LEN];
  b[0] = ack;
  b[1] = status | (sensor_error() ? HB_ST_SENSOR : 0);
  b[2] = bad_frames;
  put32(b + 3, (uint32_t)sensor_position());
  put16(b + 7, (uint16_t)duty);
  send(HB_STATE, b, HB_STATE_LEN);
}

static void bad_frame(void) {
  bad_frames++;
  if (++storm_bucket >= HB_STORM_LIMIT) {
    storm_bucket = HB_STORM_LIMIT;
    trip(HB_ST_STORM);
  }
}

static void on_frame(uint8_t len) {
  uint8_t type = rx[0], host_seq = rx[1];
  const uint8_t *body = rx + 2;
  if (type == HB_HELLO && len >= 3 && body[0] != HB_PROTOCOL_VERSION) {
    motor(0); /* another version's HELLO: refused, whatever its length */
    status &= ~(HB_ST_SESSION | HB_ST_ENABLED);
    period_ticks = 0;
    send_ident(0);
  } else if (type == HB_HELLO && len == 2 + HB_HELLO_LEN) {
    motor(0);
    uint16_t wd = body[1] | (uint16_t)body[2] << 8;
    if (wd < HB_WATCHDOG_MIN) wd = HB_WATCHDOG_MIN;
    if (wd > HB_WATCHDOG_MAX) wd = HB_WATCHDOG_MAX;
    watchdog_ticks = (uint16_t)(((uint32_t)wd * 100 + HB_TICK_US - 1) / HB_TICK_US);
    uint16_t period = body[3] | (uint16_t)body[4] << 8;
    if (period > HB_PERIOD_MAX) period = HB_PERIOD_MAX;
    period_ticks = (uint16_t)((period + HB_TICK_US / 2) / HB_TICK_US);
    if (period && !period_ticks) period_ticks = 1;
    last_sample = now_ticks();
    status = HB_ST_SESSION; /* latched trips cleared */
    storm_bucket = 0;
    send_ident(1);
  } else if (type == HB_CMD && len == 2 + HB_CMD_LEN) {
    last_cmd = now_ticks();
    last_ack = host_seq;
    bool latched = status & (HB_ST_WATCHDOG | HB_ST_STORM);
    if ((status & HB_ST_SESSION) && !latched && (body[0] & HB_CMD_ENABLE)) {
      if (!(status & HB_ST_ENABLED)) last_sample = now_ticks(); /* samples from now */
      status |= HB_ST_ENABLED;
      motor((int16_t)(body[1] | (uint16_t)body[2] << 8));
    } else {
      status &= ~HB_ST_ENABLED;
      motor(0);
    }
    /* host-paced: the newest CMD is answered once the input is drained (after a
     * burst, the stale ones are not); board-paced: the samples stream while the motor
     * is enabled, and a CMD that disables it is answered at once */
    if (!period_ticks) reply_due = true;
    else if (!(status & HB_ST_ENABLED)) send_state(host_seq);
  } else {
    bad_frame(); /* a valid CRC but a type or length this version does not know */
  }
}

void setup() {
  reset_cause = MCUSR;
  MCUSR = 0;
  wdt_disable();
  pinMode(PWM_PIN, OUTPUT);
  pinMode(DIR_PIN, OUTPUT);
  digitalWrite(PWM_PIN, LOW);
  digitalWrite(DIR_PIN, LOW);
  /* timer 0: fast PWM without a prescaler (62.5 kHz, above hearing), and its overflow
   * interrupt off: millis()/delay() are not used here */
  TCCR0B = (TCCR0B & 0xF8) | 0x01;
  TIMSK0 &= ~_BV(TOIE0);
  /* timer 2: CTC at 4 kHz, the board's clock */
  TCCR2A = _BV(WGM21);
  TCCR2B = _BV(CS21) | _BV(CS20); /* 16 MHz / 32 */
  OCR2A = (uint8_t)(F_CPU / 32 / (1000000UL / HB_TICK_US) - 1);
  TIMSK2 = _BV(OCIE2A);
  sensor_begin();
  Serial.begin(BAUD);
  Serial.write((uint8_t)0); /* ends whatever a reset cut short at the host: BOOT whole */
  uint8_t b[HB_BOOT_LEN] = {HB_PROTOCOL_VERSION, reset_cause};
  send(HB_BOOT, b, HB_BOOT_LEN);
  wdt_enable(WDTO_120MS);
}

/* board-paced: a STATE on each period of the board's clock */
static void sample_due(void) {
  if (period_ticks && (status & HB_ST_ENABLED) &&
      (uint16_t)(now_ticks() - last_sample) >= period_ticks) {
    last_sample += period_ticks; /* on the board's clock, never drifting */
    sensor_update();
    send_state(last_ack);
  }
}

void loop() {
  wdt_reset();
  sensor_update();
  while (Serial.available() > 0) {
    uint8_t len;
    int8_t r = hb_feed(&decoder, (uint8_t)Serial.read(), rx, &len);
    if (r == HB_FRAME) on_frame(len);
    else if (r == HB_BAD) bad_frame();
    sample_due(); /* a stream of bytes never holds a sample back */
  }
  if (reply_due) {
    reply_due = false;
    send_state(last_ack);
  }
  sample_due();
  uint16_t t = now_ticks();
  if ((status & HB_ST_ENABLED) && (uint16_t)(t - last_cmd) > watchdog_ticks)
    trip(HB_ST_WATCHDOG);
  if ((uint16_t)(t - last_leak) >= HB_STORM_LEAK_MS * 1000U / HB_TICK_US) {
    last_leak = t;
    if (storm_bucket) storm_bucket--;
  }
  /* idle until an interrupt (a byte, a conversion, the clock): sei then sleep is
   * atomic, so a byte that came in after the check still wakes the loop at once */
  cli();
  if (Serial.available() == 0 && (ADCSRA & _BV(ADSC))) {
    set_sleep_mode(SLEEP_MODE_IDLE);
    sleep_enable();
    sei();
    sleep_cpu();
    sleep_disable();
  }
  sei();
}
