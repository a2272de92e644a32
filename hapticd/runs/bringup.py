"""``hapticd bringup``: a new device's guarded first run, one MCAP log like any run.

The steps are protocols (:mod:`hapticd.control.probe`) run one after another in one run
of the loop, with the driver, the safety layer and the log of any run:

1. ``encoder``: :class:`~hapticd.control.probe.Still` (no force) for ``encoder_time`` s
   while the person moves the handle through its travel (towards the wall first);
2. ``signs``: :class:`~hapticd.control.probe.SignPulses`, at most 10 % of
   ``device.current_limit`` for at most 50 ms each way;
3. ``identify``: the identification chirp (``protocol.kind: chirp``) at low force, about
   where the handle rests, its force held down while the handle nears half the
   ``safety`` limits (:class:`~hapticd.control.probe.Governed`), then
   :func:`hapticd.logs.identify.identify` on its samples;
4. ``result``: the fitted model, a config of the ``sim`` plant as ``hapticd identify``
   writes it, and the report.

Each step's samples are judged as soon as they are in (between ticks, in the pause that
follows the step); a refusal ends the run there: the loop stops, the driver is left safe
(zero current, amplifier disabled), and the log holds what was found. The sim driver
stands in for the person with its hand model, and lets go (``let_go``) after step 1, as
the person is asked to.
"""

from __future__ import annotations

import dataclasses
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hapticd.config import Config, ConfigError
from hapticd.control.controller import WallHitController
from hapticd.control.probe import Governed, Phases, SignPulses, Still
from hapticd.control.protocol import make_protocol, protocol_problems
from hapticd.control.safety import Safety
from hapticd.drivers.base import load_driver
from hapticd.logs import identify as idf
from hapticd.logs.reader import read_log
from hapticd.logs.state import state_every
from hapticd.logs.writer import LogWriter
from hapticd.plan import RunPlan
from hapticd.realtime.clock import STOP
from hapticd.realtime.loop import BatchSink, run_loop
from hapticd.realtime.runtime import driver_clock
from hapticd.runs.bringup_checks import Finding, encoder_finding, signs_finding
from hapticd.runs.offline import StoppableClock

__all__ = ["STEPS", "BringupOptions", "BringupResult", "run_bringup", "fit_model"]

STEPS = ("encoder", "signs", "identify", "result")
MAX_PULSE_SHARE = 0.1  # of device.current_limit
MAX_PULSE_TIME = 0.05  # s
PAUSE = 0.25  # s of rest after each step: its samples are judged meanwhile
CHIRP_SHARE = 0.5  # of the safety limits: past it the chirp's force is held down
LOW_CHIRP = 1.0 / 16  # a chirp held down this far: the finding names the centring spring


@dataclass(frozen=True)
class BringupOptions:
    steps: tuple[str, ...] = STEPS
    encoder_time: float = 4.0  # s
    min_travel: float = 0.005  # m the person must move the handle
    pulse_share: float = 0.1  # of device.current_limit
    pulse_time: float = 0.02  # s, longest first half of a doublet
    travel: float = 0.001  # m: a half-doublet ends once the handle moved this far
    chirp_share: float = 0.1  # of the device's force limit
    chirp_time: float = 8.0  # s

    def problems(self) -> list[str]:
        out = [f"--step {s}: unknown (steps: {', '.join(STEPS)})" for s in self.steps
               if s not in STEPS]
        if not 0.0 < self.pulse_share <= MAX_PULSE_SHARE:
            out.append(f"--pulse-share: must be > 0 and at most {MAX_PULSE_SHARE:g} of "
                       f"device.current_limit, got {self.pulse_share:g}")
        if not 0.0 < self.pulse_time <= MAX_PULSE_TIME:
            out.append(f"--pulse-ms: must be > 0 and at most {MAX_PULSE_TIME * 1e3:g} ms, "
                       f"got {self.pulse_time * 1e3:g}")
        return out


@dataclass
class BringupResult:
    findings: list[Finding] = field(default_factory=list)
    log_path: Path | None = None
    model_path: Path | None = None
    identification: object = None
    fault: str | None = None
    chirp_span: tuple[int, int] | None = None  # the chirp's samples in the log
    driver_state: str = ""  # the driver's after the loop: "open" (zero current, disabled)

    @property
    def ok(self) -> bool:
        return self.fault is None and all(f.ok for f in self.findings)


def _chirp_config(config: Config, options: BringupOptions) -> Config:
    """The config with the identification chirp as its protocol, at low force."""
    force = options.chirp_share * config.device.current_limit * config.device.force_per_amp
    proto = dataclasses.replace(config.protocol, kind="chirp", force=force,
                                duration=options.chirp_time)
    problems = protocol_problems(proto, config.device, config.safety)
    if problems:
        raise ConfigError([f"{config.source}: protocol.{k} (bring-up's chirp): {why}"
                           for k, why in problems])
    return config.replace(protocol=proto)


def _plan_phases(config: Config, options: BringupOptions):
    """The phases to run: [(step, protocol, seconds)], and the SignPulses if any."""
    steps = [s for s in STEPS[:3] if s in options.steps]
    out, pulses = [], None
    for step in steps:
        if step == "encoder":
            out.append((step, Still(), options.encoder_time))
        elif step == "signs":
            limits = config.safety
            margin = 5.0 * options.travel
            pulses = SignPulses(options.pulse_share * config.device.current_limit
                                * config.device.force_per_amp, options.pulse_time,
                                options.travel, 0.2, 0.1, max(options.travel / 2, 3.0
                                                            / config.device.counts_per_m),
                                limits.workspace_min + margin, limits.workspace_max - margin)
            # each stage ends on the first tick past its time: a tick more per stage
            out.append((step, pulses, pulses.duration + 8.0 / config.loop.rate_hz))
        else:
            limits = config.safety
            chirp = Governed(make_protocol(config.protocol), limits.velocity_limit,
                             limits.workspace_min, limits.workspace_max, CHIRP_SHARE)
            out.append((step, chirp, config.protocol.duration))
        out.append(("pause", Still(), PAUSE))
    return out, pulses


class _Judge:
    """The sink's consumer: keeps each tick's counts and current, judges each step once
    its samples are in, and stops the run on a refusal."""

    def __init__(self, config, phases, pulses, driver, stop, writer, sign_keys, period_ns,
                 min_travel):
        self.config, self.driver, self.stop, self.writer = config, driver, stop, writer
        self._min_travel = min_travel
        self.pulses, self.sign_keys, self.period_ns = pulses, sign_keys, period_ns
        rate = config.loop.rate_hz
        self.spans = {}  # step -> (first tick, end tick)
        t = 0.0
        for step, _, seconds in phases:
            n = round(seconds * rate)
            if step != "pause":
                self.spans[step] = (round(t * rate), round(t * rate) + n)
            t += seconds
        self.todo = [s for s in ("encoder", "signs") if s in self.spans]
        self.counts, self.current = array("q"), array("d")
        self.findings: list[Finding] = []
        self.encoder_backwards = False
        self.noise = 0.0

    def __call__(self, records: np.ndarray) -> None:
        self.counts.extend(records["counts"].tolist())
        self.current.extend(records["current"].tolist())
        n = len(self.counts)
        while self.todo and n >= self.spans[self.todo[0]][1]:
            if self.todo[0] == "signs" and self.pulses.stage < 6 and \
                    n < self.spans["signs"][1] + round(0.5 * PAUSE * self.config.loop.rate_hz):
                break  # the last pulse still running: judge it at the next batch
            step = self.todo.pop(0)
            finding = self._judge(step)
            self.findings.append(finding)
            tick = self.spans[step][1]
            self.writer.add_event(tick * self.period_ns, "info" if finding.ok else "error",
                                  "bringup", finding.text())
            if not finding.ok:
                self.stop.append(f"bring-up step {step}")
                self.todo = []
            elif step == "encoder" and hasattr(self.driver, "let_go"):
                self.driver.let_go()  # the sim's hand: the person lets go, as asked

    def _judge(self, step: str) -> Finding:
        a, b = self.spans[step]
        counts = np.frombuffer(self.counts, np.int64)[a:b]
        dev = self.config.device
        if step == "encoder":
            f = encoder_finding(counts, dev.counts_per_m, self.config.loop.rate_hz,
                                self._min_travel)
            self.encoder_backwards = f.figures.get("direction", 0) < 0
            self.noise = f.figures.get("noise_counts", 0.0)
            return f
        return signs_finding(self.pulses, self.pulses.force / dev.force_per_amp,
                             dev.counts_per_m, self.noise, self.sign_keys,
                             self.encoder_backwards)


def run_bringup(config: Config, options: BringupOptions, out_dir: str | Path,
                stamp: str | None = None, model_path: str | Path | None = None,
                progress=None) -> BringupResult:
    """Run the steps ``options.steps`` on ``config``'s device, logged into ``out_dir``;
    ``progress(finding)`` is called as each step is judged."""
    problems = options.problems()
    if problems:
        raise ConfigError(problems)
    own = config  # the device's config, as given: its control sections go with the model
    if "identify" in options.steps:
        config = _chirp_config(config, options)
    else:
        config = config.replace(protocol=dataclasses.replace(config.protocol, kind="chirp",
                                                             duration=1.0))
    phases, pulses = _plan_phases(config, options)
    result = BringupResult()
    if phases:
        _run(config, options, phases, pulses, Path(out_dir), stamp, result, progress)
    if "identify" in options.steps and result.ok:
        fit = fit_model(result.log_path, result.chirp_span)
        result.identification = fit
        target = Path(model_path) if model_path else \
            result.log_path.with_name(result.log_path.stem + "-model.yaml")
        carried = {k: v for k, v in own.to_dict().items()
                   if k in ("estimator", "wall", "passivity", "protocol")}
        target.write_text(fit.fragment(carried), encoding="utf-8")
        result.model_path = target
        lines = fit.summary().splitlines()
        chirp = next(p for step, p, _ in phases if step == "identify")
        if chirp.least < 1.0:
            lines.append(f"the chirp's force went down to {chirp.least * 100:.3g} % at "
                         f"times ({chirp.full:.3g} N sweep): the handle neared half the "
                         f"safety limits ({config.safety.velocity_limit:g} m/s, the "
                         f"workspace)")
            if chirp.least <= LOW_CHIRP:
                lines.append("if the fit is poor: the loop's delay may make the centring "
                             "spring oscillate on a lightly damped handle; lower "
                             "protocol.centring_stiffness and run the step again")
        result.findings.append(Finding("identify", True, lines,
                                       figures={"chirp_least_share": chirp.least}))
        if "result" in options.steps:
            result.findings.append(Finding("result", True, [
                f"the fitted model: {target}",
                f"tune gains on it: hapticd tune {target}"]))
    return result


def fit_model(log_path: Path, span: tuple[int, int]):
    """The identification of a bring-up log's chirp samples ``span`` [start, stop)."""
    log = read_log(log_path)
    return idf.identify(log, span=span)


def _run(config, options, phases, pulses, out_dir, stamp, result, progress) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    total = sum(seconds for _, _, seconds in phases)
    config = config.replace(protocol=dataclasses.replace(config.protocol, duration=total))
    plan = RunPlan.build(config, False, out_dir, "offline", stamp)
    plan.log_path = plan.log_path.with_name(plan.log_path.name.replace("-pc-off", "-bringup"))
    plan.metadata["hapticd"]["protocol"] = "bringup"
    starts, t = [], 0.0
    for _, _, seconds in phases:
        starts.append(t)
        t += seconds
    protocol = Phases([p for _, p, _ in phases], starts)
    driver_cls = load_driver(config.driver.kind)
    sign_keys = {k: getattr(config.driver.params, k) for k in ("encoder_sign", "output_sign")
                 if hasattr(config.driver.params, k)}
    driver = driver_cls(config.device, config.driver.params, config.loop.rate_hz)
    controller = WallHitController(config, False, protocol)
    safety = Safety.for_config(config)
    writer = LogWriter(plan.log_path, config.log.compression, config.log.batch,
                       config.log.flush_interval,
                       state_every=state_every(config.loop.rate_hz, config.log.state_rate))
    clock, stop = _clock(config, driver)
    judge = _Judge(config, phases, pulses, driver, stop, writer, sign_keys, plan.period_ns,
                   options.min_travel)
    if progress is not None:
        judge.findings = _Reporting(progress)
    result.log_path = plan.log_path
    try:
        plan.metadata["hapticd.bringup"] = {
            "steps": ",".join(s for s in options.steps),
            **{f"{k}_span": f"{a}:{b}" for k, (a, b) in judge.spans.items()}}
        writer.start(plan.metadata, plan.metadata["hapticd"]["start_ns"])
        sink = BatchSink(max(1, round(config.loop.rate_hz * 0.01)), [writer.add_batch, judge])
        with driver:
            driver.open()
            for level, kind, message in plan.events:
                writer.add_event(0, level, kind, message.replace("chirp", "bring-up"))
            driver.enable()
            loop = run_loop(driver, controller, safety, clock, sink, plan.n_ticks)
            result.driver_state = driver.state  # as the loop left it: open is safe
        end_ns = loop.ticks * plan.period_ns
        if loop.fault:
            result.fault = loop.fault
            writer.add_event(loop.fault_tick * plan.period_ns, "error", "fault",
                             f"safe state at tick {loop.fault_tick}: {loop.fault}",
                             loop.fault_tick)
        writer.add_event(end_ns, "info", "stop", f"{loop.ticks} ticks in "
                         f"{loop.wall_time:.3f} s wall time")
        writer.add_metadata("hapticd.summary", {"fault": loop.fault or "",
                                                "stopped": stop[0] if stop else "",
                                                "driver_state": result.driver_state})
    finally:
        writer.finish()
    result.findings = list(judge.findings)
    result.chirp_span = judge.spans.get("identify")


class _Reporting(list):
    """The findings list, calling ``progress`` with each finding as it is added."""

    def __init__(self, progress):
        super().__init__()
        self._progress = progress

    def append(self, finding) -> None:
        super().append(finding)
        self._progress(finding)


def _clock(config: Config, driver):
    """(clock, stop list): the virtual clock for a simulated device (no resource to lock);
    for hardware the real-time clock the ``realtime:`` section describes, as ``hapticd run
    --realtime`` makes it (:func:`~hapticd.realtime.runtime.driver_clock`: on a board that
    paces the loop, lateness in the board's own time), stopped through its control word.
    Appending to the list stops the run after this tick."""
    if driver.resource() is None:
        stop: list = []
        return StoppableClock(config.loop.rate_hz, stop), stop
    control = memoryview(array("q", [0]))
    return driver_clock(config, driver, control), _ControlStop(control)


class _ControlStop(list):
    """A stop list that also writes STOP into a real-time clock's control word."""

    def __init__(self, control):
        super().__init__()
        self._control = control

    def append(self, why) -> None:
        super().append(why)
        self._control[0] = STOP
