import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from pocr_bench.sim import geometry


def _same_rotation(a, b):
    return np.allclose(a, b, atol=1e-9) or np.allclose(a, -np.asarray(b), atol=1e-9)


def test_hand_written_quaternion_math_matches_scipy():
    rng = np.random.default_rng(0)
    for _ in range(200):
        a, b = Rotation.random(2, random_state=int(rng.integers(1 << 30))).as_quat()
        vector, fraction = rng.normal(size=3), rng.uniform()
        np.testing.assert_allclose(
            geometry.rotate(a, vector), Rotation.from_quat(a).apply(vector), atol=1e-12
        )
        assert _same_rotation(
            geometry.quat_multiply(a, b), (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()
        )
        assert _same_rotation(
            geometry.slerp(a, b, fraction), Slerp([0, 1], Rotation.from_quat([a, b]))(fraction).as_quat()
        )
        expected = (Rotation.from_quat(a).inv() * Rotation.from_quat(b)).magnitude()
        assert abs(geometry.angle_between(a, b) - expected) < 1e-6
        np.testing.assert_allclose(
            geometry.to_local((1, 2, 3), a, geometry.compose((1, 2, 3), a, vector, (0, 0, 0, 1))[0]),
            vector,
            atol=1e-12,
        )
        np.testing.assert_allclose(geometry.quat_to_matrix(a), Rotation.from_quat(a).as_matrix(), atol=1e-12)
        # Both signs of a quaternion name one rotation: the shorter way round either way.
        for q in (a, -a):
            np.testing.assert_allclose(
                geometry.rotation_vector(q), Rotation.from_quat(a).as_rotvec(), atol=1e-12
            )
    assert geometry.canonical((0, 0, 0, -1))[3] == 1.0
    np.testing.assert_allclose(
        geometry.rotation_vector(Rotation.from_rotvec([1e-13, 0, 0]).as_quat()), [1e-13, 0, 0]
    )


def test_hand_written_cross_product_is_numpys_bit_for_bit():
    rng = np.random.default_rng(1)
    pairs = rng.normal(size=(2000, 2, 3)) * 10.0 ** rng.integers(-6, 6, size=(2000, 2, 1))
    for a, b in pairs:
        assert np.array_equal(geometry.cross(a, b), np.cross(a, b))
    rows = pairs.reshape(200, 10, 2, 3)  # the arm's Jacobian takes seven axes at once
    for block in rows:
        assert np.array_equal(geometry.cross(block[:, 0], block[:, 1]), np.cross(block[:, 0], block[:, 1]))
