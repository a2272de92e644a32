# The Hapkit course's nonlinear friction: Coulomb friction (linear within a small speed band) plus a little viscous friction.
# Positions are in scene coordinates (m, positive away from the start, as x); the
# protocol puts the scene's first wall ahead at protocol.start_distance (its 0 there
# without one). `hapticd run hapkit-friction` renders it offline to the sim driver's hand, below,
# PC off then on; on a device, give your device's sections (docs: Hardware) and run
# an interactive session (docs: Tutorials, Scenes).

protocol:
  kind: interactive
  duration: 2.0
  start_distance: 0.0

scene:
  - {kind: friction, coulomb: 0.5, viscous: 1.0, band: 0.005}   # N, N·s/m, m/s

passivity:
  variant: ve

driver:                      # the sim driver's hand presses in and lets go (offline runs)
  kind: sim
  hand_mass: 0.3             # kg
  hand_damping: 3.0          # N·s/m
  hand_stiffness: 300.0      # N/m, towards the set point
  hand_at: 0.1               # s: the set point starts moving
  hand_hold: 0.5             # s at the target
  hand_target: 0.01
  hand_speed: 0.05
