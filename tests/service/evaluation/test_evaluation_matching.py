"""The paper's hit / miss / false-positive measure on hand-computed point sets."""
import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from actseg.service.evaluation import match_boundaries, score_point_sets


def test_hand_case_hits_misses_false_positives():
    # 1.0 pairs with 1.2 (0.2 s), 2.1 with 2.0 (0.1 s); 5.0 has no partner; 3.0 is never reached.
    s = score_point_sets([5.0, 1.0, 2.1], [1.2, 2.0, 3.0], duration=10.0, window=0.25)
    assert (s.hits, s.misses, s.false_positives) == (2, 1, 1)
    assert s.hit_rate == pytest.approx(2 / 3)
    assert s.fp_per_s == pytest.approx(0.1)
    assert s.machine_rate == pytest.approx(0.3)


def test_window_is_closed_and_frame_exact():
    # 30 frames at 120 Hz is exactly 0.25 s; i*dt round-off must not turn it into a miss
    dt = 1 / 120
    assert match_boundaries([130 * dt], [100 * dt]).hits == 1
    assert match_boundaries([0.1 + 0.2 + 0.25], [0.3]).hits == 1      # 0.30000000000000004 + 0.25
    assert match_boundaries([1.2501], [1.0]).hits == 0
    assert match_boundaries([0.7499], [1.0]).hits == 0
    assert match_boundaries([1.3], [1.0], window=0.3).hits == 1


def test_maximum_matching_beats_nearest_greedy():
    # human 0.0 and 0.3; machine 0.2 and 0.5. Nearest-first pairs 0.2-0.3 and strands 0.5.
    assert match_boundaries([0.2, 0.5], [0.0, 0.3]).hits == 2
    r = match_boundaries([0.2, 0.5], [0.0, 0.3], rule="nearest")
    assert (r.hits, r.misses, r.false_positives) == (1, 1, 1)
    assert r.pairs.tolist() == [[0, 1]]


def test_ties_go_to_the_earlier_human_boundary():
    # 0.5 is 0.125 s from both 0.375 and 0.625 (exact binary fractions): both rules take 0.375, so 0.75 can
    # still take 0.625
    for rule in ("maximum", "nearest"):
        r = match_boundaries([0.5, 0.75], [0.375, 0.625], rule=rule)
        assert r.hits == 2
        assert r.pairs.tolist() == [[0, 0], [1, 1]]
    # a single machine boundary between two equidistant human ones: one hit, one miss
    r = match_boundaries([0.5], [0.375, 0.625])
    assert (r.hits, r.misses, r.false_positives) == (1, 1, 0)
    assert r.pairs.tolist() == [[0, 0]]


def test_duplicates_are_separate_boundaries():
    r = match_boundaries([1.0, 1.0], [1.1])
    assert (r.hits, r.misses, r.false_positives) == (1, 0, 1)
    r = match_boundaries([1.0], [1.1, 1.1])
    assert (r.hits, r.misses, r.false_positives) == (1, 1, 0)
    r = match_boundaries([1.0, 1.0], [1.1, 0.9])
    assert r.hits == 2


def test_empty_sets():
    r = match_boundaries([], [1.0, 2.0])
    assert (r.hits, r.misses, r.false_positives) == (0, 2, 0)
    assert r.hit_rate == 0.0
    r = match_boundaries([1.0], [])
    assert (r.hits, r.misses, r.false_positives) == (0, 0, 1)
    assert np.isnan(r.hit_rate)


def _brute_max_matching(m, h, w):
    adj = csr_matrix((np.abs(np.subtract.outer(m, h)) <= w + 1e-9).astype(np.int8))
    return int((maximum_bipartite_matching(adj, perm_type="column") >= 0).sum())


def test_greedy_equals_maximum_bipartite_matching_and_is_order_free():
    rng = np.random.default_rng(0)
    for _ in range(300):
        m = np.round(rng.uniform(0, 5, rng.integers(0, 15)), 2)  # 0.01 s grid: many exact ties
        h = np.round(rng.uniform(0, 5, rng.integers(0, 15)), 2)
        best = _brute_max_matching(m, h, 0.25) if m.size and h.size else 0
        assert match_boundaries(m, h).hits == best
        assert match_boundaries(-m, -h).hits == best      # walking backwards in time
        assert match_boundaries(h, m).hits == best        # from the human side
        assert match_boundaries(m, h, rule="nearest").hits <= best


def test_pairs_are_within_window_and_one_to_one():
    rng = np.random.default_rng(1)
    m, h = rng.uniform(0, 20, 40), rng.uniform(0, 20, 30)
    r = match_boundaries(m, h)
    assert len(set(r.pairs[:, 0])) == len(set(r.pairs[:, 1])) == r.hits
    assert np.all(np.abs(r.machine_times[r.pairs[:, 0]] - r.human_times[r.pairs[:, 1]]) <= 0.25 + 1e-9)


def test_bad_arguments():
    with pytest.raises(ValueError):
        match_boundaries([1.0], [1.0], window=-0.1)
    with pytest.raises(ValueError):
        match_boundaries([np.nan], [1.0])
    with pytest.raises(ValueError):
        score_point_sets([1.0], [1.0], duration=0.0)
    with pytest.raises(ValueError):
        match_boundaries([1.0], [1.0], rule="hungarian")
