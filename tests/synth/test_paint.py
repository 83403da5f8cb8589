"""The shared painting helpers of pica_mi.synth.paint."""
from __future__ import annotations

import numpy as np

from pica_mi.synth.paint import (Noise, gauss, mix, resolved, smoothstep, softplus, sphere_fit,
                                 texel_footprint)


def test_ramps_and_blends():
    x = np.array([-1.0, 0.0, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(smoothstep(0.0, 1.0, x), [0, 0, 0.5, 1, 1])
    np.testing.assert_allclose(smoothstep(1.0, 0.0, x), [1, 1, 0.5, 0, 0])
    assert softplus(-50.0, 1.0) < 1e-12 and abs(softplus(50.0, 1.0) - 50.0) < 1e-9
    assert gauss(0.0) == 1.0
    a, b = np.zeros((3, 3)), np.ones(3)
    np.testing.assert_allclose(mix(a, b, [0.0, 0.25, 1.0]), [[0] * 3, [0.25] * 3, [1] * 3])
    assert resolved(1.0, None) == 1.0
    np.testing.assert_allclose(resolved(1.0, np.array([0.1, 2.0])), [1.0, 0.0])


def test_noise_is_deterministic_and_bounded():
    rng = np.random.default_rng(0)
    p = rng.uniform(-50, 50, (500, 3))
    n1 = Noise(rng.uniform(-1000, 1000, (16, 3)), 12345)
    n2 = Noise(n1.offsets.copy(), 12345)
    v = n1.value(p, layer=3)
    assert v.shape == (500,) and v.min() >= 0.0 and v.max() <= 1.0
    np.testing.assert_array_equal(v, n2.value(p, layer=3))
    assert not np.array_equal(v, n1.value(p, layer=4))
    s = n1.spots(p, 2.0, 0.5, 0.3, 0.8, layer=1)
    assert s.min() >= 0.0 and s.max() <= 1.0 and (s > 0).any()
    a, b = rng.uniform(0, 7, 100), rng.uniform(0, 5, 100)
    np.testing.assert_allclose(n1.periodic(a, b, 7, layer=2), n1.periodic(a + 7.0, b, 7, layer=2))


def test_sphere_fit_and_footprint():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c, r = sphere_fit(np.array([1.0, -2.0, 3.0]) + 11.0 * d)
    np.testing.assert_allclose(c, [1.0, -2.0, 3.0], atol=1e-9)
    assert abs(r - 11.0) < 1e-9
    S = 8
    yy, xx = np.mgrid[0:S, 0:S].astype(float)
    pos = np.stack([0.5 * xx, 0.5 * yy, np.zeros_like(xx)], axis=-1)
    fp = texel_footprint(pos, np.ones((S, S), bool))
    np.testing.assert_allclose(fp, 0.5)
