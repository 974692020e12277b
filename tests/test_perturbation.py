"""Rotation of the fiber frame by a random angle field (lvuq.fibers.perturbation)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lvuq.errors import InputError
from lvuq.fibers.fields import FiberField, constant_field
from lvuq.fibers.kl import compute_kl, sample_fields
from lvuq.fibers.ldrb import ldrb
from lvuq.fibers.perturbation import rotate_frame, rotate_vectors
from lvuq.lv.geometry import lv_mesh


@pytest.fixture(scope="module")
def mesh():
    return lv_mesh("coarse")


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def assert_frames(field, atol=1e-12):
    for a in ("f", "s", "n"):
        np.testing.assert_allclose(np.linalg.norm(getattr(field, a), axis=1), 1.0, atol=atol)
    for a, b in (("f", "s"), ("f", "n"), ("s", "n")):
        np.testing.assert_allclose(_dot(getattr(field, a), getattr(field, b)), 0.0, atol=atol)
    np.testing.assert_allclose(_dot(np.cross(field.f, field.s), field.n), 1.0, atol=atol)  # right-handed


def test_rotated_ldrb_frames_orthonormal_right_handed(mesh):
    base = ldrb(mesh, 50, -40, -65, 25)
    angle = sample_fields(compute_kl(mesh, 0.5, 3.0), 1, 3)[0]
    out = rotate_frame(base, angle)
    assert isinstance(out, FiberField)
    assert_frames(out)
    # the transmural axis is fixed by the rotation: components along it do not change
    for a in ("f", "s", "n"):
        np.testing.assert_allclose(_dot(getattr(out, a), base.transmural),
                                   _dot(getattr(base, a), base.transmural), atol=1e-12)
    # the rotation angle between old and new fiber, seen about e2, is the field
    turned = np.arctan2(_dot(np.cross(base.f, out.f), base.transmural), _dot(base.f, out.f))
    np.testing.assert_allclose(turned, angle, atol=1e-12)
    assert out.phi is base.phi and out.transmural is base.transmural


def test_zero_field_returns_input_bitwise(mesh):
    base = ldrb(mesh, 50, -40, -65, 25)
    out = rotate_frame(base, np.zeros(mesh.n_vertices))
    for a in ("f", "s", "n"):
        assert getattr(out, a).tobytes() == getattr(base, a).tobytes()
    angle = np.zeros(mesh.n_vertices)
    angle[::2] = 0.3
    part = rotate_frame(base, angle)
    assert part.f[1::2].tobytes() == base.f[1::2].tobytes()
    assert not np.allclose(part.f[::2], base.f[::2])


def test_helix_angle_shifts_by_field_when_beta_zero(mesh):
    base = ldrb(mesh, 50, -40, 0, 0)
    angle = sample_fields(compute_kl(mesh, 0.5, 5.0), 1, 11)[0]
    out = rotate_frame(base, angle)

    def helix(field):
        return np.arctan2(_dot(field.f, base.longitudinal), _dot(field.f, base.circumferential))

    shift = np.angle(np.exp(1j * (helix(out) - helix(base))))  # wrapped to (-pi, pi]
    np.testing.assert_allclose(shift, angle, atol=1e-12)
    t = np.clip(base.phi, 0, 1)
    np.testing.assert_allclose(helix(out), np.radians(50 * (1 - t) - 40 * t) + angle, atol=1e-10)
    # beta = 0: n is transmural before and after
    np.testing.assert_allclose(np.abs(_dot(out.n, base.transmural)), 1.0, atol=1e-12)


@dataclass(frozen=True)
class StandInFrame:
    """Only the names rotate_frame relies on, plus one extra attribute."""

    f: np.ndarray
    s: np.ndarray
    n: np.ndarray
    transmural: np.ndarray
    label: str = "stand-in"


def test_stand_in_frame_matches_scipy_rotation_and_composes():
    rng = np.random.default_rng(5)
    R = Rotation.random(200, random_state=rng).as_matrix()  # random orthonormal frames
    field = StandInFrame(f=R[:, :, 0], s=R[:, :, 1], n=R[:, :, 2],
                         transmural=Rotation.random(200, random_state=rng).apply([0, 0, 1.0]))
    a, b = rng.normal(size=200), rng.normal(size=200)
    out = rotate_frame(field, a)
    assert out.label == "stand-in"
    ref = Rotation.from_rotvec(field.transmural * a[:, None])
    for name in ("f", "s", "n"):
        np.testing.assert_allclose(getattr(out, name), ref.apply(getattr(field, name)), atol=1e-13)
    assert_frames(out)
    twice = rotate_frame(rotate_frame(field, a), b)
    once = rotate_frame(field, a + b)
    np.testing.assert_allclose(twice.f, once.f, atol=1e-13)
    np.testing.assert_allclose(rotate_vectors(field.f, field.transmural, 2 * np.pi + 0 * a),
                               field.f, atol=1e-13)


def test_bad_input(mesh):
    base = ldrb(mesh, 50, -40, 0, 0)
    with pytest.raises(InputError, match="shape"):
        rotate_frame(base, np.zeros(mesh.n_vertices + 1))
    with pytest.raises(InputError, match="non-finite"):
        rotate_frame(base, np.full(mesh.n_vertices, np.nan))
    with pytest.raises(InputError, match="transmural"):
        rotate_frame(constant_field(mesh, [1, 0, 0], [0, 1, 0], [0, 0, 1]), np.zeros(mesh.n_vertices))
