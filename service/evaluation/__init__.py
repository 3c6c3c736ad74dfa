"""Human-comparison evaluation (Endres et al. 2011): hits, misses, false positives per second.

    from actseg.service.evaluation import score_point_sets, expected_scores, poisson_line
    s = score_point_sets(machine_times, human_times, duration=T * dt, window=0.25)   # point sets
    e = expected_scores(PosteriorBoundaries(res, dt), human_times, duration=T * dt)    # posterior(s), SE <= 1e-3
    line = poisson_line(human_times, T, dt)                                           # chance curve

Modules: ``matching`` (the matching rule), ``expected`` (sampling both posteriors), ``poisson`` (line of no
discrimination), ``human`` (key presses -> human segmentation density), ``annotations`` (label / CSV / key-press
files), ``machine`` (machine output files), ``report`` (one evaluation as a dict).
"""
from .annotations import (KeyPresses, LabelAnnotation, label_boundary_times, load_human, parse_labels,
                          parse_times_csv, presses_to_events, read_keypress_json, read_label_file, read_times_csv)
from .expected import ExpectedScore, PosteriorBoundaries, SampleList, expected_scores
from .human import HumanSegmentation, simulate_keypresses
from .matching import MatchResult, Score, match_boundaries, score_point_sets
from .poisson import PoissonLine, poisson_at_fp, poisson_at_rate, poisson_expected_hits, poisson_line

__all__ = ["match_boundaries", "score_point_sets", "MatchResult", "Score", "expected_scores", "ExpectedScore",
           "PosteriorBoundaries", "SampleList", "poisson_line", "poisson_expected_hits", "poisson_at_rate",
           "poisson_at_fp", "PoissonLine", "HumanSegmentation", "simulate_keypresses", "KeyPresses",
           "LabelAnnotation", "label_boundary_times", "load_human", "parse_labels", "parse_times_csv",
           "presses_to_events", "read_keypress_json", "read_label_file", "read_times_csv"]
from .machine import MachineOutput, load_machine
from .report import evaluate

__all__ += ["MachineOutput", "load_machine", "evaluate"]
