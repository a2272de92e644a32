# The paper's handle on an NI X-series board (PCIe/PXIe: USB and C Series devices have no
# hardware-timed single point) through NI-DAQmx on Linux: the encoder on counter 0 (X4),
# the amplifier's current command on analog output 0, the board's sample clock pacing the
# loop. Needs NI's nidaqmx package and the NI-DAQmx driver (docs/hardware/nidaqmx.md).
# Values marked ASSUMED are not in the paper: measure or look them up for your device.

device:
  name: nidaqmx-x-series
  counts_per_m: 1.0e+6       # counts/m: 1 µm encoder in 4X quadrature (paper)
  force_per_amp: 4.0         # N/A: ASSUMED, as in quanser-q4.yaml
  current_limit: 1.0         # A: 4 N continuous (paper)

driver:
  kind: nidaqmx
  device: Dev1               # ASSUMED: the name NI MAX / `nidaqmx` gives the board
  counter: ctr0              # ASSUMED: the counter the encoder's A/B/Z are wired to
  analog_output: ao0         # ASSUMED
  amp_gain: 0.5              # A/V: ASSUMED (set on the amplifier)
  voltage_limit: 10.0        # V: X-series ±10 V outputs
  pacing: board              # hardware-timed single point on the board's sample clock
  watchdog: 0.01             # s: 0 V on the output after 10 missed ticks at 1 kHz
  max_late: 3                # missed sample clocks in a row before a fault

safety:
  workspace_min: -0.03       # m: ASSUMED, as in quanser-q4.yaml
  workspace_max: 0.11        # m: ASSUMED
  velocity_limit: 1.0        # m/s: ASSUMED
  max_jump: 0.001            # m in one tick: an encoder glitch

loop:
  rate_hz: 1000              # Hz: not the paper's 10 kHz; raise it only once measured on the board
