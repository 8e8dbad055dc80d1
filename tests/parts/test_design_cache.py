"""The STARHMM parts' per-batch design matrices (``design_T``) and the M-step in weight layout."""

import numpy as np
import pytest

from contacthmm.errors import ModelError
from contacthmm.models.design import Design
from contacthmm.models.switching import SwitchingModel
from contacthmm.sim import push_dataset

FEATURES = "box-hand, desired-hand, mass"


@pytest.fixture(scope="module")
def fitted():
    data = push_dataset(0, masses=(0.5, 1.5), positions=(0.1, 0.3), n_steps=40)
    model = SwitchingModel("starhmm-ee", 2, features=FEATURES, random_state=0, max_iter=3).fit(data)
    return model, Design.from_trajectories(data, features=FEATURES).batch(data)


def test_design_T_is_the_transposed_design_matrix_and_computed_once(fitted):
    model, batch = fitted
    part = model.transitions_
    nxt = part.design_T(batch, "next")
    assert nxt.flags.c_contiguous and nxt.shape == (part.n_features + 1, len(batch.next_rows))
    np.testing.assert_array_equal(nxt, part._phi(batch.features[batch.next_rows]).T)
    both = part.design_T(batch, "all")
    np.testing.assert_array_equal(both[:, :nxt.shape[1]], nxt)
    np.testing.assert_array_equal(both[:, nxt.shape[1]:], part._phi(batch.features[batch.first_rows]).T)
    assert part.design_T(batch, "next") is nxt                      # cached on the batch
    with pytest.raises(ModelError, match="rows must be"):
        part.design_T(batch, "prev")


def test_fit_weights_equals_the_posterior_m_step(fitted):
    model, batch = fitted
    part = model.transitions_
    post = model._e_step(model.parts_, batch)
    a, b = type(part).from_dict(part.to_dict()), type(part).from_dict(part.to_dict())
    a.m_step(batch, post)
    stay = np.maximum(post.gamma[batch.prev_rows] - post.q_term, 0.0)
    b.fit_weights(batch, np.ascontiguousarray(stay.T), np.ascontiguousarray(post.q_term.T),
                  np.ascontiguousarray(np.vstack([post.q_init, post.first_gamma]).T))
    np.testing.assert_array_equal(a.theta_term_, b.theta_term_)
    np.testing.assert_array_equal(a.theta_init_, b.theta_init_)
    with pytest.raises(ModelError, match="do not fit"):
        b.fit_weights(batch, stay, post.q_term.T, post.q_init.T)
