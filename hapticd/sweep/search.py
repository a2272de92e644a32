"""``hapticd tune``: the candidate (:mod:`hapticd.sweep.candidates`) with the widest stable
region of the K_e–B_e plane on a device model, found with the sweep engine's own points
(:func:`hapticd.sweep.runner.run_points`, on local cores or a Dask cluster).

The method, and its cost in points (one point = one run of the configured protocol):

1. **Coarse**: every candidate of the lattice (L of them) on a coarse plane (nk × nb,
   8 × 5 by default), per protocol (P: in_contact, wall_hit or both, where both means
   stable in both): L·nk·nb·P points, plus one at ``require_k`` each if asked.
2. **Refine**: the ``refine`` best (2) each with its neighbours half a lattice step away
   in every gain and δv (up to 2·(gains + 1) each), on the coarse plane.
3. **Fine**: the ``top`` best so far (4) and the config's own candidate on the fine plane
   (NK × NB, 21 × 12 by default), the line of K_e at the config's B_e (K_max, 40 points),
   and one wall hit at the config's wall (its settling time: at least ``hit_duration``,
   2 s, long, settled within the band widened by friction, :func:`hit_config`).

The ranking is by the fine area (stable points × ΔK_e·ΔB_e), then K_max, then settling
time. With the defaults (L = 331 on a levant config, P = 1) that is ~13,200 coarse,
~500 refine and ~1,300 fine points; each point is ``protocol.duration`` of compiled loop.
A candidate the constraints rule out (a ``require_k`` wall not stable at the config's
B_e; an RMS velocity error above ``max_rms`` on the estimator bench's signals) is ranked
below every candidate they allow. Unless ``max_rms`` is given, the bound is ``max_rms_fd``
(10) times finite differences' error on the same signals, the config's own candidate
exempt: the in-contact test does not see an estimator that chatters (on ``new-device``'s
fitted model, Levant with α 10⁴ at 2 kHz errs by 3.5 m/s RMS, 700× finite differences',
and widens the in-contact map while its wall hit drains 21 J), and that bound leaves
every estimator within an order of magnitude of the paper's baseline.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from hapticd.config import Config
from hapticd.runs.estimators import chirp_trace, estimate, estimator_error, wall_hit_trace
from hapticd.sweep.candidates import Candidate, lattice, neighbours, own_candidate
from hapticd.sweep.engine import numba_available, uncompilable
from hapticd.sweep.runner import run_points

__all__ = ["Plane", "SearchOptions", "Score", "Evaluator", "TuneResult", "search",
           "plane", "linspace", "k_max", "bench_rms", "probe_k_range", "default_planes",
           "measure", "hit_config", "HIT_DURATION", "MAX_RMS_FD", "rms_bound", "allowed"]

# a candidate's values (the PC on, as its overlay writes it, whatever the config's
# passivity.enabled), then the point's protocol and wall
KEYS = ["estimator.kind", "estimator.alpha", "estimator.lambda", "estimator.cutoff_hz",
        "estimator.epsilon", "passivity.enabled", "passivity.dv", "passivity.variant",
        "protocol.kind", "wall.stiffness", "wall.damping"]


@dataclass(frozen=True)
class Plane:
    """A grid of the K_e–B_e plane (N/m, N·s/m)."""

    ks: tuple[float, ...]
    bs: tuple[float, ...]

    @property
    def cell(self) -> float:
        dk = (self.ks[-1] - self.ks[0]) / (len(self.ks) - 1) if len(self.ks) > 1 else 1.0
        db = (self.bs[-1] - self.bs[0]) / (len(self.bs) - 1) if len(self.bs) > 1 else 1.0
        return dk * db

    def __len__(self) -> int:
        return len(self.ks) * len(self.bs)


def linspace(lo: float, hi: float, n: int) -> tuple[float, ...]:
    if n == 1:
        return (float(lo),)
    step = (hi - lo) / (n - 1)
    return tuple(lo + i * step if i < n - 1 else float(hi) for i in range(n))


def plane(k: tuple[float, float, int], b: tuple[float, float, int]) -> Plane:
    """The plane of ``k`` = (start, stop, n) N/m and ``b`` = (start, stop, n) N·s/m."""
    return Plane(linspace(*k), linspace(*b))


@dataclass(frozen=True)
class SearchOptions:
    coarse: Plane
    fine: Plane
    k_line: tuple[float, ...]  # K_e values at the config's B_e: K_max
    protocols: tuple[str, ...] = ("in_contact",)
    lattice: dict | None = None  # overrides of candidates.DEFAULT_LATTICE
    refine: int = 2
    top: int = 4
    require_k: float | None = None  # N/m the winner must render at the config's B_e
    max_rms: float | None = None  # m/s on the estimator bench's signals
    # unless max_rms: this many times finite differences' error on the same signals (None:
    # no bound); the config's own candidate is exempt from this default
    max_rms_fd: float | None = 10.0
    workers: int | None = None
    scheduler: Any = None
    chunk: int | None = None
    compiled: bool | None = None
    hit_duration: float = 2.0  # s, at least: the settling wall hit (hit_config)


HIT_DURATION = SearchOptions.hit_duration
MAX_RMS_FD = SearchOptions.max_rms_fd  # tune's default bound, times finite differences'


@dataclass
class Score:
    candidate: Candidate
    coarse_area: float = 0.0
    area: float | None = None  # on the fine plane
    stable: dict = field(default_factory=dict)  # (K, B) -> stable, fine plane
    k_max: float | None = None  # N/m at the config's B_e
    settling: float | None = None  # s, a wall hit at the config's wall
    settle_why: str = ""  # the wall hit's classification (why settling is None)
    rms: float | None = None  # m/s, the estimator bench's worst signal
    excluded: str = ""  # why a constraint rules it out

    @property
    def key(self) -> tuple:
        """Sort key: allowed first, then the widest area, K_max, fastest settling."""
        return (bool(self.excluded), -(self.area if self.area is not None else -1.0),
                -self.coarse_area, -(self.k_max or 0.0),
                self.settling if self.settling is not None else float("inf"))


@dataclass
class TuneResult:
    ranking: list[Score]
    own: Score
    options: SearchOptions
    points: dict[str, int]  # points run per stage
    seconds: dict[str, float]

    @property
    def winner(self) -> Score:
        return self.ranking[0]


class Evaluator:
    """Runs candidates' points on ``base`` through the sweep engine; counts them."""

    def __init__(self, base: Config, options: SearchOptions):
        self.base, self.options = base, options
        self.points = 0
        self.compiled = options.compiled
        if self.compiled is None:  # as zwidth: uncompiled where the compiled loop cannot go
            self.compiled = numba_available() and uncompilable(base) is None

    def _values(self, c: Candidate) -> tuple:
        e = self.base.estimator
        gains = dict(c.gains)
        return (c.kind, gains.get("alpha", e.alpha), gains.get("lambda", e.lam),
                gains.get("cutoff_hz", e.cutoff_hz), gains.get("epsilon", e.epsilon),
                True, c.dv, c.variant)

    def rows(self, cands: list[Candidate], protocols: tuple[str, ...], ks, bs,
             base: Config | None = None) -> list[dict[tuple, dict]]:
        """Per candidate: (protocol, K, B) -> the point's row (on ``base``, by default the
        evaluator's)."""
        points, where = [], []
        for ci, c in enumerate(cands):
            values = self._values(c)
            for p in protocols:
                for k in ks:
                    for b in bs:
                        where.append((ci, (p, k, b)))
                        points.append((len(points), (*values, p, float(k), float(b))))
        out: list[dict[tuple, dict]] = [{} for _ in cands]
        o = self.options
        for chunk in run_points(base or self.base, KEYS, points, workers=o.workers,
                                scheduler=o.scheduler, chunk=o.chunk, compiled=self.compiled):
            for row in chunk:
                ci, at = where[row["point"]]
                out[ci][at] = row
        self.points += len(points)
        return out

    def maps(self, cands: list[Candidate], plane_: Plane, protocols: tuple[str, ...]
             ) -> list[dict[tuple, bool]]:
        """Per candidate: (K, B) -> stable in every protocol."""
        rows = self.rows(cands, protocols, plane_.ks, plane_.bs)
        return [{(k, b): all(r[(p, k, b)]["stable"] for p in protocols)
                 for k in plane_.ks for b in plane_.bs} for r in rows]


def k_max(stable_by_k: dict[float, bool]) -> float | None:
    """The stiffest stable K_e of a line (None: none is). The largest, not the last before
    a first unstable one: a soft wall's oscillation may be slower than the run, which the
    in-contact criterion then cannot call decaying."""
    stable = [k for k, ok in stable_by_k.items() if ok]
    return max(stable) if stable else None


def probe_k_range(base: Config, protocols: tuple[str, ...] = ("in_contact",),
                  **run: Any) -> float:
    """The top of the K_e axis for ``base``: twice the stiffest K_e, of wall.stiffness ×
    2^-6 … 2^6, at which the config's own gains are stable, at B_e = 0 or at the config's
    B_e, whichever goes further (26 points); wall.stiffness if none is."""

    ks = tuple(base.wall.stiffness * 2.0 ** i for i in range(-6, 7))
    bs = (0.0, base.wall.damping)
    ev = Evaluator(base, SearchOptions(Plane(ks, bs), Plane(ks, bs), ks, protocols, **run))
    line = ev.maps([own_candidate(base)], Plane(ks, bs), protocols)[0]
    stable = [k for (k, _), ok in line.items() if ok]
    return 2.0 * max(stable) if stable else base.wall.stiffness


def default_planes(base: Config, protocols: tuple[str, ...],
                   stiffness: tuple[float, float, int] | None = None,
                   damping: tuple[float, float, int] | None = None,
                   coarse: tuple[int, int] = (8, 5), line: int = 40, **run: Any
                   ) -> tuple[Plane, Plane, tuple[float, ...]]:
    """(coarse plane, fine plane, K_e line) for ``base``: the fine axes ``stiffness`` and
    ``damping`` = (start, stop, n), by default K_e up to :func:`probe_k_range` (21
    values, from one step above 0) and B_e from 0 to 2.2 × wall.damping (12 values); the
    coarse plane spans the same with ``coarse`` = (nk, nb) values; the line has ``line``
    values of K_e from top / line to the top."""
    if stiffness is None:
        k_hi = probe_k_range(base, protocols, **run)
        stiffness = (k_hi / 21.0, k_hi, 21)
    if damping is None:
        damping = (0.0, 2.2 * base.wall.damping if base.wall.damping > 0 else 22.0, 12)
    k_lo, k_hi, nk = stiffness
    if k_lo <= 0.0:  # the in-contact test needs a spring: start one step up
        k_lo = k_hi / nk
    fine = plane((k_lo, k_hi, nk), damping)
    rough = plane((k_lo, k_hi, max(coarse[0], 2)), (damping[0], damping[1], max(coarse[1], 2)))
    return rough, fine, linspace(k_hi / line, k_hi, line)


def bench_rms(config: Config, cands: list[Candidate]) -> dict[tuple, float]:
    """(kind, gains) -> the largest RMS velocity error of that estimator over the
    estimator bench's two signals (the wall hit and the chirp) on ``config``'s plant, at
    its rate and encoder resolution."""
    rate, res = config.loop.rate_hz, 1.0 / config.device.counts_per_m
    traces = [wall_hit_trace(config, rate, res), chirp_trace(config, rate, res)]
    out: dict[tuple, float] = {}
    for c in cands:
        key = (c.kind, c.gains)
        if key not in out:
            keys = {"kind": c.kind, **{("lam" if k == "lambda" else k): v
                                      for k, v in c.gains}}
            out[key] = max(estimator_error(estimate(config, keys, t), t.v, 1.0 / rate)[0]
                           for t in traces)
    return out


FDM = Candidate("fdm", (), 0.1, "paper")  # finite differences (gains only count here)


def rms_bound(base: Config, options: SearchOptions) -> tuple[float, str] | None:
    """The largest RMS velocity error allowed on the estimator bench's signals (m/s) and
    how to say it, or None: ``max_rms``, else ``max_rms_fd`` times finite differences'
    error on ``base`` (the paper's baseline estimator; an estimator much worse than it
    chatters: Levant's with α far above what the rate and encoder allow makes the wall
    force chatter by B_e times its error, which the in-contact test does not see)."""
    if options.max_rms is not None:
        return options.max_rms, f"{options.max_rms:g} m/s"
    if options.max_rms_fd is None:
        return None
    fd = bench_rms(base, [FDM])[(FDM.kind, FDM.gains)]
    if not fd > 0.0:
        return None
    return options.max_rms_fd * fd, \
        f"{options.max_rms_fd:g}× finite differences' ({options.max_rms_fd * fd:.3g} m/s)"


def allowed(base: Config, cands: list[Candidate], options: SearchOptions,
            ) -> list[Candidate]:
    """The candidates the RMS bound lets in on ``base`` (the first, the config's own,
    always under the default bound), as the search rules them."""
    scores = {c: Score(c) for c in cands}
    bound = rms_bound(base, options)
    if bound is not None:
        _rule_rms(base, cands, scores, bound, options, own=cands[0])
    return [c for c in cands if not scores[c].excluded]


def _rule_rms(base: Config, cands: list[Candidate], scores: dict, bound: tuple[float, str],
              options: SearchOptions, own: Candidate) -> None:
    rms = bench_rms(base, cands)
    exempt = options.max_rms is None  # the default bound keeps the config's own gains
    for c in cands:
        s = scores[c]
        s.rms = rms[(c.kind, c.gains)]
        if s.rms > bound[0] and not (exempt and c == own):
            s.excluded = f"RMS velocity error {s.rms:.3g} m/s > {bound[1]}"


def search(base: Config, options: SearchOptions,
           progress: Callable[[str], None] | None = None) -> TuneResult:
    """Rank the candidates on ``base`` (the device model) as the module says."""
    say = progress or (lambda text: None)
    ev = Evaluator(base, options)
    points, seconds = {}, {}
    cands = lattice(base, options.lattice)
    scores = {c: Score(c) for c in cands}
    bound = rms_bound(base, options)
    if bound is not None:
        say(f"estimators whose RMS velocity error exceeds {bound[1]} are left out")
        _rule_rms(base, cands, scores, bound, options, own=cands[0])
    t0 = time.perf_counter()
    say(f"coarse: {len(cands)} candidates × {len(options.coarse)} points × "
        f"{len(options.protocols)} protocol(s)")
    _coarse(ev, cands, scores, options)
    points["coarse"], seconds["coarse"] = ev.points, time.perf_counter() - t0
    t0, before = time.perf_counter(), ev.points
    best = sorted(scores.values(), key=lambda s: s.key)[:options.refine]
    fresh = [n for s in best for n in neighbours(s.candidate) if n not in scores]
    fresh = list(dict.fromkeys(fresh))
    if fresh:
        say(f"refine: {len(fresh)} neighbours of the best {len(best)}")
        for c in fresh:
            scores[c] = Score(c)
        if bound is not None:
            _rule_rms(base, fresh, scores, bound, options, own=cands[0])
        _coarse(ev, fresh, scores, options)
    points["refine"], seconds["refine"] = ev.points - before, time.perf_counter() - t0
    t0, before = time.perf_counter(), ev.points
    ranked = sorted(scores.values(), key=lambda s: s.key)
    finalists = list(dict.fromkeys([s.candidate for s in ranked[:options.top]] + [cands[0]]))
    say(f"fine: {len(finalists)} finalists × {len(options.fine)} points, the K_e line "
        f"({len(options.k_line)}) and a wall hit each")
    _fine(ev, base, finalists, scores, options)
    points["fine"], seconds["fine"] = ev.points - before, time.perf_counter() - t0
    final = sorted((scores[c] for c in finalists), key=lambda s: s.key)
    return TuneResult(final, scores[cands[0]], options, points, seconds)


def _coarse(ev: Evaluator, cands: list[Candidate], scores: dict, o: SearchOptions) -> None:
    maps = ev.maps(cands, o.coarse, o.protocols)
    for c, m in zip(cands, maps):
        scores[c].coarse_area = sum(m.values()) * o.coarse.cell
    if o.require_k is not None:
        b_e = ev.base.wall.damping
        line = ev.maps(cands, Plane((o.require_k,), (b_e,)), o.protocols)
        for c, m in zip(cands, line):
            if not m[(o.require_k, b_e)] and not scores[c].excluded:
                scores[c].excluded = f"not stable at K_e {o.require_k:g} N/m, " \
                                     f"B_e {b_e:g} N·s/m"


def hit_config(base: Config, duration: float = HIT_DURATION) -> Config:
    """``base`` for the ranking's wall hit (at its wall.stiffness and wall.damping): at
    least ``duration`` s long, since the in-contact test's short runs end before a light
    handle's bounces do, and settled within ``protocol.settle_band`` + F_s/K_e of x_eq,
    F_s the sim plant's static friction (max of coulomb and stiction), since friction may
    hold a handle at rest anywhere within F_s/K_e of x_eq (a 0.12 N stiction at 3 kN/m:
    40 µm, twice the default band)."""
    p = base.driver.params
    f_s = max(getattr(p, "coulomb", 0.0), getattr(p, "stiction", 0.0))
    k_e = base.wall.stiffness
    band = base.protocol.settle_band + (f_s / k_e if k_e > 0.0 else 0.0)
    return base.replace(protocol=dataclasses.replace(
        base.protocol, duration=max(base.protocol.duration, duration), settle_band=band))


def _fine(ev: Evaluator, base: Config, cands: list[Candidate], scores: dict,
          o: SearchOptions) -> None:
    maps = ev.maps(cands, o.fine, o.protocols)
    b_e, k_e = base.wall.damping, base.wall.stiffness
    lines = ev.maps(cands, Plane(o.k_line, (b_e,)), o.protocols)
    hits = ev.rows(cands, ("wall_hit",), (k_e,), (b_e,), hit_config(base, o.hit_duration))
    for c, m, line, hit in zip(cands, maps, lines, hits):
        s = scores[c]
        s.stable = m
        s.area = sum(m.values()) * o.fine.cell
        s.k_max = k_max({k: line[(k, b_e)] for k in o.k_line})
        row = hit[("wall_hit", k_e, b_e)]
        s.settling = row["settling_time"] if row["stable"] else None
        s.settle_why = row["why"]


def measure(base: Config, cands: list[Candidate], options: SearchOptions) -> list[Score]:
    """The fine-plane figures of ``cands`` on ``base`` (e.g. the true device a model was
    fitted to), as the search's last stage computes them for its finalists."""
    ev = Evaluator(base, options)
    scores = {c: Score(c) for c in cands}
    _fine(ev, base, list(scores), scores, options)
    return [scores[c] for c in cands]
