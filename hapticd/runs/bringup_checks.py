"""What each bring-up step found (:mod:`hapticd.runs.bringup`), judged from its samples:
plain numpy on the encoder counts and the currents sent, and one :class:`Finding` per step
(the lines it prints, and on a refusal the one line that names the fix)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hapticd.control.probe import MOVING, NEAR_LIMIT, NOT_REFUSED

__all__ = ["Finding", "encoder_finding", "signs_finding", "sign_fix", "rest_noise"]


@dataclass
class Finding:
    """One step's result: ``ok`` False is a refusal, ``fix`` its one line."""

    step: str
    ok: bool
    lines: list[str] = field(default_factory=list)
    fix: str | None = None
    figures: dict = field(default_factory=dict)

    def text(self) -> str:
        head = f"{self.step}: {'ok' if self.ok else 'REFUSED'}"
        body = [f"  {line}" for line in self.lines]
        if self.fix:
            body.append(f"  fix: {self.fix}")
        return "\n".join([head, *body])


def rest_noise(counts: np.ndarray, window: int) -> float:
    """The encoder's noise at rest (counts, std): the quietest ``window`` samples' std
    (the person holds the handle still for a moment, or lets it rest)."""
    n = len(counts)
    if n < 2:
        return 0.0
    window = max(2, min(window, n))
    c = counts.astype(np.float64)
    s1 = np.concatenate(([0.0], np.cumsum(c)))
    s2 = np.concatenate(([0.0], np.cumsum(c * c)))
    k = np.arange(0, n - window + 1, max(1, window // 4))
    mean = (s1[k + window] - s1[k]) / window
    var = (s2[k + window] - s2[k]) / window - mean * mean
    return float(math.sqrt(max(float(var.min()), 0.0)))


def encoder_finding(counts: np.ndarray, counts_per_m: float, rate_hz: float,
                    min_travel: float) -> Finding:
    """Step 1: the counts seen while the person moved the handle: their range, the noise
    at rest, and which way the handle went first (they push it towards the wall first)."""
    counts = np.asarray(counts, np.int64)
    if not len(counts):
        return Finding("encoder", False, ["no samples"], "record for longer (--encoder-time)")
    lo, hi = int(counts.min()), int(counts.max())
    span_m = (hi - lo) / counts_per_m
    noise = rest_noise(counts, max(2, round(0.1 * rate_hz)))
    distinct = len(np.unique(counts))
    lines = [f"counts seen: {lo} to {hi} ({distinct} distinct values), range "
             f"{span_m * 1e3:.4g} mm at {counts_per_m:g} counts/m",
             f"noise at rest: {noise:.3g} counts std ({noise / counts_per_m * 1e6:.3g} µm)"]
    figures = {"counts_min": lo, "counts_max": hi, "range_m": span_m,
               "noise_counts": noise, "distinct": distinct, "direction": 0}
    if span_m < min_travel:
        why = ("the encoder read one value throughout" if distinct == 1 else
               f"the handle moved {span_m * 1e3:.3g} mm, less than {min_travel * 1e3:g} mm")
        return Finding("encoder", False, lines + [f"no motion: {why}"],
                       "move the handle through its travel while the step runs; if you "
                       "did, the encoder is stuck or unplugged, or device.counts_per_m is "
                       "far off: check its cable and counts_per_m", figures)
    start = counts[0]
    first = np.flatnonzero(np.abs(counts - start) > 0.25 * (hi - lo))
    direction = int(np.sign(counts[first[0]] - start)) if len(first) else 0
    figures["direction"] = direction
    if direction < 0:
        lines.append("the handle first went to lower counts: if you pushed it towards the "
                     "wall first, the encoder counts backwards (the signs step will say "
                     "which key to change)")
    else:
        lines.append("the handle first went to higher counts: towards the wall is +, as "
                     "hapticd expects")
    return Finding("encoder", True, lines, None, figures)


def sign_fix(sign_keys: dict[str, int], encoder_backwards: bool) -> str:
    """The key to change when current and encoder disagree, for a driver with these
    sign keys (``encoder_sign``, ``output_sign``: their values now); the encoder when
    step 1 saw it count backwards, else the output."""
    key = "encoder_sign" if encoder_backwards else "output_sign"
    if key not in sign_keys:
        key = "output_sign" if key == "encoder_sign" else "encoder_sign"
    if key in sign_keys:
        return f"set driver.{key}: {-sign_keys[key]} (it is {sign_keys[key]}) and run the " \
               f"bring-up again"
    return ("this driver has no sign key: reverse the drive's polarity (CiA 402 "
            "0x607E) or swap the motor leads, and run the bring-up again")


def signs_finding(pulses, current: float, counts_per_m: float, noise_counts: float,
                  sign_keys: dict[str, int], encoder_backwards: bool) -> Finding:
    """Step 2, from the :class:`~hapticd.control.probe.SignPulses` that ran: did a
    positive current move the handle to higher counts, and a negative one to lower?"""
    p = pulses
    lines = []
    figures = {"moved_plus_m": p.moved_plus, "moved_minus_m": p.moved_minus,
               "pulse_current_a": current, "drift_m": p.drift}
    if p.refused == MOVING:
        return Finding("signs", False, [f"the handle moved {p.drift * 1e3:.3g} mm at zero "
                                        f"current before the pulse"],
                       "the device moves on its own (a hand on it, gravity, a spring, a "
                       "drive not at zero torque): let go, secure or balance it, and run "
                       "the step again", figures)
    if p.refused == NEAR_LIMIT:
        return Finding("signs", False, [f"the handle rests at {p.x_rest * 1e3:.4g} mm, "
                                        f"outside {p.low * 1e3:.4g} to {p.high * 1e3:.4g} "
                                        f"mm: too near a workspace limit for a pulse"],
                       "move the handle towards the middle of its travel (or widen "
                       "safety.workspace_min/max) and run the step again", figures)
    if p.refused != NOT_REFUSED or math.isnan(p.moved_plus) or math.isnan(p.moved_minus):
        return Finding("signs", False, ["the pulses did not run to the end"],
                       "run the step again with the handle free", figures)
    least = max(2.0, 3.0 * noise_counts) / counts_per_m
    lines.append(f"+{current:.3g} A for {p.t_plus * 1e3:.3g} ms moved the handle "
                 f"{p.moved_plus * 1e3:+.4g} mm; -{current:.3g} A for "
                 f"{p.t_minus * 1e3:.3g} ms moved it {p.moved_minus * 1e3:+.4g} mm")
    if abs(p.moved_plus) < least and abs(p.moved_minus) < least:
        return Finding("signs", False, lines + ["the encoder did not follow the current"],
                       "the encoder is stuck or unplugged, or the amplifier is not driving "
                       "the motor (enable, wiring, device.force_per_amp), or the handle is "
                       "blocked: check them and run the step again", figures)
    plus, minus = np.sign(p.moved_plus), np.sign(p.moved_minus)
    if plus > 0 and minus < 0:
        lines.append("current and encoder agree: + current moves the handle to + counts")
        return Finding("signs", True, lines, None, figures)
    if plus < 0 and minus > 0:
        lines.append("current and encoder disagree: + current moves the handle to - counts "
                     "(a wall would push the handle in, not out)")
        return Finding("signs", False, lines, sign_fix(sign_keys, encoder_backwards),
                       figures)
    lines.append("the two pulses moved the handle the same way")
    return Finding("signs", False, lines, "something else pushes the handle (friction "
                   "far above the pulse, a hand, a slope): free it and run the step again",
                   figures)
