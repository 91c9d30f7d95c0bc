"""core/fcurve_eval.py on curves whose values are known in closed form (Blender's own evaluation
is compared in test_action_sampler.py)."""
from __future__ import annotations

import numpy as np
import pytest

from r2et_blender.core import fcurve_eval as E


def test_linear_constant_extrapolation_and_one_key_curves():
    counts = [3, 2, 1]
    co = [(0.0, 0.0), (10.0, 5.0), (20.0, -5.0),   # linear
          (0.0, 1.0), (4.0, 3.0),                   # constant
          (7.0, 2.5)]                               # one key: a constant everywhere
    ipo = [E.LINEAR, E.LINEAR, E.LINEAR, E.CONSTANT, E.CONSTANT, E.LINEAR]
    t = np.array([-3.0, 0.0, 2.5, 10.0, 15.0, 20.0, 30.0])
    out = E.evaluate(counts, co, t, ipo)
    np.testing.assert_allclose(out[0], [0.0, 0.0, 1.25, 5.0, 0.0, -5.0, -5.0])
    np.testing.assert_allclose(out[1], [1.0, 1.0, 1.0, 3.0, 3.0, 3.0, 3.0])
    np.testing.assert_allclose(out[2], 2.5)


def test_a_time_within_the_threshold_of_a_key_takes_its_value():
    out = E.evaluate([2], [(0.0, 0.0), (1.0, 1.0)], [0.5 * E.EXACT_FRAMES, 1.0 - 0.5 * E.EXACT_FRAMES, 0.5], [E.LINEAR] * 2)
    np.testing.assert_allclose(out[0], [0.0, 1.0, 0.5])


def test_bezier_with_handles_at_thirds_is_the_straight_line():
    co = np.array([(0.0, 0.0), (3.0, 6.0)])
    left = np.array([(-1.0, -2.0), (2.0, 4.0)])
    right = np.array([(1.0, 2.0), (4.0, 8.0)])
    t = np.linspace(0.0, 3.0, 13)
    out = E.evaluate([2], co, t, [E.BEZIER, E.BEZIER], left, right)
    np.testing.assert_allclose(out[0], 2.0 * t, atol=1e-9)


def test_bezier_flat_handles_ease_in_and_out():
    """Handles level with their keys at a third of the segment: x(u) = 3u(1−u)²·1 + 3u²(1−u)·2 + u³·3 = 3u
    (time linear in u) and y(u) = 3u²(1−u) + u³ = u²(3 − 2u), the smoothstep."""
    co = np.array([(0.0, 0.0), (3.0, 1.0)])
    left, right = np.array([(-1.0, 0.0), (2.0, 1.0)]), np.array([(1.0, 0.0), (4.0, 1.0)])
    t = np.linspace(0.0, 3.0, 31)
    u = t / 3.0
    out = E.evaluate([2], co, t, [E.BEZIER, E.BEZIER], left, right)
    np.testing.assert_allclose(out[0], u * u * (3 - 2 * u), atol=1e-9)


def test_supported_ignores_the_last_key_of_each_curve():
    elastic = 9
    assert E.supported([E.LINEAR, E.BEZIER, elastic], [3])
    assert not E.supported([E.LINEAR, elastic, E.LINEAR], [3])
    assert E.supported([E.LINEAR, elastic, E.CONSTANT, elastic], [2, 2])


def test_bad_counts_are_refused():
    with pytest.raises(ValueError):
        E.evaluate([2, 0], [(0.0, 0.0), (1.0, 1.0)], [0.5])
    with pytest.raises(ValueError):
        E.evaluate([2], [(0.0, 0.0), (1.0, 1.0)], [0.5], [E.BEZIER, E.BEZIER])  # no handles
