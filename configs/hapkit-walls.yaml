# The Hapkit course's walls on either side: a wall 5 mm ahead of the start and one 5 mm behind it.
# Positions are in scene coordinates (m, positive away from the start, as x); the
# protocol puts the scene's first wall ahead at protocol.start_distance (its 0 there
# without one). `hapticd run hapkit-walls` renders it offline to the sim driver's hand, below,
# PC off then on; on a device, give your device's sections (docs: Hardware) and run
# an interactive session (docs: Tutorials, Scenes).

protocol:
  kind: interactive
  duration: 2.0              # s (a daemon session: 0, until stopped)
  start_distance: 0.005      # m: the first wall ahead, 5 mm ahead of the start

scene:
  - {kind: wall, stiffness: 2000.0, damping: 2.0}                                # ahead
  - {kind: wall, side: behind, position: -0.010, stiffness: 2000.0, damping: 2.0}  # 5 mm behind the start

passivity:
  variant: ve                # no period-two mode (docs: Estimators and PC variants)

driver:                      # the sim driver's hand presses in and lets go (offline runs)
  kind: sim
  hand_mass: 0.3             # kg
  hand_damping: 3.0          # N·s/m
  hand_stiffness: 300.0      # N/m, towards the set point
  hand_at: 0.1               # s: the set point starts moving
  hand_speed: 0.02           # m/s
  hand_hold: 0.5             # s at the target
  hand_target: 0.008         # m: 3 mm into the wall ahead
