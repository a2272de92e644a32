# hapticd's reference firmware and its board harness.
#   make            build the firmware (hapticd_board/build-uno/hapticd_board.hex)
#   make upload     build and flash it to the board on ARDUINO_PORT (/dev/ttyACM0)
#   make spi        the same for a 14-bit SPI angle sensor instead of the MR sensor
#   make sim        build the simavr board harness (sim/paddle_sim)
# Debian/Ubuntu: apt-get install gcc-avr avr-libc arduino-core-avr arduino-mk avrdude
# (and simavr libsimavr-dev for the harness).
all:
	$(MAKE) -C hapticd_board
upload:
	$(MAKE) -C hapticd_board upload
spi:
	$(MAKE) -C hapticd_board SENSOR=spi OBJDIR=build-uno-spi
spi-upload:
	$(MAKE) -C hapticd_board SENSOR=spi OBJDIR=build-uno-spi upload
sim:
	$(MAKE) -C sim
clean:
	rm -rf hapticd_board/build-uno hapticd_board/build-uno-spi sim/paddle_sim
.PHONY: all upload spi spi-upload sim clean
