# A device to bring up, simulated: a sim plant hapticd knows nothing of until
# `hapticd bringup` fits it (mass, friction, an amplifier's lag and a sample of delay),
# and a hand (the sim driver's hand model) that stands in for the person in step 1:
# it pushes the handle 30 mm towards the wall and back, and lets go when asked.
# `hapticd bringup new-device`, then `hapticd tune` on the model it writes
# (docs: Tutorials, From a new device to a tuned session).

device:
  name: new-device
  counts_per_m: 2.0e+5       # counts/m: a 5 µm encoder
  force_per_amp: 2.0         # N/A
  current_limit: 5.0         # A

driver:
  kind: sim
  mass: 0.25                 # kg: what bringup's step 3 should find
  damping: 2.0               # N·s/m
  coulomb: 0.05              # N
  amp_bandwidth: 3000.0      # Hz: the amplifier's lag (fitted as part of the delay)
  delay: 1                   # samples
  hand_mass: 0.2             # kg: the person's hand, for step 1 only
  hand_damping: 4.0          # N·s/m
  hand_stiffness: 400.0      # N/m
  hand_target: 0.03          # m: pushes the handle 30 mm towards the wall ...
  hand_speed: 0.06           # m/s
  hand_at: 0.6               # s
  hand_hold: 0.3             # s: ... and back

safety:
  workspace_min: -0.1        # m
  workspace_max: 0.1         # m
  velocity_limit: 5.0        # m/s
  max_jump: 0.01             # m in one tick

loop:
  rate_hz: 2000              # Hz

wall:
  stiffness: 3000.0          # N/m
  damping: 3.0               # N·s/m

protocol:
  duration: 0.4              # s per run (tune's points too)
  # N·s: the in-contact test's kick (not the wall hit's: `hapticd tune` runs in_contact,
  # and bringup copies this section into the model it writes). ~40 mm/s on this 0.25 kg
  # handle, ~20 counts of motion through its 0.05 N friction; the default 1 mN·s moves
  # it less than a count, so each point comes out "at rest" and the Z-width map measures
  # the encoder, not the loop (tests/test_tune.py).
  kick: 0.01
