"""Normal-component Dirichlet conditions (``Dirichlet(group, normal=True)``): u . N = 0 on a planar group.

Imposed by a nodal change of basis in the solver, not by moving the mesh:
on axis-aligned planes it equals the component constraint; on a rotated
copy of a problem it gives the rotated solution; a curved group is refused.
"""

import numpy as np
import pytest

from lvuq.errors import InputError
from lvuq.fem.generate import sphere_octant
from lvuq.fem.mesh import Mesh
from lvuq.mechanics import Dirichlet, Guccione, MechanicsProblem, Pressure, Robin, solve

MAT = Guccione.model_a_mean()
AXES = (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
LOADS = [Pressure("INNER", 1.5), Robin("OUTER", 0.5)]
PLANES = ("X0", "Y0", "Z0")


def _rotation(seed=7):
    Q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return Q * np.sign(np.linalg.det(Q))


def _solve(mesh, fibers, bcs, element="P1", **kw):
    pb = MechanicsProblem(mesh, MAT, fibers, element, bcs + LOADS)
    sol = solve(pb, load_steps=2, **kw)
    assert sol.converged, sol.reason
    return pb, sol


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_axis_aligned_normal_equals_components(element):
    """Symmetry planes of the octant: nodes on the edges carry two normals, the corner none free."""
    mesh = sphere_octant(4, 2, 1.0, 1.5)
    _, by_comp = _solve(mesh, AXES, [Dirichlet(g, (c,)) for c, g in enumerate(PLANES)], element, linear_solver="lu")
    pb, by_normal = _solve(mesh, AXES, [Dirichlet(g, normal=True) for g in PLANES], element, linear_solver="lu")
    assert pb.basis is not None and pb.free.size == MechanicsProblem(
        mesh, MAT, AXES, element, [Dirichlet(g, (c,)) for c, g in enumerate(PLANES)]).free.size
    assert np.abs(by_normal.u - by_comp.u).max() < 1e-8 * np.abs(by_comp.u).max()
    # the same as mixing both kinds on one node (component x on X0, normal on the others)
    _, mixed = _solve(mesh, AXES, [Dirichlet("X0", (0,)), Dirichlet("Y0", normal=True), Dirichlet("Z0", normal=True)],
                      element, linear_solver="lu")
    assert np.abs(mixed.u - by_comp.u).max() < 1e-8 * np.abs(by_comp.u).max()


@pytest.mark.parametrize("linear_solver", ["lu", "amg"])
def test_rotated_copy_gives_rotated_solution(linear_solver):
    mesh = sphere_octant(4, 2, 1.0, 1.5)
    _, sol = _solve(mesh, AXES, [Dirichlet(g, (c,)) for c, g in enumerate(PLANES)], linear_solver="lu")
    R = _rotation()
    rotated = Mesh(mesh.points @ R.T + np.array([0.3, -2.0, 1.0]), mesh.cells, mesh.facets, {}, source="<rotated>")
    pb, rsol = _solve(rotated, tuple(R @ a for a in AXES), [Dirichlet(g, normal=True) for g in PLANES],
                      linear_solver=linear_solver)
    expected = (sol.u.reshape(-1, 3) @ R.T).ravel()
    assert np.abs(rsol.u - expected).max() < 1e-7 * np.abs(expected).max()
    # the constraint holds exactly: u . N = 0 on each plane
    for c, g in enumerate(PLANES):
        nodes = np.unique(rotated.facet_group(g))
        assert np.abs(rsol.u.reshape(-1, 3)[nodes] @ R[:, c]).max() < 1e-13
    # near-null space for AMG: rigid modes in the constraint basis
    assert pb.near_null_space().shape == (pb.free.size, 6)


def test_curved_group_is_refused_with_its_spread():
    mesh = sphere_octant(4, 2, 1.0, 1.5)
    with pytest.raises(InputError, match=r"'INNER'.*not planar.*degrees"):
        MechanicsProblem(mesh, MAT, AXES, "P1", [Dirichlet("INNER", normal=True)])
    with pytest.raises(InputError, match="value must be 0"):
        MechanicsProblem(mesh, MAT, AXES, "P1", [Dirichlet("X0", value=0.1, normal=True)])


def test_normal_tangent_is_derivative_of_basis_residual():
    """T^T K T on the free dofs is the derivative of T^T r(T w) (finite differences)."""
    R = _rotation(3)
    mesh = sphere_octant(3, 1, 1.0, 1.5)
    rotated = Mesh(mesh.points @ R.T, mesh.cells, mesh.facets, {}, source="<rotated>")
    pb = MechanicsProblem(rotated, MAT, tuple(R @ a for a in AXES), "P1",
                          [Dirichlet(g, normal=True) for g in PLANES] + LOADS)
    rng = np.random.default_rng(0)
    w = pb.to_basis(pb.apply_dirichlet(0.03 * rng.standard_normal(pb.n_dofs)))
    K = pb.jacobian(pb.from_basis(w), 1.0, pb.free).toarray()
    h = 1e-6
    K_fd = np.empty_like(K)
    for j, dof in enumerate(pb.free):
        e = np.zeros(pb.n_dofs)
        e[dof] = h
        K_fd[:, j] = (pb.basis_residual(w + e)[0] - pb.basis_residual(w - e)[0])[pb.free] / (2 * h)
    assert np.abs(K - K_fd).max() < 1e-7 * np.abs(K).max()


def test_problem_file_normal_key(tmp_path):
    from lvuq.errors import ProblemFileError
    from lvuq.fem.mesh import write_mesh
    from lvuq.problemfile import load_problem_file, solve_problem_file

    write_mesh(sphere_octant(3, 1, 1.0, 1.5), tmp_path / "s.msh")
    head = ('mesh = "s.msh"\n[material]\nC = 1.1\nK = 10.0\nbff = 6.6\nbxx = 4.0\nbfx = 2.6\n'
            '[fibers]\nconstant = { f = [0, 0, 1], s = [1, 0, 0], n = [0, 1, 0] }\n'
            '[[pressure]]\nboundary = "INNER"\nvalue = 1.0\n[output]\nprobes = [[1.0, 0.0, 0.0], [0.0, 0.7, 0.7]]\n')
    summaries = []
    for kind in ("components", "normal"):
        text = head
        for c, g in enumerate(PLANES):
            text += f'[[dirichlet]]\nboundary = "{g}"\n' + (f"components = [{c}]\n" if kind == "components" else "normal = true\n")
        (tmp_path / f"{kind}.toml").write_text(text)
        summaries.append(solve_problem_file(tmp_path / f"{kind}.toml"))
    assert all(s["converged"] for s in summaries)
    assert np.allclose(summaries[0]["probes"], summaries[1]["probes"], rtol=0, atol=1e-9)
    (tmp_path / "bad.toml").write_text(head + '[[dirichlet]]\nboundary = "X0"\nnormal = true\ncomponents = [0]\n')
    with pytest.raises(ProblemFileError, match="normal = true .* excludes 'components'"):
        load_problem_file(tmp_path / "bad.toml")
    (tmp_path / "bad2.toml").write_text(head + '[[dirichlet]]\nboundary = "X0"\nnormal = 1\n')
    with pytest.raises(ProblemFileError, match=r"dirichlet\[0\]\.normal = 1: must be true or false"):
        load_problem_file(tmp_path / "bad2.toml")
