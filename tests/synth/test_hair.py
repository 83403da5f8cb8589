"""Per-person hair volume (pica_mi.synth.hair): drawn per seed, outwards over the scalp only,
starting at the hairline, inside PVA's volume."""
import numpy as np
import pytest

from pica_mi.synth.hair import (HairVolume, displace_hair, hair_volume, hair_weights,
                                scalp_center)


@pytest.fixture(scope="module")
def head():
    from pica_mi.head import load_head

    return load_head("procedural")


def _displaced(head, seed):
    v = head.vertices.astype(np.float64)
    vol = hair_volume(seed)
    w = hair_weights(v, head.parts["hair"], vol.ramp_mm)
    c = scalp_center(v, head.parts["hair"])
    return v, w, c, vol, displace_hair(v, w, c, vol)


def test_hair_volume_is_deterministic_and_varied():
    a, b = hair_volume(3), hair_volume(3)
    assert a.to_json() == b.to_json()
    drawn = [hair_volume(s) for s in range(30)]
    assert len({round(h.base_mm, 6) for h in drawn}) == 30
    assert {len(h.amplitudes_mm) for h in drawn} == {1, 2, 3}
    for h in drawn:
        assert 2.0 <= h.base_mm <= 10.0
        assert np.all((h.amplitudes_mm >= 5.0) & (h.amplitudes_mm <= 30.0))
        np.testing.assert_allclose(np.linalg.norm(h.directions, axis=1), 1.0, atol=1e-12)
        # lobes stay off the face (+Z) and below 40 degrees of elevation
        assert np.all(h.directions[:, 2] <= np.cos(np.radians(60)) + 1e-9)
        assert np.all(h.directions[:, 1] <= np.sin(np.radians(40)) + 1e-9)


def test_thickness_peaks_towards_a_lobe():
    vol = HairVolume(base_mm=4.0, directions=np.array([[1.0, 0.0, 0.0]]),
                     amplitudes_mm=np.array([20.0]), widths=np.array([0.5]))
    t = vol.thickness(np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0]]))
    assert t[0] == pytest.approx(24.0)
    assert 4.0 < t[1] < 4.5 and t[2] == pytest.approx(4.0, abs=0.01)
    big = HairVolume(base_mm=10.0, directions=np.array([[1.0, 0, 0]] * 3),
                     amplitudes_mm=np.array([30.0] * 3), widths=np.array([0.5] * 3))
    assert big.thickness(np.array([[1.0, 0, 0]]))[0] == pytest.approx(big.max_thickness_mm)


def test_only_hair_vertices_move_outwards(head):
    v, w, c, vol, d = _displaced(head, 5)
    hair = np.zeros(len(v), bool)
    hair[head.parts["hair"]] = True
    moved = np.linalg.norm(d - v, axis=1)
    assert np.all(moved[~hair] == 0.0)
    assert moved[hair].max() > 10.0
    # outwards: further from the scalp centre by exactly the distance moved
    r0 = np.linalg.norm(v - c, axis=1)
    r1 = np.linalg.norm(d - c, axis=1)
    np.testing.assert_allclose(r1 - r0, moved, atol=1e-6)
    assert moved.max() <= vol.max_thickness_mm + 1e-9
    # the hairline ramp: vertices next to the face barely move
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(v[~hair]).query(v[hair])
    assert np.all(moved[hair][dist < 1e-6] == 0.0)
    assert np.all(moved[hair][dist < 0.2 * vol.ramp_mm] < 0.2 * vol.max_thickness_mm)


def test_hair_stays_inside_the_volume(head):
    for seed in range(12):
        v, w, c, vol, d = _displaced(head, seed)
        inside = np.all(np.abs(v) <= vol.max_extent_mm, axis=1)
        assert np.all(np.abs(d[inside]) <= vol.max_extent_mm + 1e-6)


def test_seam_copies_move_together(head):
    """The direction is a function of the position, so duplicated vertices (UV seams) move
    together."""
    v, w, c, vol, _ = _displaced(head, 2)
    k = head.parts["hair"][len(head.parts["hair"]) // 2]
    twins = np.stack([v[k], v[k]])
    out = displace_hair(twins, np.array([w[k], w[k]]), c, vol)
    np.testing.assert_array_equal(out[0], out[1])


def test_hair_weights_edge_cases():
    v = np.random.default_rng(0).normal(size=(20, 3))
    assert np.all(hair_weights(v, np.array([], np.int64), 10.0) == 0)
