"""Convention pins for vipr.core.geometry (docs/design.md §2)."""

import math

import pytest
import torch

from vipr.core import geometry as g


def random_quaternions(n: int, generator: torch.Generator) -> torch.Tensor:
    return g.quaternion_hemisphere(g.quaternion_normalize(torch.randn(n, 4, dtype=torch.float64, generator=generator)))


@pytest.fixture
def generator() -> torch.Generator:
    return torch.Generator().manual_seed(0)


def rotation_about_z(angle_rad: float) -> torch.Tensor:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def test_quaternion_order_is_wxyz():
    # A 90° turn about z: (w, x, y, z) = (cos 45°, 0, 0, sin 45°).
    q = g.matrix_to_quaternion(rotation_about_z(math.pi / 2))
    expected = torch.tensor([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)], dtype=torch.float64)
    torch.testing.assert_close(q, expected)
    # It maps the x axis onto the y axis.
    torch.testing.assert_close(g.quaternion_rotate(q, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)),
                               torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))


def test_xyzw_misread_is_caught():
    q = g.matrix_to_quaternion(rotation_about_z(0.7))
    misread = q[[1, 2, 3, 0]]  # the same numbers read as if they were x, y, z, w
    assert g.orientation_error_deg(misread, q) > 30.0
    torch.testing.assert_close(g.quaternion_from_xyzw(g.quaternion_to_xyzw(q)), q)
    torch.testing.assert_close(g.quaternion_from_xyzw(misread), q)


def test_matrix_round_trip(generator):
    q = random_quaternions(100, generator)
    torch.testing.assert_close(g.matrix_to_quaternion(g.quaternion_to_matrix(q)), q)
    assert g.is_rotation_matrix(g.quaternion_to_matrix(q)).all()


def test_rotate_agrees_with_matrix(generator):
    q = random_quaternions(50, generator)
    v = torch.randn(50, 3, dtype=torch.float64, generator=generator)
    expected = (g.quaternion_to_matrix(q) @ v[..., None])[..., 0]
    torch.testing.assert_close(g.quaternion_rotate(q, v), expected)


def test_multiply_composes_rotations(generator):
    a, b = random_quaternions(20, generator), random_quaternions(20, generator)
    product = g.quaternion_to_matrix(g.quaternion_multiply(a, b))
    torch.testing.assert_close(product, g.quaternion_to_matrix(a) @ g.quaternion_to_matrix(b))
    identity = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    torch.testing.assert_close(g.quaternion_hemisphere(g.quaternion_multiply(a, g.quaternion_inverse(a))),
                               identity.expand(20, 4))


def test_hemisphere():
    q = torch.tensor([[-0.5, 0.5, 0.5, 0.5], [0.5, -0.5, 0.5, 0.5]])
    out = g.quaternion_hemisphere(q)
    assert (out[:, 0] >= 0).all()
    torch.testing.assert_close(out[0], -q[0])
    torch.testing.assert_close(out[1], q[1])


def test_q_and_minus_q_give_the_same_error_and_loss(generator):
    q = random_quaternions(10, generator)
    q_hat = random_quaternions(10, generator)
    torch.testing.assert_close(g.orientation_error_deg(q_hat, q), g.orientation_error_deg(q_hat, -q))
    torch.testing.assert_close(g.orientation_error_deg(q, -q), torch.zeros(10, dtype=torch.float64),
                               atol=1e-5, rtol=0)
    p, p_hat = torch.randn(10, 3, dtype=torch.float64), torch.randn(10, 3, dtype=torch.float64)
    torch.testing.assert_close(g.pose_loss(p_hat, q_hat, p, q), g.pose_loss(p_hat, q_hat, p, -q))


def test_relative_pose_definition():
    # Camera 0 turned 90° about world z; it moves 1 m along world +y, which is its own +x.
    q0 = g.matrix_to_quaternion(rotation_about_z(math.pi / 2))
    p0 = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    p1 = p0 + torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    dp, dq = g.relative_pose(p0, q0, p1, q0)
    torch.testing.assert_close(dp, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(dq, torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64))
    # dq is q0⁻¹ ⊗ q1: a further 30° turn about the camera's own z.
    q1 = g.matrix_to_quaternion(rotation_about_z(math.pi / 2 + math.pi / 6))
    _, dq = g.relative_pose(p0, q0, p1, q1)
    torch.testing.assert_close(dq, g.matrix_to_quaternion(rotation_about_z(math.pi / 6)))


def test_relative_pose_round_trip(generator):
    p0, p1 = torch.randn(2, 30, 3, dtype=torch.float64, generator=generator)
    q0, q1 = random_quaternions(30, generator), random_quaternions(30, generator)
    dp, dq = g.relative_pose(p0, q0, p1, q1)
    p1_again, q1_again = g.compose_relative_pose(p0, q0, dp, dq)
    torch.testing.assert_close(p1_again, p1)
    torch.testing.assert_close(q1_again, q1)
    # The displacement's length does not depend on the frame it is expressed in.
    torch.testing.assert_close(dp.norm(dim=-1), (p1 - p0).norm(dim=-1))


def test_pose_matrix_round_trip(generator):
    p, q = torch.randn(7, 3, dtype=torch.float64, generator=generator), random_quaternions(7, generator)
    matrix = g.pose_to_matrix(p, q)
    p_again, q_again = g.matrix_to_pose(matrix)
    torch.testing.assert_close(p_again, p)
    torch.testing.assert_close(q_again, q)
    # Camera-to-world: the camera's origin maps to its centre in the world.
    origin = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close((matrix @ origin)[..., :3], p)


def test_errors():
    p = torch.zeros(2, 3)
    p_hat = torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    torch.testing.assert_close(g.position_error(p_hat, p), torch.tensor([5.0, 0.0]))
    q = g.matrix_to_quaternion(rotation_about_z(0.0)[None].expand(2, 3, 3))
    q_hat = g.matrix_to_quaternion(torch.stack([rotation_about_z(math.radians(10)), rotation_about_z(math.radians(-170))]))
    torch.testing.assert_close(g.orientation_error_deg(q_hat, q.double()),
                               torch.tensor([10.0, 170.0], dtype=torch.float64))
    # Unnormalised predictions are normalised first.
    torch.testing.assert_close(g.orientation_error_deg(3.0 * q_hat, q.double()),
                               torch.tensor([10.0, 170.0], dtype=torch.float64))


def test_is_rotation_matrix_rejects_bad_matrices():
    good = rotation_about_z(0.3)
    reflection = good.clone()
    reflection[:, 0] *= -1
    scaled = 2.0 * good
    nan = good.clone()
    nan[0, 0] = float("nan")
    assert g.is_rotation_matrix(torch.stack([good, reflection, scaled, nan])).tolist() == [True, False, False, False]


def test_shape_errors_name_the_shape():
    with pytest.raises(ValueError, match=r"\(\*, 4\).*\(3, 3\)"):
        g.quaternion_normalize(torch.zeros(3, 3))
    with pytest.raises(ValueError, match=r"\(\*, 3, 3\)"):
        g.matrix_to_quaternion(torch.zeros(4, 4))


def test_loss_gradcheck_float64(generator):
    p = torch.randn(4, 3, dtype=torch.float64, generator=generator)
    q = random_quaternions(4, generator)
    p_hat = torch.randn(4, 3, dtype=torch.float64, generator=generator, requires_grad=True)
    q_hat = torch.randn(4, 4, dtype=torch.float64, generator=generator, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: g.pose_loss(a, b, p, q, alpha=1.0, beta=30.0), (p_hat, q_hat))
    assert torch.autograd.gradcheck(lambda a: g.position_error(a, p), (p_hat,))


def test_relative_pose_gradcheck_float64(generator):
    p0, p1 = torch.randn(2, 3, 3, dtype=torch.float64, generator=generator)
    q0 = random_quaternions(3, generator).requires_grad_()
    q1 = random_quaternions(3, generator).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: g.relative_pose(p0, a, p1, b), (q0, q1))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_loss_gradient_finite_at_target_and_near_zero(sign, generator):
    q = random_quaternions(3, generator)
    p = torch.randn(3, 3, dtype=torch.float64, generator=generator)
    for q_start in (sign * q, torch.full_like(q, 1e-12), torch.zeros_like(q)):
        q_hat = q_start.clone().requires_grad_()
        p_hat = p.clone().requires_grad_()
        g.pose_loss(p_hat, q_hat, p, q).backward()
        assert torch.isfinite(q_hat.grad).all() and torch.isfinite(p_hat.grad).all()
    q_hat = torch.zeros_like(q).requires_grad_()
    g.orientation_error_deg(q_hat, q).sum().backward()
    assert torch.isfinite(q_hat.grad).all()


def test_median_summary():
    pe = torch.tensor([1.0, 2.0, 3.0, 4.0])
    oe = torch.tensor([10.0, 20.0, 30.0, 40.0])
    summary = g.median_summary(pe, oe, ["a", "a", "b", "b"])
    assert summary["position_median_m"] == pytest.approx(2.5)
    assert summary["orientation_median_deg"] == pytest.approx(25.0)
    assert summary["sequences"]["a"]["position_median_m"] == pytest.approx(1.5)
    assert summary["sequences"]["b"]["orientation_median_deg"] == pytest.approx(35.0)
    with pytest.raises(ValueError, match="at least one"):
        g.median_summary(torch.zeros(0), torch.zeros(0))


def test_recall_counts_frames_within_both_thresholds():
    pe = torch.tensor([0.04, 0.04, 0.3, 6.0])
    oe = torch.tensor([4.0, 6.0, 1.0, 1.0])
    summary = g.median_summary(pe, oe, ["a", "a", "b", "b"], thresholds=((0.05, 5.0), (0.5, 5.0), (5.0, 10.0)))
    assert summary["recall"] == {"0.05m_5deg": 0.25, "0.5m_5deg": 0.5, "5m_10deg": 0.75}
    assert summary["sequences"]["b"]["recall"]["0.5m_5deg"] == 0.5
    assert set(g.median_summary(pe, oe)["recall"]) == {"0.05m_5deg", "0.25m_2deg", "0.5m_5deg", "5m_10deg"}
