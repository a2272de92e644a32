# A generic haptic paddle on an Arduino Uno-class board with hapticd's firmware
# (firmware/): a DC motor behind a PWM + direction motor driver, a position sensor the
# firmware reads (MR with flip counting, or a 14-bit SPI angle sensor: `make
# SENSOR=spi`). Every device figure here is a PLACEHOLDER: put your paddle's in
# (docs/hardware/serial.md says how to find each), then check signs before a wall hit.
# `hapticd run serial-paddle --set driver.port=/dev/ttyACM0`.

device:
  name: serial-paddle
  counts_per_m: 50000.0      # counts/m at the handle: PLACEHOLDER (counts per sensor turn
                             # x transmission / handle travel per turn)
  force_per_amp: 2.0         # N/A at the handle: PLACEHOLDER (kt x transmission ratio)
  current_limit: 0.5         # A: PLACEHOLDER, below full_duty_current

driver:
  kind: serial
  port: /dev/ttyACM0
  baud: 1000000              # bit/s: the firmware's BAUD
  full_duty_current: 1.0     # A at 100 % duty: PLACEHOLDER (supply V / winding R)
  sensor_sign: 1
  output_sign: 1
  watchdog: 0.005            # s
  max_missed: 3
  open_timeout: 3.0          # s
  counts_per_rev: 0          # 0: whatever the board reports
  board: ""                  # "": any board with this protocol

safety:
  workspace_min: -0.02       # m: PLACEHOLDER, inside your paddle's end stops
  workspace_max: 0.02        # m
  velocity_limit: 0.5        # m/s
  max_jump: 0.005            # m in one tick

loop:
  rate_hz: 1000              # Hz

estimator:
  kind: levant
  alpha: 12.0                # m/s², α (the paper's simulation value; its hardware
  lambda: 5.0                # λ    13000, 50 chatter at 1 kHz). Tune them: hapticd tune
  output: u1

wall:
  stiffness: 500.0           # N/m: gentle, for a first run
  damping: 0.5               # N·s/m

passivity:
  enabled: true
  dv: 0.1                    # m/s

protocol:
  kind: wall_hit
  force: 0.5                 # N
  ramp: 0.0
  start_distance: 0.005      # m
  duration: 1.0
  settle_band: 1.0e-4        # m

log:
  dir: hapticd-logs
