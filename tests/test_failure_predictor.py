"""FIRE's beta-consecutive failure rule and its adaptation, on hand-made D sequences."""

import pytest

from lerobot_fire.failure import FailurePredictor, first_prediction_step


def feed(predictor, scores):
    return [predictor.step(d) for d in scores]


def test_predicts_only_after_beta_consecutive_low_scores():
    p = FailurePredictor(threshold=0.5, beta=3)
    # a high score breaks the run; the prediction comes at the 3rd low score in a row
    assert feed(p, [0.4, 0.4, 0.9, 0.1, 0.2]) == [False] * 5
    assert p.step(0.3) is True
    # the run starts again after a prediction: 3 more low steps before the next one
    assert feed(p, [0.1, 0.1, 0.1]) == [False, False, True]


def test_threshold_is_strict():
    p = FailurePredictor(threshold=0.5, beta=1)
    assert p.step(0.5) is False
    assert p.step(0.4999) is True


def test_reset_forgets_the_run_but_keeps_beta():
    p = FailurePredictor(beta=2)
    p.step(0.1)
    p.false_positive()
    p.reset()
    assert p.beta == 3
    assert feed(p, [0.1, 0.1, 0.1]) == [False, False, True]


def test_adaptation_false_positive_and_negative_never_below_one():
    p = FailurePredictor(beta=20, delta_fp=1, delta_fn=3)
    p.false_positive()
    p.false_positive()
    assert p.beta == 22
    for _ in range(10):
        p.false_negative()
    assert p.beta == 1
    p.false_positive()
    assert p.beta == 2


def test_state_round_trip():
    p = FailurePredictor(beta=5)
    p.false_negative()
    p.step(0.1)
    q = FailurePredictor(beta=5)
    q.load_state_dict(p.state_dict())
    assert (q.beta, q.low_steps) == (2, 1)


def test_first_prediction_step_matches_the_rule():
    scores = [0.9, 0.2, 0.2, 0.8, 0.1, 0.1, 0.1, 0.1]
    assert first_prediction_step(scores, beta=3) == 6
    assert first_prediction_step(scores, beta=5) is None
    assert first_prediction_step(scores, beta=1) == 1


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"threshold": 0.0}, "threshold must be in \\(0, 1\\)"),
        ({"threshold": 1.2}, "threshold must be in \\(0, 1\\)"),
        ({"beta": 0}, "beta must be a whole number >= 1"),
        ({"beta": 2.5}, "beta must be a whole number >= 1"),
        ({"delta_fp": -1}, "delta_fp must be a whole number >= 0"),
        ({"delta_fn": -2}, "delta_fn must be a whole number >= 0"),
    ],
)
def test_bad_settings_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FailurePredictor(**kwargs)


def test_nan_score_is_an_error():
    with pytest.raises(ValueError, match="NaN"):
        FailurePredictor().step(float("nan"))
