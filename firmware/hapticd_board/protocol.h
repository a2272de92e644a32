/* hapticd board protocol, version 1: the one definition the firmware builds from.
 * The host side (drivers/serial_wire.py) mirrors every constant here; a test
 * reads this file and checks that the two agree. docs/hardware/serial.md describes it.
 *
 * Frame on the wire: COBS(payload) followed by one 0x00 delimiter. A receiver that
 * sees garbage drops bytes up to the next 0x00 and is back in step with the next
 * frame (both ends send a 0x00 before their first frame, BOOT and HELLO, so that what
 * a reset or a restart cut short ends there). payload = type u8 | seq u8 | body |
 * crc u16 (little-endian), where crc is CRC-16/CCITT-FALSE (poly 0x1021, init
 * 0xFFFF, no reflection, no final xor) over type, seq and body. seq counts the sender's own frames (mod 256), in each direction.
 * Pacing, chosen by the HELLO: host-paced (period 0), each CMD is answered by a STATE;
 * board-paced, the board sends a STATE every period on its own clock (the sample
 * instants are the board's crystal's, whatever the USB latency) and applies each CMD
 * as it comes.
 * All multi-byte fields are little-endian.
 */
#ifndef HAPTICD_PROTOCOL_H
#define HAPTICD_PROTOCOL_H

#define HB_PROTOCOL_VERSION 1
#define HB_MAX_PAYLOAD 40 /* bytes before COBS; every frame below is shorter */

/* host -> board */
#define HB_HELLO 0x01 /* body: version u8, watchdog u16 (units of 100 us), period u16
                         (us; 0: host-paced) -> IDENT */
#define HB_CMD 0x02   /* body: flags u8, duty i16 (-pwm_max..pwm_max); host-paced: answered
                         by a STATE at once; board-paced: the next STATE acks it */

/* board -> host */
#define HB_BOOT 0x80  /* body: version u8, reset cause u8 (MCUSR); sent once at start-up */
#define HB_IDENT 0x81 /* body: version u8, accepted u8, fw_major u8, fw_minor u8,
                         board char[12] (NUL-padded), sensor u8, counts_per_rev u32,
                         pwm_max u16, watchdog u16 (100 us units, as applied),
                         baud u32, period u16 (us, as applied: a whole number of
                         HB_TICK_US; 0: host-paced) */
#define HB_STATE 0x82 /* body: ack u8 (seq of the last CMD received), status u8,
                         bad_frames u8 (count mod 256), position i32 (counts), duty i16
                         (as applied) */

#define HB_HELLO_LEN 5
#define HB_CMD_LEN 3
#define HB_BOOT_LEN 2
#define HB_IDENT_LEN 31
#define HB_STATE_LEN 9
#define HB_BOARD_NAME_LEN 12

/* CMD flags */
#define HB_CMD_ENABLE 0x01 /* drive the motor; clear: PWM 0 and the watchdog disarmed */

/* STATE status bits */
#define HB_ST_SESSION 0x01  /* a HELLO was accepted since start-up */
#define HB_ST_ENABLED 0x02  /* the last CMD enabled the motor and nothing tripped */
#define HB_ST_WATCHDOG 0x04 /* latched: no valid CMD for the watchdog time; PWM 0 */
#define HB_ST_STORM 0x08    /* latched: a framing-error storm; PWM 0 */
#define HB_ST_SENSOR 0x10   /* the sensor reported an error (SPI) */

/* sensor kinds (IDENT) */
#define HB_SENSOR_MR_FLIP 1 /* magnetoresistive sensor on an analog pin, flip counting */
#define HB_SENSOR_SPI14 2   /* 14-bit magnetic angle sensor on SPI, turns counted */

/* On-board safety. A framing error (bad COBS, bad CRC, a wrong length, an unknown
 * type, a frame too long) adds one to a leaky bucket that loses one every
 * HB_STORM_LEAK_MS; HB_STORM_LIMIT in the bucket is a storm: PWM 0, latched. */
#define HB_STORM_LIMIT 8
#define HB_STORM_LEAK_MS 10
/* The watchdog trips between its time and two HB_TICK_US later, after the last valid
 * CMD (the board's clock counts whole ticks). */
#define HB_WATCHDOG_MIN 5      /* 0.5 ms: the shortest watchdog a HELLO may ask for */
#define HB_WATCHDOG_MAX 10000  /* 1 s */
#define HB_TICK_US 250         /* the board's clock: the watchdog's resolution */
#define HB_PERIOD_MAX 60000    /* us: the longest board-paced period */

#endif
