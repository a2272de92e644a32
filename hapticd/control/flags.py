"""The flag bits of the per-tick record (field ``flags``), without numpy: the safety layer
and the light commands need them, not the record's dtype."""

__all__ = ["PC_ON", "VC_SATURATED", "CONTACT", "FAULT", "CURRENT_SATURATED", "LATE",
           "FORCE_LIMITED", "STOPPING", "FLAGS"]

PC_ON = 1 << 0  # the passivity controller was enabled
VC_SATURATED = 1 << 1  # |v_c| was clipped to δv (eq. 13)
CONTACT = 1 << 2  # the handle was inside the wall
FAULT = 1 << 3  # a fault put the device in the safe state on this tick
CURRENT_SATURATED = 1 << 4  # the current command was clipped to the device limit
LATE = 1 << 5  # the tick started after its deadline by more than the late threshold
FORCE_LIMITED = 1 << 6  # interactive: the rendered force was clipped to its safety limit
STOPPING = 1 << 7  # interactive: a stop was asked for; the wall ramps out

FLAGS = {"pc_on": PC_ON, "vc_saturated": VC_SATURATED, "contact": CONTACT,
         "fault": FAULT, "current_saturated": CURRENT_SATURATED, "late": LATE,
         "force_limited": FORCE_LIMITED, "stopping": STOPPING}
