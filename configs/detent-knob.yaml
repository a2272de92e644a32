# A detent knob: notches every 3 mm, a little friction and damping between them.
# Positions are in scene coordinates (m, positive away from the start, as x); the
# protocol puts the scene's first wall ahead at protocol.start_distance (its 0 there
# without one). `hapticd run detent-knob` renders it offline to the sim driver's hand, below,
# PC off then on; on a device, give your device's sections (docs: Hardware) and run
# an interactive session (docs: Tutorials, Scenes).

protocol:
  kind: interactive
  duration: 2.0
  start_distance: 0.0

scene:
  - {kind: detents, spacing: 0.003, stiffness: 600.0}           # m, N/m: 0.9 N at most
  - {kind: friction, coulomb: 0.05, viscous: 0.5}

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
  hand_target: 0.012
