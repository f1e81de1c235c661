"""The streaming evaluator: order, batching and sharding invariance; merge; self-description; atomicity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from eval_testdata import make_gt, predictions_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from longcomp_bench.errors import ConfigError, SubmissionError
from longcomp_bench.evaluation.evaluator import EvalConfig, Evaluator
from longcomp_bench.evaluation.metrics import agent_metrics
from longcomp_bench.evaluation.submission import Submission

CONFIG = EvalConfig(n_bootstrap=50, min_class_agents=5)  # tiny ground truth: a class enters with 5 agents
GT = make_gt(90)
SUB = predictions_for(GT, None, seed=2)  # every agent of both test splits


def _flatten(d, prefix=""):
    """Every number of a result dict, keyed by its path."""
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}/{k}"))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out.update(_flatten(v, f"{prefix}/{i}"))
    elif isinstance(d, (int, float)) and not isinstance(d, bool):
        out[prefix] = float(d)
    elif d is not None:
        out[prefix] = d
    return out


def _assert_results_close(a: dict, b: dict, tol: float = 1e-9) -> None:
    fa, fb = _flatten(a), _flatten(b)
    assert fa.keys() == fb.keys()
    for key in fa:
        if isinstance(fa[key], float):
            assert math.isclose(fa[key], fb[key], rel_tol=tol, abs_tol=tol), key
        else:
            assert fa[key] == fb[key], key


REFERENCE = Evaluator(GT, CONFIG).eval(SUB)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    n_cuts=st.integers(0, 12),
    n_evaluators=st.integers(1, 4),
    batch_agents=st.integers(1, 64),
)
def test_result_is_independent_of_order_batching_and_sharding(seed, n_cuts, n_evaluators, batch_agents):
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(SUB))
    cuts = np.sort(rng.choice(np.arange(1, len(SUB)), size=n_cuts, replace=False))
    owners = rng.integers(0, n_evaluators, size=n_cuts + 1)
    config = EvalConfig(n_bootstrap=50, block_agents=batch_agents, min_class_agents=5)
    evaluators = [Evaluator(GT, config) for _ in range(n_evaluators)]
    for owner, rows in zip(owners, np.split(order, cuts)):
        if len(rows):
            evaluators[owner].update(SUB.take(rows))
    merged = evaluators[0]
    for other in evaluators[1:]:
        merged.merge(other)
    _assert_results_close(merged.compute().to_dict(), REFERENCE)  # block_agents varies: no value may move


def test_reference_values_match_the_kernel_and_a_plain_mean():
    values = agent_metrics(SUB.trajectories, SUB.probabilities, GT.future, GT.future_valid).values
    split = REFERENCE["splits"]["test_unseen"]
    rows = (GT.split == "test_unseen") & GT.has_future
    assert split["n_scored"] == rows.sum()
    assert split["overall"]["min_ade"] == pytest.approx(values[rows, 0].mean(), rel=1e-12)
    # The classes with at least 5 scored agents in both test splits (the common rule).
    scored = {s: (GT.split == s) & GT.has_future for s in ("test_seen", "test_unseen")}
    classes = [
        c
        for c in ("easy", "medium", "hard")
        if all(((GT.difficulty_class == c) & r).sum() >= 5 for r in scored.values())
    ]
    assert classes and split["headline_classes"] == classes
    balanced = np.mean([values[rows & (GT.difficulty_class == c), 2].mean() for c in classes])
    assert split["headline"]["brier_min_fde"] == pytest.approx(balanced, rel=1e-12)
    assert split["n_excluded"] == ((GT.split == "test_unseen") & ~GT.has_future).sum()


def test_self_description_names_shapes_and_keys():
    ev = Evaluator(GT, CONFIG)
    text_in, text_out = ev.expected_input_format, ev.expected_output_format
    for token in (
        "scenario_id",
        "track_id",
        "(N, 6, 80, 2)",
        "(N, 6)",
        "test_seen, test_unseen",
        "global frame",
    ):
        assert token in text_in
    for token in ("headline", "by_composition", "worst_group", "gap", "miss_rate", "metres"):
        assert token in text_out


def test_eval_takes_a_plain_dict_and_leaves_state_alone():
    ev = Evaluator(GT, CONFIG, method=REFERENCE["method"])
    out = ev.eval(
        {
            "scenario_id": SUB.scenario_id,
            "track_id": SUB.track_id,
            "trajectories": SUB.trajectories,
            "probabilities": SUB.probabilities,
        }
    )
    _assert_results_close(out, REFERENCE)
    assert ev.num_submitted == 0


def test_failed_update_changes_nothing():
    ev = Evaluator(GT, CONFIG)
    ev.update(SUB.take(slice(0, 10)))
    traj = SUB.trajectories[10:20].copy()
    traj[4, 0, 0, 0] = np.nan
    bad = Submission(SUB.scenario_id[10:20], SUB.track_id[10:20], traj, SUB.probabilities[10:20], SUB.meta)
    with pytest.raises(SubmissionError, match="non-finite"):
        ev.update(bad)
    assert ev.num_submitted == 10
    with pytest.raises(SubmissionError, match="already scored"):
        ev.update(SUB.take(slice(5, 12)))
    assert ev.num_submitted == 10


def test_unknown_agents_and_missing_agents():
    ev = Evaluator(GT, CONFIG)
    foreign = Submission(
        np.array(["nope"]),
        np.array([1], dtype=np.int64),
        SUB.trajectories[:1],
        SUB.probabilities[:1],
        SUB.meta,
    )
    with pytest.raises(SubmissionError, match=r"1 agents are not in the ground truth .* \(nope, 1\)"):
        ev.update(foreign)
    ev.update(SUB.take(slice(0, 80)))
    with pytest.raises(SubmissionError, match="agents of split closed_world/test_seen are missing"):
        ev.compute()


def test_merge_rejects_overlap_and_other_ground_truth():
    a, b = Evaluator(GT, CONFIG), Evaluator(GT, CONFIG)
    a.update(SUB.take(slice(0, 10)))
    b.update(SUB.take(slice(5, 15)))
    with pytest.raises(SubmissionError, match="scored by both"):
        a.merge(b)
    with pytest.raises(ConfigError, match="different ground truths"):
        a.merge(Evaluator(make_gt(60), CONFIG))
    with pytest.raises(ConfigError, match="different configs"):
        a.merge(Evaluator(GT, EvalConfig(n_bootstrap=3)))
    # Execution options (threads, block and batch sizes) never block a merge.
    c = Evaluator(GT, EvalConfig(n_bootstrap=50, threads=2, block_agents=7, min_class_agents=5))
    c.update(SUB.take(slice(20, 30)))
    a.merge(c)
    assert a.num_submitted == 20


def test_torch_tensors_are_accepted():
    torch = pytest.importorskip("torch")
    ev = Evaluator(GT, CONFIG)
    ev.update(
        {
            "scenario_id": SUB.scenario_id,
            "track_id": torch.from_numpy(SUB.track_id),
            "trajectories": torch.from_numpy(SUB.trajectories),
            "probabilities": torch.from_numpy(SUB.probabilities),
        }
    )
    assert ev.num_submitted == len(SUB)


def test_config_is_checked():
    with pytest.raises(ConfigError):
        EvalConfig(n_bootstrap=-1)
    with pytest.raises(ConfigError):
        EvalConfig(confidence=1.5)
