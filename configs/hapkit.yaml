# Stanford's Hapkit 3.0 (a 1-DOF haptic paddle) on its Arduino Uno-class board, flashed
# with hapticd's firmware (firmware/, `make upload`): PWM on pin 5, direction on pin 8,
# the MR sensor on A2 with flip counting. The loop runs here; the board is I/O with its
# own watchdog. docs/hardware/serial.md: flash, wire, find the port, check signs, run.
# Sources: [H] Stanford's Hapkit 3.0 sample firmware (Morimoto & Okamura; the rh, rs, rp,
# calibration and torque figures of its kinematics section); [L] a public Hapkit lab
# code listing (the motor's torque constant); [F] this repository's firmware (its
# build constants); ASSUMED: not from a source, measure yours.
# Kinematics: handle radius rh = 0.090 m, sector radius rs = 0.073152 m, motor pulley
# radius rp = 0.004191 m [H]: handle force = motor torque * rs / (rp * rh) = 193.94/m.

device:
  name: hapkit
  counts_per_m: 59510.0      # counts/m: 1928 counts per pulley turn [F: 2 x MR_SPAN 964]
                             # x rs / (2 pi rp rh) = 0.0107 deg of sector a count, as
                             # [H]'s calibration (ts = -0.0107 updatedPos + 4.95); builds
                             # vary 0.0107-0.0122: check yours (docs: check signs)
  force_per_amp: 3.549       # N/A: kt 0.0183 N·m/A [L] x 193.94/m [H]
  current_limit: 1.0         # A: 3.5 N at the handle, ASSUMED (100 % duty is 1.64 A)

driver:
  kind: serial
  port: /dev/ttyACM0         # an Uno's USB port (a CH340/FTDI clone: /dev/ttyUSB0)
  baud: 1000000              # bit/s: the firmware's BAUD [F]
  full_duty_current: 1.64    # A at 100 % duty: 0.03 N·m at full duty [H: duty =
                             # sqrt(|Tp| / 0.03)] / kt 0.0183 N·m/A [L]
  sensor_sign: 1             # ASSUMED: [H] counts down as the sector angle grows; flip if
                             # x counts down towards the wall
  output_sign: 1             # ASSUMED: flip if a positive duty pushes away from the wall
  watchdog: 0.005            # s: PWM 0 after 5 periods without a command
  max_missed: 3              # ticks without a STATE: a fault
  open_timeout: 3.0          # s: the Uno resets when the port opens (boot-loader ~1-2 s)
  counts_per_rev: 1928       # the board must report this [F: MR build]
  board: hapkit3-mr          # [F]

safety:
  workspace_min: -0.03       # m from where the handle rests at the start: ASSUMED (the
  workspace_max: 0.03        # m  sector swings about +-25 deg, +-40 mm at the handle)
  velocity_limit: 1.0        # m/s: ASSUMED
  max_jump: 0.005            # m in one tick: a sensor glitch (a missed flip is ~17 mm)

loop:
  rate_hz: 1000              # Hz: what a 1 Mbit/s link carries with room (see the docs)

estimator:
  kind: levant
  alpha: 12.0                # m/s², α: the paper's simulation value, ASSUMED for a Hapkit
  lambda: 5.0                # λ: likewise. (Its hardware 13000, 50 chatter by α·T at 1 kHz:
                             # E -477 J on a simulated paddle.) Tune them: hapticd tune
  output: u1

wall:
  stiffness: 1000.0          # N/m: ASSUMED (a firm Hapkit wall; the paper's 10 kN/m is
  damping: 1.0               # N·s/m  for a stiffer, heavier device at 10 kHz)

passivity:
  enabled: true
  dv: 0.1                    # m/s, δv: ASSUMED

protocol:
  kind: wall_hit
  force: 1.0                 # N, f_h: ASSUMED, well inside 3.5 N
  ramp: 0.0
  start_distance: 0.005      # m: ASSUMED
  duration: 1.0
  settle_band: 1.0e-4        # m: a few sensor counts (17 µm each)

log:
  dir: hapticd-logs
