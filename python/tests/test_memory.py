"""A pair too large for the memory is refused with ValueError before any copy
of it is made, instead of aborting the interpreter (issue 36)."""

import numpy as np
import pytest


def huge(shape):
    """An array of `shape` that costs 3 bytes: every element is one sample."""
    return np.broadcast_to(np.full((1, 1, 3), 7, np.uint8), shape)


@pytest.mark.parametrize("method", ["disparity", "infer"])
def test_a_huge_pair_is_refused_with_value_error(model, method):
    image = huge((40000, 40000, 3))
    with pytest.raises(ValueError, match=r"^40000x40000 needs about [0-9.]+ GiB; .* allows "):
        getattr(model, method)(image, image, iters=1)


def test_the_model_still_runs_after_a_refusal(model):
    image = huge((40000, 40000, 3))
    with pytest.raises(ValueError):
        model.disparity(image, image, iters=1)
    small = np.ascontiguousarray(huge((32, 64, 3)))
    assert model.disparity(small, small, iters=1).shape == (32, 64)
