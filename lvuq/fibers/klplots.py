"""Pictures of random fiber fields (what ``lvuq kl --vtu/--png`` writes).

:func:`write_samples_vtu` writes sample perturbed fiber fields (LDRB at the
default angles rotated by sample fields) as point data; :func:`plot_fiber_samples`
draws the epicardial fiber directions of a few samples, one column per
correlation length.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

import numpy as np

from lvuq.fem.mesh import Mesh
from lvuq.fibers.kl import KLBasis, compute_kl, sample_fields
from lvuq.fibers.perturbation import rotate_frame

__all__ = ["write_samples_vtu", "plot_fiber_samples", "epicardial_chart"]

log = logging.getLogger(__name__)

def _ldrb_mean(mesh: Mesh):
    from lvuq.fibers.ldrb import ldrb

    return ldrb(mesh)  # the default angles: the Model A means


def write_samples_vtu(mesh: Mesh, basis: KLBasis, path: str | Path, *, n_samples: int = 3,
                      rng: np.random.Generator | int | None = 0, n_modes: int = 4) -> None:
    """Write LDRB (Model A means) and ``n_samples`` perturbed fiber fields to a VTU.

    Point data: ``f``, ``s``, ``n`` (unperturbed), ``angle_i`` (rad), ``f_i``,
    ``s_i``, ``n_i`` per sample i, the first ``n_modes`` KL modes
    ``mode_k`` (cm^-3/2) and the error variance ``kl_error_variance``.
    """
    import meshio

    base = _ldrb_mean(mesh)
    angles = sample_fields(basis, n_samples, rng)
    data = {"f": base.f, "s": base.s, "n": base.n, "kl_error_variance": np.asarray(basis.error_variance)}
    for i, angle in enumerate(angles):
        rotated = rotate_frame(base, angle)
        data.update({f"angle_{i}": angle, f"f_{i}": rotated.f, f"s_{i}": rotated.s, f"n_{i}": rotated.n})
    for k in range(min(n_modes, basis.n_kl)):
        data[f"mode_{k}"] = np.asarray(basis.modes[:, k])
    meshio.write(str(path), meshio.Mesh(mesh.points, [("tetra", mesh.cells)], point_data=data))
    log.info("wrote %s (%d samples)", path, n_samples)


def epicardial_chart(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unrolled chart of the epicardium: (vertices, angle deg, height cm, frame).

    The long axis is the normal of the BASE plane through its centroid (the
    z axis if there is no BASE group); ``height`` is the signed distance to
    the base plane, ``angle`` the circumferential angle (0..360).  ``frame``
    (k, 2, 3) holds the unit circumferential and meridional tangents, so
    that a direction d maps to the chart direction (d . e_theta, d . e_m).
    """
    from lvuq.fem.mesh import facet_plane

    verts = np.unique(mesh.facet_group("EPI"))
    if "BASE" in mesh.facets:
        centre, axis = facet_plane(mesh.points, mesh.facets["BASE"])
    else:
        centre, axis = np.zeros(3), np.array([0.0, 0.0, 1.0])
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    rel = mesh.points[verts] - centre
    height = rel @ axis
    angle = np.degrees(np.arctan2(rel @ e2, rel @ e1)) % 360.0
    radial = rel - height[:, None] * axis
    radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-12)
    e_theta = np.cross(axis, radial)
    # surface normal from the EPI triangles (area-weighted vertex normals)
    tris = mesh.facets["EPI"]
    x = mesh.points[tris]
    cr = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    normal = np.zeros_like(mesh.points)
    for j in range(3):
        np.add.at(normal, tris[:, j], cr)
    normal = normal[verts]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    e_m = np.cross(normal, e_theta)  # tangent, points towards the base
    e_m /= np.maximum(np.linalg.norm(e_m, axis=1, keepdims=True), 1e-12)
    return verts, angle, height, np.stack([e_theta, e_m], axis=1)


def plot_fiber_samples(mesh: Mesh, lengths: Sequence[float] = (10.0, 5.0, 3.0), sigma: float = 0.5,
                       n_samples: int = 3, path: str | Path = "fiber-samples.png", *,
                       rng: np.random.Generator | int | None = 0, tol: float | None = None,
                       bases: dict | None = None, max_segments: int = 700) -> Path:
    """Epicardial fiber directions of sample fields, one column per length.

    Rows are samples, columns correlation lengths (cm); each panel is the
    unrolled epicardium (circumferential angle x height to the base plane)
    with a short segment along the fiber at up to ``max_segments`` vertices,
    coloured by the perturbation angle (deg).  ``bases`` may hold already
    computed :class:`KLBasis` objects keyed by length.  Returns the path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sigma = float(sigma)
    lengths = [float(v) for v in lengths]
    base = _ldrb_mean(mesh)
    verts, angle, height, frame = epicardial_chart(mesh)
    pick = np.random.default_rng(12345).permutation(verts.size)[:max_segments]
    root = int(rng.integers(2**63)) if isinstance(rng, np.random.Generator) else rng
    seeds = np.random.SeedSequence(root).spawn(n_samples)  # sample i: same eta prefix for every l
    fig, axes = plt.subplots(n_samples, len(lengths), figsize=(4.2 * len(lengths), 2.8 * n_samples),
                             squeeze=False, sharex=True, sharey=True)
    lim = np.degrees(2.5 * sigma)
    for j, length in enumerate(lengths):
        basis = (bases or {}).get(length) or compute_kl(mesh, sigma, length, tol=tol)
        for i in range(n_samples):
            field = sample_fields(basis, 1, np.random.default_rng(seeds[i]))[0]
            rotated = rotate_frame(base, field)
            f = rotated.f[verts][pick]
            u = np.einsum("kd,kd->k", f, frame[pick, 0])
            v = np.einsum("kd,kd->k", f, frame[pick, 1])
            sign = np.where(u < 0, -1.0, 1.0)  # fibers are lines: draw them left to right
            ax = axes[i, j]
            q = ax.quiver(angle[pick], height[pick], sign * u, sign * v, np.degrees(field[verts][pick]),
                          angles="uv", pivot="middle", headwidth=0, headlength=0, headaxislength=0,
                          scale=32, width=0.004, cmap="coolwarm", clim=(-lim, lim))
            if i == 0:
                ax.set_title(f"l = {length:g} cm (n_KL = {basis.n_kl})")
            if j == 0:
                ax.set_ylabel(f"sample {i}\nheight (cm)")
            if i == n_samples - 1:
                ax.set_xlabel("circumferential angle (deg)")
    fig.colorbar(q, ax=axes, shrink=0.8, label="perturbation angle (deg)")
    fig.suptitle(f"Epicardial fibers, LDRB (Model A means) rotated by KL samples, sigma = {sigma:g} rad")
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
