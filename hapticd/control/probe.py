"""The bring-up's protocols (``hapticd bringup``): the pushes that find out what a new
device is, each a protocol like the wall hit's (``push(t, x, v)`` gives f_h in N, no wall:
``wall_position`` inf), and :class:`Phases`, which runs them one after another in one run.

* :class:`Still` (step 1, the encoder): no force at all; the person moves the handle.
* :class:`SignPulses` (step 2, the signs): after ``settle`` s at rest, a doublet (``force``
  until the handle moved ``travel`` or ``pulse`` s passed, then ``-force`` as long, which
  stops it again), a pause, and the mirror doublet. It refuses (pushes nothing, ``refused``
  says why) when the handle moved on its own while at rest, or rests within ``margin`` of
  a workspace limit; ``moved_plus``/``moved_minus`` keep how far the first half of each
  doublet moved the handle, for the bring-up to judge.
* :class:`Centred`: a protocol (the identification chirp, step 3) about where the handle
  is when its phase starts, not about x = 0.
* :class:`Governed`: the identification chirp centred so, its force held down while the
  handle nears a share of the safety limits (a light, lightly damped paddle on the
  centring spring resonates past the velocity limit at a fixed amplitude).

Plain floats and ``math``, as every per-sample form.
"""

import math

__all__ = ["Still", "SignPulses", "Centred", "Governed", "Phases", "NOT_REFUSED", "MOVING",
           "NEAR_LIMIT"]

NOT_REFUSED, MOVING, NEAR_LIMIT = 0, 1, 2  # SignPulses.refused


class Still:
    """f_h = 0: the motor pushes nothing while the person moves the handle."""

    wall_position = math.inf

    def push(self, t: float, x: float, v: float) -> float:
        return 0.0


class SignPulses:
    """Two doublets of ``force`` (N), the first pushing +, the second − first (see the
    module). Times in s, distances in m, limits in the run's coordinates."""

    wall_position = math.inf

    def __init__(self, force: float, pulse: float, travel: float, settle: float,
                 gap: float, still_band: float, low: float, high: float):
        if not force > 0.0 or not pulse > 0.0 or not travel > 0.0:
            raise ValueError(f"force, pulse and travel must be > 0, got {force!r}, "
                             f"{pulse!r}, {travel!r}")
        self.force, self.pulse, self.travel = float(force), float(pulse), float(travel)
        self.settle, self.gap, self.still_band = float(settle), float(gap), float(still_band)
        self.low, self.high = float(low), float(high)
        self.reset()

    def reset(self) -> None:
        self.stage = 0  # 0 rest, 1/2 first doublet's halves, 3 pause, 4/5 second, 6 done
        self.refused = NOT_REFUSED
        self.x_rest = math.nan  # where the handle was at the first tick (m)
        self.drift = 0.0  # the most it moved from there while at rest (m)
        self.x0 = math.nan  # where the current half-doublet began (m)
        self.t0 = 0.0  # when it began (s)
        self.half = 0.0  # how long the first half of the current doublet lasted (s)
        self.moved_plus = self.moved_minus = math.nan  # m, each doublet's first half
        self.t_plus = self.t_minus = 0.0  # s, those halves' lengths

    @property
    def duration(self) -> float:
        """The longest the whole sequence takes (s)."""
        return self.settle + 4.0 * self.pulse + self.gap

    def push(self, t: float, x: float, v: float) -> float:
        stage = self.stage
        if stage == 0:
            if self.x_rest != self.x_rest:  # NaN: the first tick
                self.x_rest = x
            d = abs(x - self.x_rest)
            if d > self.drift:
                self.drift = d
            if d > self.still_band:
                self.refused = MOVING
                self.stage = 6
                return 0.0
            if t < self.settle:
                return 0.0
            if x < self.low or x > self.high:
                self.refused = NEAR_LIMIT
                self.stage = 6
                return 0.0
            self.stage, self.x0, self.t0 = 1, x, t
            return self.force
        if stage == 1 or stage == 4:  # the first half: push until moved or timed out
            sign = 1.0 if stage == 1 else -1.0
            moved = x - self.x0
            if abs(moved) < self.travel and t - self.t0 < self.pulse:
                return sign * self.force
            if stage == 1:
                self.moved_plus, self.t_plus = moved, t - self.t0
            else:
                self.moved_minus, self.t_minus = moved, t - self.t0
            self.half = t - self.t0
            self.stage, self.t0 = stage + 1, t
            return -sign * self.force
        if stage == 2 or stage == 5:  # the second half, as long: the handle stops again
            sign = 1.0 if stage == 2 else -1.0
            if t - self.t0 < self.half:
                return -sign * self.force
            self.stage, self.t0 = stage + 1, t
            return 0.0
        if stage == 3:  # the pause between the doublets
            if t - self.t0 < self.gap:
                return 0.0
            if x < self.low or x > self.high:
                self.refused = NEAR_LIMIT
                self.stage = 6
                return 0.0
            self.stage, self.x0, self.t0 = 4, x, t
            return -self.force
        return 0.0


class Centred:
    """``protocol`` about the position of the handle at its first tick, not about x = 0
    (the chirp's centring spring holds the handle where the person left it)."""

    def __init__(self, protocol):
        self.protocol = protocol
        self.wall_position = protocol.wall_position
        self.x_start = math.nan

    def push(self, t: float, x: float, v: float) -> float:
        if self.x_start != self.x_start:
            self.x_start = x
        return self.protocol.push(t, x - self.x_start, v)


class Governed:
    """A :class:`~hapticd.control.protocol.Chirp` about where the handle is at its first
    tick (as :class:`Centred`), its force ``gain`` × f_h governed by how the handle
    moves: its speed (the position's difference over a tick, as the safety layer checks
    it) against ``share`` of ``velocity_limit``, and its excursion against ``share`` of
    the way from the start to the nearer workspace limit (``low``, ``high``, m). Past
    either, the gain halves, at most once a period of the sweep (the response takes that
    long to show the cut), at once while past 1.5 times either; below half of both it
    grows back to 1 at 1/``recover`` a second. ``least``: the lowest gain used.

    The whole f_h is scaled, the centring spring-damper with the sweep: the static
    excursion force / stiffness stays as the config's check allowed it, and a spring
    that the loop's delay makes oscillate on a light, lightly damped handle (its
    negative damping ≈ stiffness × delay) weakens with the sweep until the handle's own
    damping wins.
    """

    wall_position = math.inf

    def __init__(self, chirp, velocity_limit: float, low: float, high: float,
                 share: float = 0.5, recover: float = 2.0):
        if not 0.0 < share < 1.0 or not velocity_limit > 0.0 or not recover > 0.0:
            raise ValueError(f"share must be in (0, 1), velocity_limit and recover > 0, "
                             f"got {share!r}, {velocity_limit!r}, {recover!r}")
        self.chirp, self.full = chirp, float(chirp.force)  # N: the sweep at gain 1
        self.speed_max = share * float(velocity_limit)
        self.share, self.low, self.high = float(share), float(low), float(high)
        self.recover = float(recover)
        self.reset()

    def reset(self) -> None:
        self.gain = self.least = 1.0
        self.x_start = self.x_prev = math.nan
        self.t_prev = self.hold = 0.0
        self.reach = 0.0  # m: the excursion allowed about x_start

    def push(self, t: float, x: float, v: float) -> float:
        if self.x_start != self.x_start:  # NaN: the first tick
            self.x_start = self.x_prev = x
            self.t_prev = t
            self.reach = self.share * max(min(x - self.low, self.high - x), 0.0)
        dt = t - self.t_prev
        speed = abs(x - self.x_prev) / dt if dt > 0.0 else 0.0
        self.x_prev, self.t_prev = x, t
        off = abs(x - self.x_start)
        level = speed / self.speed_max
        if self.reach > 0.0:
            if off / self.reach > level:
                level = off / self.reach
        elif off > 0.0:
            level = math.inf
        gain = self.gain
        if level > 1.0:
            if t >= self.hold or level > 1.5:
                gain *= 0.5
                self.hold = t + 1.0 / self.chirp.frequency_at(t)
                if gain < self.least:
                    self.least = gain
        elif level < 0.5 and gain < 1.0:
            gain += dt / self.recover
            if gain > 1.0:
                gain = 1.0
        self.gain = gain
        return gain * self.chirp.push(t, x - self.x_start, v)


class Phases:
    """Protocols one after another: ``phases[k]`` from ``starts[k]`` s on (``starts[0]``
    is 0), each seeing the time since its own start. No wall."""

    wall_position = math.inf

    def __init__(self, phases: list, starts: list[float]):
        if not phases or len(phases) != len(starts) or starts[0] != 0.0 or \
                any(b < a for a, b in zip(starts, starts[1:])):
            raise ValueError(f"phases need increasing starts from 0 s, one each, got "
                             f"{starts!r} for {len(phases)} phases")
        self.phases, self.starts = list(phases), [float(s) for s in starts]
        self.k = 0

    def push(self, t: float, x: float, v: float) -> float:
        k, starts = self.k, self.starts
        while k + 1 < len(starts) and t >= starts[k + 1]:
            k += 1
        self.k = k
        return self.phases[k].push(t - starts[k], x, v)
