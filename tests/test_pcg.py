"""The compiled PCG64 draws against numpy's default_rng, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from moirs_gym.pcg import random, words


def test_draws_are_numpys():
    rng = np.random.default_rng(3)
    edges = [0, 1, 2**32 - 1, 2**32, 2**63, 2**64 - 1]  # one entropy word or two, the top bit
    seeds = (
        edges
        + [int(s) for s in rng.integers(0, 2**63, 300, dtype=np.int64)]
        + [int(s) for s in rng.integers(0, 2**32, 100)]
    )
    for s in seeds:
        np.testing.assert_array_equal(random(s, 101), np.random.default_rng(s).random(101), err_msg=f"seed {s}")


def test_entropy_out_of_range():
    for bad in (-1, 2**64):
        with pytest.raises(ValueError, match="entropy"):
            words(bad)
