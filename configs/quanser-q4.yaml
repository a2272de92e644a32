# The paper's hardware (Chawda & O'Malley 2012, section 4): a 1-DOF linear handle on a
# ball slider, a Faulhaber 3557K024C DC motor behind an Advanced Motion Controls PWM
# amplifier in current mode, commanded by a Quanser Q4 board's analog output; a Renishaw
# RGH24X encoder on the board's encoder input; 10 kHz; 4 N continuous, 0.15 m workspace.
# Values marked ASSUMED are not in the paper: measure or look them up for your device.
# Needs Quanser's HIL API (the Quanser SDK / QUARC; docs/hardware/quanser.md), and no
# OS + SDK combination runs the real-time loop with a Q4 today (same page).

device:
  name: quanser-q4
  counts_per_m: 1.0e+6       # counts/m: RGH24X, 1 µm resolution in 4X quadrature (paper: micrometre encoder)
  force_per_amp: 4.0         # N/A through the transmission: ASSUMED (kt 3557K024C over the drive radius)
  current_limit: 1.0         # A: 4 N, the paper's maximum continuous force (4 N / force_per_amp)

driver:
  kind: quanser
  board: q4                  # paper
  identifier: "0"            # the first Q4 in the machine
  encoder_channel: 0         # ASSUMED
  analog_channel: 0          # ASSUMED
  amp_gain: 0.5              # A/V, amplifier transconductance: ASSUMED (set on the AMC amplifier)
  voltage_limit: 10.0        # V: the Q4's ±10 V analog outputs (1 A needs 2 V here)
  encoder_sign: 1            # ASSUMED: flip to -1 if x counts down towards the wall
  output_sign: 1             # ASSUMED: flip to -1 if a positive voltage pushes away from it
  pacing: board              # the Q4's hardware clock paces the loop, as QUARC did
  clock: 0                   # HARDWARE_CLOCK_0
  watchdog: 0.01             # s: the board drops to 0 V after 100 missed ticks
  card_options: ""

safety:                      # always on; any breach: 0 V out, watchdog stopped, latched
  workspace_min: -0.03       # m: ASSUMED start ~30 mm from one end of the 0.15 m travel (paper)
  workspace_max: 0.11        # m: ASSUMED, 10 mm short of the other end
  velocity_limit: 1.0        # m/s: ASSUMED for a 30 Hz, 4 N handle
  max_jump: 0.001            # m in one 0.1 ms tick (10 m/s): an encoder glitch

loop:
  rate_hz: 10000             # Hz (paper)

estimator:
  kind: levant
  alpha: 13000.0             # m/s², α (paper, experiment)
  lambda: 50.0               # λ (paper, experiment)
  output: u1

wall:
  stiffness: 10000.0         # N/m: ASSUMED (the paper gives its simulation's K_e only)
  damping: 10.0              # N·s/m: ASSUMED (likewise)

passivity:
  enabled: true
  dv: 0.1                    # m/s, δv: ASSUMED (the paper does not give it)

protocol:
  kind: wall_hit
  force: 2.0                 # N, f_h: ASSUMED, below the 4 N continuous force
  ramp: 0.0
  start_distance: 0.002      # m: ASSUMED; keep the handle inside the 0.15 m workspace (paper)
  duration: 1.0
  settle_band: 2.0e-5

log:
  dir: hapticd-logs
