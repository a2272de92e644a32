# The paper's hardware as a simulated plant (Chawda & O'Malley 2012, section 4): a 1-DOF
# linear handle on a ball slider (Del-Tron S2-6), a Faulhaber 3557K024C DC motor behind an
# Advanced Motion Controls PWM amplifier in current mode, a Quanser Q4 at 10 kHz, a
# Renishaw RGH24X 1 µm encoder; 4 N continuous, 0.15 m workspace, "bandwidth 30 Hz".
# The paper's experimental gains α = 13000, λ = 50. `hapticd run paper-hardware-sim`.
# PAPER: the value is in the paper. ASSUMED: it is not; where ours comes from is given.
# The motor figures (kM, friction torque, rotor inertia) are 3557K024C-class values
# recalled, not copied from the datasheet here: check them against yours.
# Figures and what this model does and does not reproduce: docs/method/device-model.md;
# the search of the unknowns for both halves of Figs. 6-7: docs/method/paper-hardware.md.

device:
  name: paper-hw-sim
  counts_per_m: 1.0e+6       # counts/m: PAPER, 1 µm (RGH24X)
  force_per_amp: 4.0         # N/A: ASSUMED, as quanser-q4.yaml: kM ≈ 40 mNm/A (3557K024C
                             #   datasheet class) over a 10 mm capstan radius
  current_limit: 1.0         # A: PAPER's 4 N continuous force (4 N / force_per_amp)

driver:
  kind: sim
  mass: 0.3                  # kg: ASSUMED: handle, carriage and slider (~0.28 kg) plus the
                             #   rotor's reflected inertia (~22 g·cm² / (10 mm)² ≈ 0.02 kg)
  damping: 56.5              # N·s/m: ASSUMED: the PAPER's 30 Hz device bandwidth read as the
                             #   mechanical corner B/M = 2π·30 Hz (docs/method/device-model.md has the
                             #   other reading, a 30 Hz lag in the force path)
  max_current: 1.0           # A: ASSUMED, the amplifier's limit set at the 4 N continuous force
  coulomb: 0.2               # N: ASSUMED: the 3557K's friction torque (~1.5 mNm, datasheet
                             #   class) over 10 mm, plus the ball slider's rolling friction
  stiction: 0.25             # N: ASSUMED, 25 % above Coulomb (brush DC motor + preloaded slider)
  stiction_band: 1.0e-3      # m/s: ASSUMED; above (F_c/M)·T_s = 7e-5 m/s, so no chatter at rest
  amp_bandwidth: 2000.0      # Hz: ASSUMED: current-loop bandwidth typical of AMC brush PWM
                             #   amplifiers in current mode (a few kHz)
  delay: 1                   # samples: ASSUMED: QUARC reads the encoder at the start of a
                             #   tick and writes the DAC at its end: one 0.1 ms sample
  noise: 0.0                 # m: ASSUMED none: the RGH24X's jitter is below one count
  noise_seed: 0

safety:
  workspace_min: -0.03       # m: ASSUMED start ~30 mm from one end of the PAPER's 0.15 m travel
  workspace_max: 0.11        # m: ASSUMED, 10 mm short of the other end
  velocity_limit: 1.0        # m/s: ASSUMED for a 30 Hz, 4 N handle
  max_jump: 0.001            # m in one 0.1 ms tick (10 m/s): an encoder glitch

loop:
  rate_hz: 10000             # Hz: PAPER (Q4 under QUARC)

estimator:
  kind: levant
  alpha: 13000.0             # m/s², α: PAPER, experiment
  lambda: 50.0               # λ: PAPER, experiment
  output: u1

wall:
  stiffness: 10000.0         # N/m: ASSUMED: the PAPER gives its simulation's K_e only
  damping: 10.0              # N·s/m: ASSUMED: likewise

passivity:
  enabled: true
  dv: 0.1                    # m/s, δv: ASSUMED (the paper does not give it). From 3 m/s
                             #   the PC-on run loses the oscillation (the search's nearest
                             #   point: docs/method/paper-hardware.md)

protocol:
  kind: wall_hit
  force: 2.0                 # N, f_h: ASSUMED, half the 4 N continuous force
  ramp: 0.0
  start_distance: 0.002      # m: ASSUMED, as in the simulation
  duration: 1.0              # s
  settle_band: 2.0e-5        # m

log:
  dir: hapticd-logs
