# A current amplifier on CAN: a CiA 402 drive in cyclic synchronous torque mode, 1 kHz.
# SYNC + RPDO + TPDO take 265 bit times per cycle at worst: 1 kHz loads a 1 Mbit/s bus
# 27 %, and 10 kHz cannot fit (265 %): hapticd refuses rates above 1884 Hz here
# (the 50 % max_bus_load, less the heartbeat).
# Bus, node and motor values are examples: set yours. The rest is the paper's
# simulation (sim.yaml), which at 1 kHz and one cycle of CAN delay is far more active
# than at 10 kHz: retune the wall for your device.
# Try it without hardware: `hapticd sim-drive can-amp --damping 20 --set
# driver.interface=...` in one shell, `hapticd run can-amp --realtime` with the same bus
# in another (docs/hardware/can-sim.md).

device:
  name: can-amp
  counts_per_m: 1.0e+6       # counts/m of the drive's position actual value 0x6064: set yours
  force_per_amp: 1.0         # N/A at the handle: set yours
  current_limit: 20.0        # A: also written to the drive as max torque 0x6072

driver:
  kind: can
  interface: socketcan       # any python-can interface: socketcan, pcan, kvaser, vector, ...
  channel: can0
  bitrate: 1000000           # bit/s
  fd: false                  # CAN FD PDOs (with bitrate switch to data_bitrate)
  data_bitrate: 0
  node_id: 1
  rated_current: 1.0         # A, 0x6075: the torque command is in ‰ of it (1 mA steps here)
  torque_constant: 0.04      # N·m/A: 0x6076 = rated torque = rated_current × this
  heartbeat_ms: 100          # the drive's heartbeat, 0x1017
  heartbeat_timeout: 0.35    # s without one: fault
  silent_cycles: 3           # cycles without a TPDO: fault
  max_error_frames: 0        # error frames tolerated per session
  max_bus_load: 0.5          # refuse loop rates that would load the bus more
  sdo_timeout: 0.5           # s, set-up only
  state_timeout: 1.0         # s per CiA 402 state at enable
  bus_state_poll: 100        # ticks between reads of bus.state

safety:                      # always on; any breach: zero torque, drive disabled, latched
  workspace_min: -0.05       # m from where the handle rests at the start: set yours
  workspace_max: 0.10        # m: set yours
  velocity_limit: 2.0        # m/s, from encoder counts
  max_jump: 0.005            # m in one 1 ms tick: far beyond any real motion

loop:
  rate_hz: 1000              # Hz

estimator:
  kind: levant
  alpha: 12.0
  lambda: 5.0
  output: u1

wall:
  stiffness: 10000.0
  damping: 10.0

passivity:
  enabled: true
  dv: 0.1

protocol:
  kind: wall_hit
  force: 2.0
  ramp: 0.0
  start_distance: 0.002
  duration: 1.0
  settle_band: 2.0e-5

log:
  dir: hapticd-logs
