/* The position sensor: the Hapkit board's MR sensor on A2 with flip counting (the
 * default), or a 14-bit SPI magnetic angle sensor (build with -DSENSOR_SPI). */
#ifndef HAPTICD_SENSOR_H
#define HAPTICD_SENSOR_H

#include <stdint.h>

#ifndef MR_SPAN
/* ADC counts of one MR sensor period (half a turn of the motor pulley: an AMR sensor's
 * output repeats every 180 degrees): what a flip adds. Hapkit 3.0 builds measure
 * 900-980 (the OFFSET of Stanford's Hapkit sample code); measure yours. */
#define MR_SPAN 964
#endif
#ifndef MR_FLIP_THRESHOLD
#define MR_FLIP_THRESHOLD 700 /* a jump larger than this between two samples is a flip
                                 (Hapkit sample code's flipThresh) */
#endif

void sensor_begin(void);
/* Poll: takes a new sample when one is ready; never waits. */
void sensor_update(void);
int32_t sensor_position(void); /* counts, continuous across flips / turns */
uint8_t sensor_error(void);    /* non-zero: the sensor reported an error */
uint8_t sensor_kind(void);     /* HB_SENSOR_* */
uint32_t sensor_counts_per_rev(void);

#endif
