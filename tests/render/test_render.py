"""Off-screen pictures: right size, not blank, scalars change the colours, GIFs have their frames.

Skipped, with the probe's message (what to install) as the reason, where off-screen GL is missing.
"""

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from skinsim import render  # noqa: E402
from skinsim.mesh import box_tets, sphere_surface  # noqa: E402

pv.OFF_SCREEN = True
BACKGROUND = np.array([255, 255, 255])  # render_frame's default white


@pytest.fixture(scope="module")
def gl():
    ok, message = render.probe_rendering()
    if not ok:
        pytest.skip(message)


def gl_test(fn):
    """Mark a test ``render`` and skip it, with the probe's message, where GL is missing."""
    return pytest.mark.render(pytest.mark.usefixtures("gl")(fn))


@pytest.fixture(scope="module")
def sphere():
    return sphere_surface(radius=0.1, subdivisions=3)


def object_fraction(image: np.ndarray) -> float:
    """Share of pixels that differ from the background."""
    return float(np.mean(np.any(image != BACKGROUND, axis=-1)))


def read_png(path):
    import imageio.v3 as iio

    return np.asarray(iio.imread(path))[..., :3]


def test_probe_failure_says_what_to_install(monkeypatch):
    # a machine without GL libraries segfaults at the first render: the probe must survive it
    monkeypatch.setattr(render.probe, "_PROBE", None)
    monkeypatch.setattr(render.probe, "_PROBE_SCRIPT", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)")
    monkeypatch.setenv("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    ok, message = render.probe_rendering(timeout=30)
    assert not ok
    assert "signal" in message and "libegl1 libgl1-mesa-dri" in message
    assert render.probe_rendering() == (ok, message)  # cached
    with pytest.raises(render.RenderError, match="libegl1"):
        render.render_frame(None, [render.Layer.from_surface(sphere_surface())])


@gl_test
def test_probe_is_cached_and_says_which_window():
    first = render.probe_rendering()
    assert render.probe_rendering() is first
    assert first[0] and "works" in first[1]


@gl_test
def test_snapshot_has_the_requested_size_and_is_not_blank(tmp_path, sphere):
    path = tmp_path / "sphere.png"
    image = render.render_frame(path, [render.Layer.from_surface(sphere, color="tan")], size=(320, 200))
    on_disk = read_png(path)
    assert on_disk.shape == (200, 320, 3)
    np.testing.assert_array_equal(on_disk, image)
    assert on_disk.std() > 10.0
    assert 0.15 < object_fraction(on_disk) < 0.9  # framed: neither a dot nor the whole picture
    assert [p.name for p in tmp_path.iterdir()] == ["sphere.png"]  # no temporary left


@gl_test
def test_object_is_centred_by_the_derived_camera(sphere):
    moved = render.Layer.from_surface(sphere, points=sphere.points + np.array([[5.0], [-3.0], [2.0]]))
    image = render.render_frame(None, [moved], size=(200, 200), view="front")
    rows, cols = np.nonzero(np.any(image != BACKGROUND, axis=-1))
    assert abs(rows.mean() - 100) < 10 and abs(cols.mean() - 100) < 10


@gl_test
def test_scalar_colouring_differs_from_a_plain_render(sphere):
    plain = render.render_frame(None, [render.Layer.from_surface(sphere)], size=(240, 180))
    coloured = render.render_frame(
        None,
        [
            render.Layer.from_surface(
                sphere, scalars=sphere.points[2], scalar_name="offset", cmap="coolwarm", show_scalar_bar=False
            )
        ],
        size=(240, 180),
    )
    mask = np.any(plain != BACKGROUND, axis=-1)
    assert np.abs(coloured.astype(int) - plain.astype(int))[mask].mean() > 20
    # a colour map spreads the hues: the plain grey sphere has (nearly) equal channels
    spread = lambda img: np.ptp(img[mask].astype(int), axis=-1).mean()  # noqa: E731
    assert spread(coloured) > spread(plain) + 20


@gl_test
def test_clipped_flesh_under_translucent_skin_renders(tmp_path, sphere):
    flesh = box_tets(size=(0.1, 0.1, 0.1), origin=(-0.05, -0.05, -0.05))
    layers = [
        render.Layer(
            flesh.p, flesh.t, scalars=flesh.p[0], scalar_name="stretch", clip=((0.0, 0.0, 0.0), (0.0, -1.0, 0.0))
        ),
        render.Layer.from_surface(sphere, opacity=0.3, color="tan"),
    ]
    image = render.render_frame(tmp_path / "inside.png", layers, size=(300, 240), title="flesh inside skin")
    assert image.shape == (240, 300, 3) and image.std() > 10.0


@gl_test
def test_turntable_gif_has_the_requested_number_of_frames(tmp_path):
    import imageio.v3 as iio

    box = box_tets(size=(0.3, 0.1, 0.05), divisions=(3, 1, 1))  # not a body of revolution
    layer = render.Layer(box.p, box.t, scalars=box.p[0], scalar_name="x")
    path = render.turntable(tmp_path / "turn.gif", [layer], n_views=6, size=(160, 120))
    frames = iio.imread(path, index=None)
    assert frames.shape[:3] == (6, 120, 160)
    assert not np.array_equal(frames[0], frames[1])


@gl_test
def test_animation_gif_has_one_frame_per_state(tmp_path, sphere):
    import imageio.v3 as iio

    states = [
        [
            render.Layer.from_surface(
                sphere, points=sphere.points * (1.0 + 0.2 * k), scalars=k * sphere.points[0], scalar_name="offset"
            )
        ]
        for k in range(4)
    ]
    path = render.animation_gif(tmp_path / "anim.gif", states, fps=8, size=(120, 90))
    frames = iio.imread(path, index=None)
    assert frames.shape[:3] == (4, 90, 120)


def test_bad_layer_shapes_are_value_errors(sphere):
    with pytest.raises(ValueError, match=r"\(3, N\)"):
        render.Layer(sphere.points.T, sphere.triangles)
    with pytest.raises(ValueError, match="scalars"):
        render.Layer.from_surface(sphere, scalars=np.zeros(3))
