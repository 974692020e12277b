"""lvuq.fibers: fiber fields (LDRB rule, constant fields, files)."""

from lvuq.fibers.fields import FiberField, constant_field, orthonormal_frames, read_field, write_field_vtu
from lvuq.fibers.ldrb import ldrb, with_angles

__all__ = ["FiberField", "constant_field", "orthonormal_frames", "read_field", "write_field_vtu", "ldrb",
           "with_angles"]
