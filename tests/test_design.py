"""Deterministic, nested, role-separated sample designs."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import write_study
from scipy import stats
from scipy.stats import qmc

from lvuq.sweep.samples import ROLES, unit_points
from lvuq.workflow.design import design_rows, role_points
from lvuq.workflow.studyfile import load_study

NORMALS = """
[inputs.x1]
distribution = "normal"
mean = 2.0
std = 0.5
[inputs.x2]
distribution = "lognormal"
mean = 10.0
std = 1.5
[inputs.x3]
distribution = "uniform"
lower = -1.0
upper = 3.0
"""


@pytest.mark.parametrize("rule", ["halton", "sobol", "random"])
@pytest.mark.parametrize("role", [0, 1, 2])
def test_streams_are_deterministic_and_nested(rule, role):
    full = unit_points(rule, 4, role, 0, 40, seed=3)
    again = unit_points(rule, 4, role, 0, 40, seed=3)
    tail = unit_points(rule, 4, role, 17, 40, seed=3)
    assert np.array_equal(full, again)
    assert np.array_equal(full[17:], tail)
    assert np.all((full > 0) & (full < 1))


@pytest.mark.parametrize("rule", ["halton", "sobol", "random"])
def test_roles_never_share_points(rule):
    pts = [unit_points(rule, 3, r, 0, 300) for r in range(3)]
    for a in range(3):
        for b in range(a + 1, 3):
            d = np.min(np.linalg.norm(pts[a][:, None, :] - pts[b][None, :, :], axis=-1))
            assert d > 1e-6, (rule, a, b, d)
    # nor within a role
    for p in pts:
        assert len({tuple(r) for r in p}) == len(p)


def test_unscrambled_collocation_is_plain_halton_without_the_origin():
    u = unit_points("halton", 3, 0, 0, 16, scramble=False)
    plain = qmc.Halton(3, scramble=False).random(17)
    assert np.array_equal(u, plain[1:])
    # validation stays a different (scrambled) sequence even then
    v = unit_points("halton", 3, 1, 0, 16, scramble=False)
    assert not np.allclose(u, v)


def test_inverse_cdf_mapping_and_qmc_moments(tmp_path):
    s = load_study(write_study(tmp_path, extra=NORMALS, design="orders = [1]\nvalidation = 0\nqmc = 1024"))
    x = role_points(s, "qmc", 0, 1024)
    u = unit_points("halton", 3, 2, 0, 1024)
    np.testing.assert_allclose(x[:, 0], stats.norm.ppf(u[:, 0], 2.0, 0.5), rtol=1e-13)
    np.testing.assert_allclose(x[:, 2], -1.0 + 4.0 * u[:, 2], rtol=1e-13)
    # QMC estimates of the moments are close to the prescribed ones (lognormal: of the variable itself)
    assert abs(x[:, 0].mean() - 2.0) < 0.005 and abs(x[:, 0].std() - 0.5) < 0.01
    assert abs(x[:, 1].mean() - 10.0) < 0.02 and abs(x[:, 1].std() - 1.5) < 0.03
    assert x[:, 2].min() > -1.0 and x[:, 2].max() < 3.0


def test_design_rows_layout_and_extension(tmp_path):
    small = load_study(write_study(tmp_path / "a", design="orders = [1]\noversampling = [2]\nvalidation = 3\nqmc = 4"))
    big = load_study(write_study(tmp_path / "b", design="orders = [1, 2]\noversampling = [2]\nvalidation = 5\nqmc = 4"))
    rows = design_rows(small)
    assert small.n_collocation == 2 * 4
    assert rows.role.tolist() == [0] * 8 + [1] * 3 + [2] * 4
    assert rows.role_index.tolist() == list(range(8)) + list(range(3)) + list(range(4))
    have = {"collocation": 8, "validation": 3, "qmc": 4}
    more = design_rows(big, have)
    assert more.role.tolist() == [0] * (20 - 8) + [1] * 2
    assert more.role_index.tolist() == list(range(8, 20)) + [3, 4]
    # an extended study has exactly the samples a fresh big study has, per (role, role_index)
    fresh = design_rows(big)
    key = {(int(r), int(k)): x for r, k, x in zip(fresh.role, fresh.role_index, fresh.x)}
    for r, k, x in zip(np.concatenate([rows.role, more.role]), np.concatenate([rows.role_index, more.role_index]),
                       np.concatenate([rows.x, more.x])):
        assert np.array_equal(key[(int(r), int(k))], x)
    assert len(design_rows(big, {"collocation": 20, "validation": 5, "qmc": 4})) == 0
    assert ROLES == ("collocation", "validation", "qmc")


def test_seed_changes_the_design(tmp_path):
    a = load_study(write_study(tmp_path / "a", design="orders = [1]\nseed = 1"))
    b = load_study(write_study(tmp_path / "b", design="orders = [1]\nseed = 2"))
    assert not np.allclose(design_rows(a).x, design_rows(b).x)


def test_spread_widens_the_collocation_points_only(tmp_path):
    design = "orders = [1]\noversampling = [2]\nvalidation = 5\nqmc = 7"
    plain = load_study(write_study(tmp_path / "a", extra=NORMALS, design=design))
    wide = load_study(write_study(tmp_path / "b", extra=NORMALS, design=design + "\nspread = 1.5"))
    a, b = design_rows(plain), design_rows(wide)
    col = a.role == 0
    assert np.array_equal(a.role, b.role) and col.sum() == 8
    # validation and QMC samples estimate errors and statistics under the inputs' distribution: unchanged
    assert np.array_equal(a.x[~col], b.x[~col])
    # normal: (x - mean) / std scaled by 1.5; log-normal: ln x about the mean of ln x; uniform unchanged
    np.testing.assert_allclose((b.x[col, 0] - 2.0), 1.5 * (a.x[col, 0] - 2.0), rtol=1e-12)
    mu = np.log(10.0) - 0.5 * np.log1p(0.15**2)
    np.testing.assert_allclose(np.log(b.x[col, 1]) - mu, 1.5 * (np.log(a.x[col, 1]) - mu), rtol=1e-10)
    assert np.array_equal(a.x[col, 2], b.x[col, 2])


def test_spread_default_keeps_the_spec_hash(tmp_path):
    design = "orders = [1]\nvalidation = 2\nqmc = 2"
    base = load_study(write_study(tmp_path / "a", design=design)).spec_hash()
    assert load_study(write_study(tmp_path / "b", design=design + "\nspread = 1.0")).spec_hash() == base
    assert load_study(write_study(tmp_path / "c", design=design + "\nspread = 1.25")).spec_hash() != base


@pytest.mark.parametrize("bad", ["0.8", "4", "true", '"wide"'])
def test_bad_spread_is_refused_with_the_key(tmp_path, bad):
    from lvuq.errors import StudyFileError

    path = write_study(tmp_path, design=f"orders = [1]\nspread = {bad}")
    with pytest.raises(StudyFileError, match=r"design\.spread"):
        load_study(path)
