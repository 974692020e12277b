"""lvuq.fibers: fiber fields (LDRB rule, constant fields, files), frame rotation, KL random fields."""

from lvuq.fibers.fields import FiberField, constant_field, orthonormal_frames, read_field, write_field_vtu
from lvuq.fibers.kl import KLBasis, compute_kl, sample_fields
from lvuq.fibers.ldrb import ldrb, with_angles
from lvuq.fibers.perturbation import rotate_frame, rotate_vectors

__all__ = ["FiberField", "KLBasis", "compute_kl", "constant_field", "ldrb", "orthonormal_frames", "read_field",
           "rotate_frame", "rotate_vectors", "sample_fields", "with_angles", "write_field_vtu"]
