"""Seeded bootstrap by agent resampling: determinism, and the spread it should have."""

from __future__ import annotations

import math

import numpy as np

from longcomp_bench.evaluation.bootstrap import bootstrap_balanced, percentile_interval, resampled_means


def _data(n: int = 600, seed: int = 0):
    rng = np.random.default_rng(seed)
    values = rng.gamma(2.0, 1.5, size=(n, 4))
    classes = np.array(["easy", "medium", "hard", "none"])[rng.integers(0, 4, n)]
    return values, classes


def test_same_seed_same_replicates_other_seed_or_stream_differ():
    values, classes = _data()
    a = bootstrap_balanced(values, classes, n_replicates=200, seed=3, stream="test_seen")
    b = bootstrap_balanced(values, classes, n_replicates=200, seed=3, stream="test_seen")
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(
        a, bootstrap_balanced(values, classes, n_replicates=200, seed=4, stream="test_seen")
    )
    assert not np.array_equal(
        a, bootstrap_balanced(values, classes, n_replicates=200, seed=3, stream="test_unseen")
    )


def test_resampled_means_have_the_standard_error_of_the_mean():
    rng = np.random.default_rng(1)
    values = rng.normal(10.0, 2.0, size=(400, 1))
    reps = resampled_means(values, 2000, rng)[:, 0]
    assert abs(reps.mean() - values.mean()) < 0.03
    expected_se = values.std() / math.sqrt(len(values))
    assert abs(reps.std() / expected_se - 1.0) < 0.1


def test_constant_values_give_a_degenerate_interval():
    values = np.full((30, 4), 2.5)
    reps = bootstrap_balanced(values, np.array(["easy"] * 30), n_replicates=50)
    assert np.allclose(reps, 2.5)
    np.testing.assert_allclose(percentile_interval(reps[:, 0]), (2.5, 2.5))


def test_interval_brackets_the_balanced_estimate():
    values, classes = _data(900)
    point = np.mean([values[classes == c, 1].mean() for c in ("easy", "medium", "hard")])
    lo, hi = percentile_interval(bootstrap_balanced(values, classes, n_replicates=500)[:, 1])
    assert lo < point < hi


def test_no_class_agents_do_not_enter_and_empty_input_is_nan():
    values, classes = _data(200)
    classes[:] = "none"
    reps = bootstrap_balanced(values, classes, n_replicates=10)
    assert np.isnan(reps).all()
    assert all(math.isnan(x) for x in percentile_interval(reps[:, 0]))


def test_replicates_do_not_depend_on_threads():
    values, classes = _data(300)
    one = bootstrap_balanced(values, classes, n_replicates=130, seed=2, stream="s", threads=1)
    three = bootstrap_balanced(values, classes, n_replicates=130, seed=2, stream="s", threads=3)
    np.testing.assert_array_equal(one, three)


def test_replicates_average_the_given_classes_only():
    values, classes = _data(900)
    chosen = ("easy", "medium")
    reps = bootstrap_balanced(values, classes, n_replicates=300, seed=5, classes=chosen)
    point = np.mean([values[classes == c, 1].mean() for c in chosen])
    lo, hi = percentile_interval(reps[:, 1])
    assert lo < point < hi
    # A hard class far away moves every replicate of the default (its non-empty classes), not these.
    shifted = values.copy()
    shifted[classes == "hard"] += 100.0
    np.testing.assert_array_equal(
        reps, bootstrap_balanced(shifted, classes, n_replicates=300, seed=5, classes=chosen)
    )
    assert (bootstrap_balanced(shifted, classes, n_replicates=300, seed=5)[:, 1] > 30.0).all()
    # The default draws exactly as the paper's rule did: the classes present, in class order.
    np.testing.assert_array_equal(
        bootstrap_balanced(values, classes, n_replicates=60, seed=1),
        bootstrap_balanced(values, classes, n_replicates=60, seed=1, classes=("easy", "medium", "hard")),
    )


def test_a_class_without_agents_or_no_class_gives_nan():
    values, classes = _data(200)
    classes[classes == "hard"] = "easy"
    assert np.isnan(bootstrap_balanced(values, classes, n_replicates=5, classes=("easy", "hard"))).all()
    assert np.isnan(bootstrap_balanced(values, classes, n_replicates=5, classes=())).all()
