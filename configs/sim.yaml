# The paper's simulation (Chawda & O'Malley 2012, section 3): a simulated 1-DOF handle
# hitting a virtual wall under a constant push, at 10 kHz.
# Every key is optional; leaving one out gives the value shown here, except where a
# comment says "default: X" (the built-in default, for a real device, is X).
# Numbers have finite ranges (`hapticd config` refuses others; docs/reference/configuration.md
# lists every key with its range).
# `hapticd run` with no arguments runs this file, with the PC off and then on.

device:
  name: sim
  counts_per_m: 1.0e+6       # counts/m: a 1 µm encoder, like the paper's Renishaw RGH24X
  force_per_amp: 1.0         # N/A: the simulated motor's force constant
  current_limit: 20.0        # A: largest command ever sent (20 N here)

driver:
  kind: sim
  mass: 0.1                  # kg, M_HI (paper)
  damping: 0.5               # N·s/m, B_HI (paper)
  max_current: 20.0          # A: the simulated amplifier saturates here

safety:                      # a simulation has no end stops: limits wide enough for an
                             # unstable wall hit (1 kHz, PC off), which flings the handle
                             # tens of mm and several m/s
  workspace_min: -1.0        # m from the start position; default: -0.05
  workspace_max: 1.0         # m; default: 0.1
  velocity_limit: 20.0       # m/s, from encoder counts; default: 2.0
  max_jump: 0.05             # m: a larger encoder change in one tick is a fault; default: 0.002

loop:
  rate_hz: 10000             # Hz (paper)

estimator:
  kind: levant               # levant | fdm | implicit | fdm_lowpass | hgo (docs/method/estimators.md)
  alpha: 12.0                # m/s², α (paper); levant and implicit
  lambda: 5.0                # λ (paper); levant and implicit
  output: u1                 # v_e = u1 (eq. 5's state) or u (eq. 4); levant and implicit
  cutoff_hz: 200.0           # Hz: fdm_lowpass's first-order low-pass cut-off
  epsilon: 0.0005            # s: hgo's ε, both observer poles at -1/ε

wall:
  stiffness: 10000.0         # N/m, K_e (paper)
  damping: 10.0              # N·s/m, B_e (paper)

passivity:
  enabled: true              # `hapticd run --pc off|on|both` overrides this
  dv: 0.1                    # m/s, δv: bound on the velocity correction (ours)
  variant: paper             # paper (eq. 8-13) | ve (correction from v_e's energy error)

protocol:
  kind: wall_hit
  force: 2.0                 # N, f_h: constant push towards the wall (ours)
  ramp: 0.0                  # s to ramp f_h up (0: a step, as in the paper)
  start_distance: 0.002      # m between the handle at rest and the wall (ours)
  duration: 1.0              # s per run
  settle_band: 2.0e-5        # m: settled = in contact, within this of f_h/K_e deep

log:
  dir: hapticd-logs          # relative to the current directory
  batch: 100                 # samples per MCAP message
  compression: zstd          # zstd | lz4 | none
  flush_interval: 0.1        # s of wall time between chunk flushes (crash safety)
  state_rate: 1000           # Hz on /hapticd/state: one message per sample, scalar fields
                             # (Foxglove's Plot, State Transitions); /hapticd/samples has every tick

# Only with `hapticd run --realtime`: how the loop is paced and its process set up. Each
# set-up step is optional; one that is not allowed (not root, no limits) is a warning.
realtime:
  priority: 50               # SCHED_FIFO priority 1-99 (ros2_control's 50); 0: SCHED_OTHER
  mlock: true                # mlockall: no page faults in the loop (~110 MB locked)
  affinity: true             # pin the loop to `cpu`, the logger to the other CPUs
  cpu: -1                    # CPU for the loop; -1: the last one this process may use
  timer_slack: true          # prctl(PR_SET_TIMERSLACK, 1 ns)
  dma_latency: true          # hold /dev/cpu_dma_latency at 0 µs (no deep idle states)
  gc_freeze: true            # gc.freeze() + gc.disable() once started
  wait: hybrid               # hybrid (sleep, then spin) | sleep | spin (refused if priority > 0)
  sleep: clock_nanosleep     # clock_nanosleep (absolute CLOCK_MONOTONIC) | time_sleep
  guard_us: 50.0             # µs: spin this long before each deadline
  late_periods: 1.0          # a tick is late when it starts >= this many periods late
  overrun_lateness_ms: 50.0  # ms: a tick this late -> safe state, fault; 0: off
  overrun_late_ticks: 100    # this many ticks in a row late or after missed periods -> fault; 0: off
  ring_seconds: 2.0          # s of samples the shared-memory ring holds for the logger
  ring_batch: 10             # samples the loop hands to the ring at a time
  logger_stall: 10.0         # s: the logger takes nothing from the full ring this long -> fault

daemon:                      # `hapticd serve` only
  socket: /run/hapticd/{device}.sock   # control socket, mode 0660
  allowed_users: []          # besides root and the daemon's own user
  allowed_groups: []         # e.g. [hapticd]
  socket_group: ""           # group owning the socket file ("" = the daemon's group)
  watchdog: 0.5              # s: the loop's heartbeat must move this often, or: stalled

live:                        # the live view in Foxglove (WebSocket), served by the logger process
  enabled: true              # in `hapticd serve` sessions; `hapticd run --realtime` only with --live
  host: 127.0.0.1            # loopback; 0.0.0.0 lets other machines watch (no authentication)
  port: 8765                 # Foxglove's default; 0: any free port
  rate: 200                  # Hz of /hapticd/state sent live
