#include <Arduino.h>
#include "protocol.h"
#include "sensor.h"

#ifndef SENSOR_SPI
/* MR sensor on A2: the ADC free of blocking (a conversion started, read when done,
 * ~104 us at ADC clock 125 kHz); each sample unwraps the sensor's period. */
static int16_t last_raw = -1;
static int32_t flips = 0;
static int32_t position = 0;

void sensor_begin(void) {
  ADMUX = _BV(REFS0) | 2;                                     /* AVcc reference, ADC2 */
  ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0); /* 16 MHz/128 */
  ADCSRA |= _BV(ADSC);
}

void sensor_update(void) {
  if (ADCSRA & _BV(ADSC)) return; /* converting */
  int16_t raw = ADC;
  ADCSRA |= _BV(ADSC);
  if (last_raw >= 0) {
    int16_t diff = raw - last_raw;
    if (diff < -MR_FLIP_THRESHOLD) flips++; /* wrapped over the top going forward */
    else if (diff > MR_FLIP_THRESHOLD) flips--;
  }
  last_raw = raw;
  position = (int32_t)raw + flips * (int32_t)MR_SPAN;
}

int32_t sensor_position(void) { return position; }
uint8_t sensor_error(void) { return 0; }
uint8_t sensor_kind(void) { return HB_SENSOR_MR_FLIP; }
uint32_t sensor_counts_per_rev(void) { return 2UL * MR_SPAN; }

#else
/* 14-bit angle sensor on SPI (AS5048A / AS5047-style: 16-bit frames, SPI mode 1,
 * a read of 0x3FFF returns the angle; bit 14 flags an error), chip select on pin 10.
 * Turns are counted from the jumps across 0. */
#include <SPI.h>
#ifndef SPI_CS_PIN
#define SPI_CS_PIN 10
#endif
static uint16_t last_angle = 0xFFFF;
static int32_t turns = 0;
static int32_t position = 0;
static uint8_t error = 0;

void sensor_begin(void) {
  pinMode(SPI_CS_PIN, OUTPUT);
  digitalWrite(SPI_CS_PIN, HIGH);
  SPI.begin();
}

static uint16_t transfer16(uint16_t word) {
  SPI.beginTransaction(SPISettings(1000000, MSBFIRST, SPI_MODE1));
  digitalWrite(SPI_CS_PIN, LOW);
  uint16_t r = SPI.transfer16(word);
  digitalWrite(SPI_CS_PIN, HIGH);
  SPI.endTransaction();
  return r;
}

void sensor_update(void) {
  uint16_t r = transfer16(0xFFFF); /* read 0x3FFF with the parity and read bits set */
  error = (r & 0x4000) ? 1 : 0;
  if (error) return;
  uint16_t angle = r & 0x3FFF;
  if (last_angle != 0xFFFF) {
    int16_t diff = (int16_t)angle - (int16_t)last_angle;
    if (diff < -8192) turns++;
    else if (diff > 8192) turns--;
  }
  last_angle = angle;
  position = (int32_t)angle + turns * 16384L;
}

int32_t sensor_position(void) { return position; }
uint8_t sensor_error(void) { return error; }
uint8_t sensor_kind(void) { return HB_SENSOR_SPI14; }
uint32_t sensor_counts_per_rev(void) { return 16384UL; }
#endif
