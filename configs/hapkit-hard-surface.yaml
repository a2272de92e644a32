# The Hapkit course's hard surface: a stiff wall, the kind an estimator's lag makes active and the ΔP-PC keeps passive.
# Positions are in scene coordinates (m, positive away from the start, as x); the
# protocol puts the scene's first wall ahead at protocol.start_distance (its 0 there
# without one). `hapticd run hapkit-hard-surface` renders it offline to the sim driver's hand, below,
# PC off then on; on a device, give your device's sections (docs: Hardware) and run
# an interactive session (docs: Tutorials, Scenes).

protocol:
  kind: interactive
  duration: 2.0
  start_distance: 0.005

scene:
  - {kind: wall, stiffness: 20000.0, damping: 10.0}

passivity:
  variant: ve

driver:                      # the sim driver's hand presses in and lets go (offline runs)
  kind: sim
  hand_mass: 0.3             # kg
  hand_damping: 3.0          # N·s/m
  hand_stiffness: 300.0      # N/m, towards the set point
  hand_at: 0.1               # s: the set point starts moving
  hand_speed: 0.02           # m/s
  hand_hold: 0.5             # s at the target
  hand_target: 0.009
