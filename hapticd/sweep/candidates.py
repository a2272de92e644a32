"""The candidates ``hapticd tune`` searches: an estimator with its gains, δv and the PC
variant, as one value (:class:`Candidate`), the lattice of them (:func:`lattice`), and the
winner written as a YAML overlay (:func:`overlay_yaml`) that ``--set FILE.yaml`` takes.

The lattice, per estimator kind (each also at every δv of ``dvs`` and every variant):

* ``levant``, ``implicit``: α on a log grid (``alphas``), λ = r·√α for r in ``ratios``
  (eq. 7 gives λ = C^½ for α = 1.1 C: r ≈ 1; the paper's simulation gains have r 1.4,
  its hardware's 0.44);
* ``fdm_lowpass``: the cut-off (``cutoffs``, Hz); ``hgo``: ε (``epsilons``, s);
  ``fdm``: no gain.

The config's own candidate is always in the set, so the search can only keep or better it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Iterable

import yaml

from hapticd.config import Config
from hapticd.control.params import EstimatorSection, PassivitySection
from hapticd.schema import build_section

__all__ = ["Candidate", "own_candidate", "lattice", "neighbours", "overlay_yaml",
           "GAINS", "DEFAULT_LATTICE", "set_words"]

# estimator.kind -> the estimator keys (YAML names) that are its gains
GAINS = {"levant": ("alpha", "lambda"), "implicit": ("alpha", "lambda"), "fdm": (),
         "fdm_lowpass": ("cutoff_hz",), "hgo": ("epsilon",)}
_FIELD = {"lambda": "lam"}

DEFAULT_LATTICE = {
    "kinds": ("levant", "implicit", "fdm_lowpass", "hgo", "fdm"),
    "alphas": (10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0, 10000.0),
    "ratios": (0.4, 0.8, 1.6),
    "cutoffs": (50.0, 100.0, 200.0, 400.0, 800.0, 1600.0),
    "epsilons": (1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3),
    "dvs": (0.03, 0.1, 0.3),
    "variants": ("paper", "ve"),
}


@dataclass(frozen=True)
class Candidate:
    """An estimator kind and its gains (YAML key, value), δv (m/s) and the PC variant."""

    kind: str
    gains: tuple[tuple[str, float], ...]
    dv: float
    variant: str

    @property
    def label(self) -> str:
        gains = ", ".join(f"{'λ' if k == 'lambda' else 'α' if k == 'alpha' else k} "
                          f"{v:.4g}" for k, v in self.gains)
        return f"{self.kind}{' ' + gains if gains else ''}, δv {self.dv:g}, {self.variant}"

    def sections(self, config: Config) -> dict[str, Any]:
        """The estimator and passivity sections of ``config`` with this candidate's values
        (the PC on)."""
        est = dataclasses.replace(config.estimator, kind=self.kind,
                                  **{_FIELD.get(k, k): v for k, v in self.gains})
        pc = dataclasses.replace(config.passivity, enabled=True, dv=self.dv,
                                 variant=self.variant)
        return {"estimator": est, "passivity": pc}

    def apply(self, config: Config) -> Config:
        return config.replace(**self.sections(config))

    def overlay(self) -> dict[str, dict[str, Any]]:
        """This candidate as config sections (YAML keys)."""
        est: dict[str, Any] = {"kind": self.kind}
        est.update({k: v for k, v in self.gains})
        return {"estimator": est,
                "passivity": {"enabled": True, "dv": self.dv, "variant": self.variant}}


def own_candidate(config: Config) -> Candidate:
    """The candidate of ``config``'s own estimator and passivity sections."""
    e = config.estimator
    gains = tuple((k, float(getattr(e, _FIELD.get(k, k)))) for k in GAINS[e.kind])
    return Candidate(e.kind, gains, float(config.passivity.dv), config.passivity.variant)


def _gain_sets(kind: str, spec: dict) -> list[tuple[tuple[str, float], ...]]:
    if kind in ("levant", "implicit"):
        return [(("alpha", a), ("lambda", _round(r * math.sqrt(a))))
                for a in spec["alphas"] for r in spec["ratios"]]
    if kind == "fdm_lowpass":
        return [(("cutoff_hz", c),) for c in spec["cutoffs"]]
    if kind == "hgo":
        return [(("epsilon", e),) for e in spec["epsilons"]]
    return [()]


def _round(v: float) -> float:
    return float(f"{v:.4g}")


def lattice(config: Config, spec: dict | None = None) -> list[Candidate]:
    """Every candidate of ``spec`` (see :data:`DEFAULT_LATTICE`), the config's own first,
    each once, every value checked against the config schema's ranges (ValueError)."""
    spec = {**DEFAULT_LATTICE, **(spec or {})}
    out = [own_candidate(config)]
    for kind in spec["kinds"]:
        if kind not in GAINS:
            raise ValueError(f"--kinds: unknown estimator {kind!r} (kinds: "
                             f"{', '.join(GAINS)})")
        for gains in _gain_sets(kind, spec):
            for dv in spec["dvs"]:
                for variant in spec["variants"]:
                    out.append(Candidate(kind, gains, float(dv), variant))
    seen, unique = set(), []
    for c in out:
        if c not in seen:
            seen.add(c)
            unique.append(c)
    check(unique)
    return unique


def check(candidates: Iterable[Candidate]) -> None:
    """Each candidate's values as the config would take them, or ValueError (one line
    per problem, saying what is allowed)."""
    problems: list[str] = []
    origins = {"@file": "hapticd tune"}
    for c in candidates:
        build_section(EstimatorSection, {"kind": c.kind, **dict(c.gains)}, "estimator",
                      origins, problems)
        build_section(PassivitySection, {"dv": c.dv, "variant": c.variant}, "passivity",
                      origins, problems)
    if problems:
        raise ValueError("\n".join(dict.fromkeys(problems)))


def neighbours(c: Candidate, step: float = math.sqrt(2.0)) -> list[Candidate]:
    """The candidates half a lattice step around ``c``: each gain and δv times and over
    ``step`` (the refinement of the best few)."""
    out = []
    values = list(c.gains) + [("dv", c.dv)]
    for i, (key, v) in enumerate(values):
        for f in (step, 1.0 / step):
            moved = [(k, _round(x * f) if j == i else x) for j, (k, x) in enumerate(values)]
            gains = tuple(moved[:-1])
            out.append(Candidate(c.kind, gains, moved[-1][1], c.variant))
    try:
        check(out)
    except ValueError:  # a neighbour beyond a range: keep those within
        out = [n for n in out if _fits(n)]
    return out


def _fits(c: Candidate) -> bool:
    try:
        check([c])
    except ValueError:
        return False
    return True


def overlay_yaml(c: Candidate, header: Iterable[str] = ()) -> str:
    """The candidate as a YAML overlay: ``hapticd run CONFIG --set THIS.yaml``."""
    lines = [f"# {h}" for h in header]
    return "\n".join(lines) + ("\n" if lines else "") + yaml.safe_dump(
        c.overlay(), sort_keys=False)


def set_words(c: Candidate) -> list[str]:
    """The candidate as ``--set`` arguments, one per key."""
    return [f"{s}.{k}={v}".lower() if isinstance(v, bool) else f"{s}.{k}={v}"
            for s, keys in c.overlay().items() for k, v in keys.items()]
