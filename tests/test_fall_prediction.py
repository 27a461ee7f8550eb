"""D as a fall predictor (issue 24, point 1): the ROC AUC and reliability of per-frame predictions."""

from __future__ import annotations

import numpy as np
import pytest

from choreo.training.fall_prediction import BINS, auc_from_histogram, histogram, reliability, roc_auc


def test_roc_auc_on_a_small_fixture():
    labels = np.array([0, 0, 1, 1, 0, 1])
    assert roc_auc([0.1, 0.2, 0.8, 0.9, 0.3, 0.7], labels) == 1.0  # every fall above every stand
    assert roc_auc([0.9, 0.8, 0.1, 0.2, 0.7, 0.3], labels) == 0.0
    # one inversion of 9 pairs: a fallen frame (0.25) below one standing frame (0.3)
    assert roc_auc([0.1, 0.2, 0.8, 0.9, 0.3, 0.25], labels) == pytest.approx(8 / 9)
    assert roc_auc([0.5] * 6, labels) == pytest.approx(0.5)  # ties count half
    assert np.isnan(roc_auc([0.1, 0.2], [0, 0]))


def test_the_histogram_form_matches_the_exact_auc_and_honours_the_mask():
    rng = np.random.default_rng(0)
    labels = rng.random(5000) < 0.3
    scores = np.clip(rng.normal(0.35 + 0.3 * labels, 0.2), 0, 1)
    exact = roc_auc(scores, labels)
    assert 0.8 < exact < 0.9
    hist = histogram(scores, labels)
    assert hist.shape == (2, BINS) and hist.sum() == 5000 and hist[1].sum() == labels.sum()
    assert auc_from_histogram(hist) == pytest.approx(exact, abs=2e-3)
    mask = np.arange(5000) < 1000
    assert histogram(scores, labels, mask).sum() == 1000
    assert auc_from_histogram(histogram(scores, labels, mask)) == pytest.approx(roc_auc(scores[:1000], labels[:1000]),
                                                                                abs=2e-3)


def test_reliability_of_a_calibrated_and_an_overconfident_predictor():
    rng = np.random.default_rng(1)
    probs = rng.random(200_000)
    calibrated = histogram(probs, rng.random(200_000) < probs)
    for row in reliability(calibrated):
        assert row["observed"] == pytest.approx(row["predicted"], abs=0.02)
    assert sum(r["frames"] for r in reliability(calibrated)) == 200_000
    flat = histogram(probs, rng.random(200_000) < 0.5)  # says anything, falls half the time
    rows = reliability(flat)
    assert rows[0]["observed"] == pytest.approx(0.5, abs=0.02) and rows[-1]["observed"] == pytest.approx(0.5, abs=0.02)
