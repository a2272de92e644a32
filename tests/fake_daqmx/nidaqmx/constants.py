"""Enums of ``nidaqmx.constants`` used by hapticd, with NI's values."""

from enum import Enum


class AcquisitionType(Enum):
    FINITE = 10178
    CONTINUOUS = 10123
    HW_TIMED_SINGLE_POINT = 12522


class Edge(Enum):
    RISING = 10280
    FALLING = 10171


class EncoderType(Enum):
    X_1 = 10090
    X_2 = 10091
    X_4 = 10092
    TWO_PULSE_COUNTING = 10313


class EncoderZIndexPhase(Enum):
    AHIGH_BHIGH = 10040
    AHIGH_BLOW = 10041
    ALOW_BHIGH = 10042
    ALOW_BLOW = 10043


class LengthUnits(Enum):
    METERS = 10219
    INCHES = 10379
    FROM_CUSTOM_SCALE = 10065
    TICKS = 10304


class VoltageUnits(Enum):
    VOLTS = 10348
    FROM_CUSTOM_SCALE = 10065


class WatchdogAOExpirState(Enum):
    VOLTAGE = 10322
    CURRENT = 10134
    NO_CHANGE = 10160


class WDTTaskAction(Enum):
    RESET_TIMER = 0
    CLEAR_EXPIRATION = 1


WAIT_INFINITELY = -1.0
