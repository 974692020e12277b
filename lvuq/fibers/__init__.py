"""lvuq.fibers: fiber fields (LDRB rule, constant fields, files), frame rotation, KL random fields.

The names are loaded on first use (PEP 562): importing the fiber fields does not import the
Laplace solves and the KL basis (scipy.sparse, scipy.linalg).
"""

from __future__ import annotations

from lvuq.lazy import lazy_names

__all__ = ["FiberField", "KLBasis", "compute_kl", "constant_field", "ldrb", "orthonormal_frames", "read_field",
           "rotate_frame", "rotate_vectors", "sample_fields", "with_angles", "write_field_vtu"]

#: public name -> the module of this package that defines it
_HOME = {
    "FiberField": "fields",
    "constant_field": "fields",
    "orthonormal_frames": "fields",
    "read_field": "fields",
    "write_field_vtu": "fields",
    "KLBasis": "kl",
    "compute_kl": "kl",
    "sample_fields": "kl",
    "ldrb": "ldrb",
    "with_angles": "ldrb",
    "rotate_frame": "perturbation",
    "rotate_vectors": "perturbation",
}

__getattr__, __dir__ = lazy_names(__name__, _HOME, __all__)
