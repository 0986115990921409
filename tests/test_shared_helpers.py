"""Helpers that replaced duplicated code (docs/notes/s4-dedupe.md), checked against their definitions:
cdpr_model.types.finite_vector, cdpr_collision.detector.ContactInterval and
cdpr_collision.signature.closest_signatures."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_collision.detector import ContactInterval, InvalidInput, validate_vector
from cdpr_collision.estimation import EstimatorInputError, StateEstimator
from cdpr_collision.signature import closest_signatures
from cdpr_model.scenario import load_scenario
from cdpr_model.types import finite_vector


def test_finite_vector_returns_floats_and_names_the_field_in_the_given_error():
    out = finite_vector([1, 2, 3], "p", 3)
    assert out.dtype == np.float64 and out.tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match=r"^p: expected 3 values, got shape \(2,\)$"):
        finite_vector([1, 2], "p", 3)
    with pytest.raises(InvalidInput, match=r"^lengths: non-finite value$"):
        validate_vector([0.0, np.inf], "lengths", 2)
    with pytest.raises(InvalidInput, match="expected 2 values"):
        validate_vector([[0.0, 1.0]], "lengths", 2)  # (1, 2) is not (2,)


def test_the_estimator_rejects_a_bad_sample_with_its_own_error():
    scenario = load_scenario("reference")
    m = scenario.robot.cable_count
    estimator = StateEstimator(scenario.robot, np.concatenate((scenario.start_position, scenario.start_orientation)))
    with pytest.raises(EstimatorInputError, match=r"^tensions: non-finite value$"):
        estimator.update(0.0, np.ones(m), np.zeros(m), np.full(m, np.nan))
    assert not issubclass(EstimatorInputError, InvalidInput)  # each core keeps its own error


def test_contact_interval_follows_onset_and_end_by_its_definition():
    interval = ContactInterval()
    reported = [None, 10, 10, None, None, 50, 60, None]  # onset [ns] reported at each step, None = no contact
    seen = []
    for step, onset in enumerate(reported):
        stamp = 100 * step
        seen.append((interval.update(onset, stamp), interval.onset, interval.end))
    assert seen == [
        (False, 0, 0),  # nothing yet
        (True, 10, 0),  # onset; end cleared while in contact
        (True, 10, 0),
        (False, 10, 300),  # first step without a contact ends it at that step's stamp
        (False, 10, 300),  # the last interval is kept
        (True, 50, 0),  # a new contact restarts it
        (True, 60, 0),  # a re-reported onset replaces the old one
        (False, 60, 700),
    ]


def test_closest_signatures_matches_a_pairwise_loop():
    rng = np.random.default_rng(4)
    signatures = rng.normal(size=(5, 8))
    signatures[:, 3] = 2.0 * signatures[:, 1]  # cable 4 is cable 2 scaled: cosine 1
    norms, closest, cosine = closest_signatures(signatures)
    m = signatures.shape[1]
    for i in range(m):
        cos = [
            signatures[:, i] @ signatures[:, j] / np.linalg.norm(signatures[:, i]) / np.linalg.norm(signatures[:, j])
            for j in range(m)
        ]
        cos[i] = -np.inf
        assert closest[i] == int(np.argmax(cos))
        assert cosine[i] == pytest.approx(max(cos), abs=1e-12)
        assert norms[i] == pytest.approx(np.linalg.norm(signatures[:, i]), rel=1e-12)
    assert closest[1] == 3 and closest[3] == 1 and cosine[1] == pytest.approx(1.0, abs=1e-12)
