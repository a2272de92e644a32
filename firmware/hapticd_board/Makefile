# Builds with the Debian Arduino AVR core and arduino-mk (apt-get install gcc-avr
# avr-libc arduino-core-avr arduino-mk): `make`, `make upload`, `make SENSOR=spi`.
# The build goes to OBJDIR (build-uno here by default).
BOARD_TAG = uno
TARGET = hapticd_board
ARDUINO_DIR ?= /usr/share/arduino
ARDMK_DIR ?= /usr/share/arduino
AVR_TOOLS_DIR ?= /usr
ARDUINO_PORT ?= /dev/ttyACM0
MONITOR_BAUDRATE = 1000000
# avr-libc 2.0's float.h lacks DECIMAL_DIG, which the core's WString.cpp uses
CPPFLAGS += -DDECIMAL_DIG=17
# room for a burst of 28 commands after a USB hiccup (the core's default is 64 bytes)
CPPFLAGS += -DSERIAL_RX_BUFFER_SIZE=256 -DSERIAL_TX_BUFFER_SIZE=128
ifeq ($(SENSOR),spi)
CPPFLAGS += -DSENSOR_SPI
ARDUINO_LIBS = SPI
else
ARDUINO_LIBS =
endif
include $(ARDMK_DIR)/Arduino.mk
