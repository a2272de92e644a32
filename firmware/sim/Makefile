# The board harness: the firmware on simavr (Debian: simavr libsimavr-dev), a simulated
# paddle, the UART on a pty. `make` builds paddle_sim into OUT (this directory).
OUT ?= .
CFLAGS ?= -O2 -g -Wall -Wextra
$(OUT)/paddle_sim: paddle_sim.c
	$(CC) $(CFLAGS) -o $@ $< -lsimavr -lm -lutil
clean:
	rm -f $(OUT)/paddle_sim
.PHONY: clean
