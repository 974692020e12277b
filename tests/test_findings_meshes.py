"""`lvuq mesh generate --layers N`: the discretisation meshes of docs/findings.md (same surface, N layers)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lvuq.cli import main
from lvuq.fem.mesh import read_mesh

ROOT = Path(__file__).resolve().parents[1]


def test_layers_keep_the_surface_mesh_and_the_shipped_l4_meshes_regenerate(tmp_path, capsys):
    assert main(["mesh", "generate", "--out", str(tmp_path), "--resolution", "coarse", "--layers", "4"]) == 0
    doc = json.loads(capsys.readouterr().out)
    path = Path(doc["coarse"]["path"])
    assert path.name == "lv-coarse-l4.msh"
    new, base = read_mesh(path), read_mesh(ROOT / "meshes" / "lv-coarse.msh")
    assert new.n_vertices == base.n_vertices // 3 * 5  # 2 layers -> 3 vertex sheets, 4 layers -> 5
    assert len(new.facet_group("ENDO")) == len(base.facet_group("ENDO"))
    endo_new = np.unique(new.facet_group("ENDO"))
    endo_base = np.unique(base.facet_group("ENDO"))
    np.testing.assert_allclose(np.sort(new.points[endo_new], axis=0), np.sort(base.points[endo_base], axis=0), atol=1e-9)
    shipped = read_mesh(ROOT / "meshes" / "lv-coarse-l4.msh")
    np.testing.assert_allclose(shipped.points, new.points, atol=1e-9)
    assert doc["coarse"]["deviation"]["wall_thickness"] < 1e-9


def test_bad_layers_exit_2(tmp_path, capsys):
    assert main(["mesh", "generate", "--out", str(tmp_path), "--resolution", "coarse", "--layers", "0"]) == 2
    assert "layers = 0" in capsys.readouterr().err
