"""Every bad input is one clear line: a reader turns any failure of the library below it (meshio's
``sys.exit``, pxr's C++ error chains) into our error naming the file (and the frame); an empty file
is called empty, a folder a folder; NaN is no value for any parameter (refused before a scene is
built, naming the key, leaving no run directory).
"""

import meshio
import numpy as np
import pytest

from skinsim import cli
from skinsim.animation import AnimationError, MeshSequence
from skinsim.io import read_frame
from skinsim.mesh import MeshError, load_tet_mesh


def good_mesh(path):
    points = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    meshio.write(path, meshio.Mesh(points, [("tetra", np.array([[0, 1, 2, 3]]))]))
    return path


@pytest.fixture
def bad_files(tmp_path):
    """name -> (path, what the message must say)."""
    empty = tmp_path / "empty.vtu"
    empty.write_bytes(b"")
    folder = tmp_path / "folder.vtu"
    folder.mkdir()
    junk = tmp_path / "junk.vtu"
    junk.write_bytes(b"<VTKFile" + bytes(range(256)) * 4)
    return {
        "empty": (empty, "empty"),
        "folder": (folder, "is a folder"),
        "junk": (junk, "cannot read"),
        "missing": (tmp_path / "missing.vtu", "does not exist"),
    }


@pytest.mark.parametrize("kind", ["empty", "folder", "junk", "missing"])
def test_a_bad_frame_of_a_sequence_names_file_and_frame_and_never_exits(tmp_path, bad_files, kind):
    path, says = bad_files[kind]
    frames = [good_mesh(tmp_path / "frame0.vtu"), path]
    with pytest.raises(AnimationError) as err:  # never SystemExit: a user's session survives
        MeshSequence.from_files(frames, fps=24.0)
    message = str(err.value)
    assert "frame 1" in message and path.name in message and says in message
    assert "\n" not in message and "concatenate" not in message


@pytest.mark.parametrize("kind", ["empty", "folder", "junk", "missing"])
def test_every_reader_says_what_is_wrong_with_the_file(bad_files, kind):
    path, says = bad_files[kind]
    with pytest.raises(ValueError) as err:
        read_frame(path)
    assert path.name in str(err.value) and says in str(err.value)
    with pytest.raises(MeshError) as err:
        load_tet_mesh(path)
    assert path.name in str(err.value) and says in str(err.value)


def test_a_truncated_usd_stage_is_one_line_naming_it(tmp_path):
    pytest.importorskip("pxr")
    from skinsim.io import UsdWriter, read_usd_points

    path = tmp_path / "frames.usdc"
    writer = UsdWriter(path, fps=24.0)
    points = np.array([[0.0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    writer.add_mesh("skin", points, {"triangle": np.array([[0, 1, 2], [0, 2, 3]]).T})
    writer.write(1, {"skin": points}, {"skin": {}}, {"skin": {}})
    writer.save()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError) as err:
        read_usd_points(path, "/skinsim/skin")
    message = str(err.value)
    assert str(path) in message and "\n" not in message
    assert "pxrInternal" not in message and ".cpp" not in message


@pytest.mark.parametrize("key", ["swing", "radius", "youngs_modulus"])
def test_nan_in_any_parameter_is_refused_naming_it_before_a_run_directory(tmp_path, capsys, key):
    out = tmp_path / "run"
    status = cli.main(["run", "jiggle_limb", "--set", f"{key}=nan", "--out", str(out), "--no-render"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(lines) == 1
    assert f"{key}=nan" in lines[0] and "NaN" in lines[0]
    assert not out.exists()
