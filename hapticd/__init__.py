"""hapticd: real-time control of a 1-DOF impedance haptic device.

Levant's differentiator for velocity, a one-sided virtual wall, and the ΔP passivity
controller of Chawda & O'Malley (Haptics Symposium 2012).

Sign conventions, stated once for the whole package
----------------------------------------------------
* ``x`` is the handle position in metres, positive **towards the wall**. The encoder is
  zeroed where the handle rests when a run starts, so every run begins at ``x = 0``.
* The wall sits at ``x_w = protocol.start_distance``; the penetration is ``x - x_w`` and the
  handle is *in contact* while it is positive.
* ``f_e`` is the force the virtual wall pushes back with, in newtons, positive **away from
  the wall** (``-x``): ``f_e = K_e (x - x_w) + B_e v_m`` in contact, 0 outside.
  ``f_c = f_e`` (eq. 11) is what the passivity controller passes on to the device.
* ``f_h`` is the wall-hit protocol's constant push, positive **towards the wall**. The
  actuator produces ``f_h - f_c`` (the human is emulated by the motor, as in the paper).
  In an interactive session a person pushes instead: ``f_h = 0``, and ``f_e`` is the
  wall as rendered, ramped in and out and limited (``InteractiveController``).
* ``E`` is the energy stored in the ΔP-PC block (eq. 8-9): the work the handle really did
  against the rendered force (``f_c Δx``) minus the work the virtual environment believes
  it absorbed (``T_s f_e v_m``). ``E < 0`` means the velocity estimate made the wall
  generate energy: the estimator was active. An exact estimate keeps ``E`` at zero.
"""

__version__ = "0.1.0"
