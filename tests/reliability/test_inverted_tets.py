"""Inverted tets in a user's file are said, not only logged: reading warns (file, count, ids), and a
run prints one warning line and records them in report.json (``mesh_warnings``)."""

import dataclasses
import warnings

import numpy as np
import pytest

from skinsim import runner
from skinsim.cases.tutorial import jiggle_limb
from skinsim.mesh import MeshWarning, box_tets, load_tet_mesh, save_tet_mesh, tet_volumes
from skinsim.rundir import read_report

FLIPPED = [1, 4, 7]


def file_with_inverted_tets(tmp_path):
    mesh = box_tets((1.0, 1.0, 1.0), (2, 2, 2))
    t = np.array(mesh.t)
    t[2, FLIPPED], t[3, FLIPPED] = t[3, FLIPPED], t[2, FLIPPED].copy()
    assert (tet_volumes(mesh.p, t) < 0).sum() == len(FLIPPED)
    path = tmp_path / "inverted.vtu"
    import meshio

    meshio.write(path, meshio.Mesh(mesh.p.T, [("tetra", t.T)]))
    return path


def test_reading_inverted_tets_warns_with_file_count_and_ids(tmp_path):
    path = file_with_inverted_tets(tmp_path)
    with pytest.warns(MeshWarning) as record:
        mesh = load_tet_mesh(path)
    assert (tet_volumes(mesh.p, mesh.t) > 0).all()
    (warning,) = [w.message for w in record]
    assert warning.ids == FLIPPED and str(path) in str(warning) and f"{len(FLIPPED)} of" in str(warning)
    save_tet_mesh(mesh, tmp_path / "ok.vtu")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a file with every tet positive is read silently
        load_tet_mesh(tmp_path / "ok.vtu")


@dataclasses.dataclass(frozen=True)
class _Params(jiggle_limb.Params):
    mesh_file: str = ""


class _CaseReadingAFile:
    """The limb, whose build also reads the user's tet file (as a file-based case does)."""

    Params = _Params
    check = None

    @staticmethod
    def build(params):
        load_tet_mesh(params.mesh_file)
        return jiggle_limb.build(jiggle_limb.Params(resolution="coarse"))


def test_a_run_says_it_reoriented_tets_in_one_line_and_in_its_report(tmp_path, capsys):
    path = file_with_inverted_tets(tmp_path)
    out = tmp_path / "run"
    result = runner.run_case(
        _CaseReadingAFile, {"mesh_file": str(path)}, out, frames=1, render=False, progress=None, name="reads_a_file"
    )
    assert result.ok
    lines = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(lines) == 1 and "inverted" in lines[0] and str(path) in lines[0]
    (entry,) = read_report(out)["mesh_warnings"]
    assert entry["file"] == str(path) and entry["count"] == len(FLIPPED) and entry["ids"] == FLIPPED
