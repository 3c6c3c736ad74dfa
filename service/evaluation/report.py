"""One evaluation of a machine segmentation against a human one, as a JSON-able dict (what `actseg eval` prints).

Rows of the report:

* ``point``   -- (label "MAP", "online" or "times") the machine's point set (MAP boundaries of a segment JSON, emitted online boundaries, or a CSV)
  against the humans: exact for a human point set (labels, CSV), expected over human posterior samples for key
  presses.
* ``density`` -- (label "posterior") only when the machine side is a posterior (a segment JSON written with ``--samples N``): the
  expectation over machine samples (and human samples, for key presses), standard errors <= tol or the cap.

Each row carries the chance comparison: ``poisson_same_rate`` (the Poisson detector with the row's number of
machine boundaries per second) and ``poisson_same_fp`` (the Poisson detector making the row's false positives
per second, i.e. the line of no discrimination read at the machine's FP/s); ``above_chance`` = hit rate minus
that chance hit rate. ``poisson_line`` is the whole curve over ``rates``.
"""
from __future__ import annotations

import numpy as np

from .annotations import KeyPresses, LabelAnnotation
from .expected import SampleList, expected_scores
from .human import HumanSegmentation
from .machine import MachineOutput
from .matching import as_sorted_times
from .poisson import DEFAULT_RATES, poisson_at_fp, poisson_at_rate, poisson_line


def resolve_duration(machine: MachineOutput, human, duration: float | None) -> tuple[float, list[str]]:
    warnings = []
    if duration is None:
        duration = machine.duration
    if duration is None and isinstance(human, KeyPresses):
        duration = human.duration
    if duration is None and isinstance(human, LabelAnnotation):
        duration = human.max_duration
        warnings.append("recording length taken from the label file (its last block may be partial)")
    if duration is None:
        raise ValueError("the recording length is unknown: pass a duration (--duration)")
    if isinstance(human, LabelAnnotation) and abs(human.max_duration - duration) > 0.2:
        warnings.append(f"the label file covers {human.max_duration:.1f} s but the recording is {duration:.1f} s")
    return float(duration), warnings


def evaluate(machine: MachineOutput, human, *, window: float = 0.25, duration: float | None = None,
             fps: float = 120.0, threshold: float | None = 2.0, anchor: str = "onset", tol: float = 1e-3,
             max_samples: int = 20000, poisson_human_samples: int = 200, rates=None, seed: int = 0,
             human_max_segment_s: float | None = 10.0, human_fps: float = 30.0) -> dict:
    """Score ``machine`` against ``human`` (LabelAnnotation, array of times, KeyPresses or HumanSegmentation).

    Key presses are binned on their own grid of ``human_fps`` frames per second (default 30 Hz: presses are
    rounded to 33 ms, far below the +-0.25 s window, and the binning is 16 times cheaper than at 120 Hz); the
    Poisson line always lives on the machine's frame grid (``fps`` when the machine output carries none).
    """
    rng = np.random.default_rng(seed)
    duration, warnings = resolve_duration(machine, human, duration)
    dt = machine.dt if machine.dt is not None else 1.0 / fps
    T = int(round(duration / dt))
    report: dict = {"window": window, "duration": duration, "dt": dt, "T": T, "tol": tol, "warnings": warnings}

    # ---- human side: a point set or a posterior ---------------------------------------------------------------
    if isinstance(human, LabelAnnotation):
        human_src = as_sorted_times(human.boundary_times)
        report["human"] = {"kind": "labels", "n_boundaries": int(human_src.size), "times": human_src.tolist()}
    elif isinstance(human, (KeyPresses, HumanSegmentation)):
        if isinstance(human, KeyPresses):
            dt_h = 1.0 / float(human_fps)
            human = HumanSegmentation.fit(human, dt_h, int(round(duration / dt_h)), threshold=threshold,
                                          anchor=anchor, max_segment_s=human_max_segment_s)
        human_src = human
        report["human"] = {"kind": "keypress density", **human.summary()}
        pm = getattr(human.result, "posterior_M", None)
        if pm is not None and pm[-1] > 1e-3:
            warnings.append(f"human binning: P(M = M_max | D) = {pm[-1]:.3g}; the boundary cap may bind")
    else:
        human_src = as_sorted_times(human)
        report["human"] = {"kind": "times", "n_boundaries": int(human_src.size), "times": human_src.tolist()}
    human_is_density = hasattr(human_src, "sample_times")
    poisson_human = (human_src.sample_times(poisson_human_samples, rng) if human_is_density else human_src)

    pm = machine.info.get("posterior_M")
    if pm and pm[-1] > 1e-3:
        warnings.append(f"machine binning: P(M = M_max | D) = {pm[-1]:.3g}; raise --max-boundaries of segment")
    report["machine"] = {"kind": machine.kind, "source": machine.source, "n_point": int(machine.boundary_times.size),
                         "expected_boundaries": machine.expected_boundaries,
                         "n_samples": None if machine.samples is None else len(machine.samples),
                         **{k: v for k, v in machine.info.items() if k != "posterior_M"}}

    def with_chance(row: dict, machine_rate: float) -> dict:
        hr_rate, fp_rate = poisson_at_rate(machine_rate, poisson_human, T, dt, window)
        lam, hr_fp = poisson_at_fp(row["fp_per_s"], poisson_human, T, dt, window)
        row["poisson_same_rate"] = {"rate": machine_rate, "hit_rate": hr_rate, "fp_per_s": fp_rate}
        row["poisson_same_fp"] = {"rate": lam, "hit_rate": hr_fp, "fp_per_s": row["fp_per_s"]}
        row["above_chance"] = row["hit_rate"] - hr_fp
        return row

    point = expected_scores(machine.boundary_times, human_src, duration, window, tol=tol, max_samples=max_samples,
                            rng=rng).to_dict()
    point["label"] = {"segment": "MAP", "online": "online", "times": "times"}[machine.kind]
    report["point"] = with_chance(point, machine.boundary_times.size / duration)

    if machine.samples is not None:
        dens = expected_scores(SampleList(machine.samples), human_src, duration, window, tol=tol,
                               max_samples=max_samples, rng=rng).to_dict()
        dens["label"] = "posterior"
        report["density"] = with_chance(dens, dens["mean_machine"] / duration)

    top = max(4.0, 1.5 * max(report["point"]["poisson_same_rate"]["rate"],
                             report.get("density", {}).get("poisson_same_rate", {}).get("rate", 0.0)))
    grid = np.linspace(0.0, top, 41) if rates is None else np.asarray(rates, dtype=float)
    report["poisson_line"] = poisson_line(poisson_human, T, dt, window, rates=grid).to_dict()
    return report


__all__ = ["evaluate", "resolve_duration", "DEFAULT_RATES"]
