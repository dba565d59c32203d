"""The run's pictures show what a person should see, and the run report opens in a browser.

On the coarse flagship's landing (a window from just before the hard landing): the colour field
covers the character (a stated share of its pixels carry colour-map colours, and the picture is not
the plain render), the character's pixels come from the skin (no flesh fighting it from 0.3 mm
below; the old opaque-flesh layering is shown to fail the same check), the camera holds the whole
shot, the colour ranges are the shot's, the flipbook has every frame; ``report.html`` plots exactly
report.json's numbers and opens in headless Chromium with no console message and a non-blank
screenshot.

Skipped with a clear reason where off-screen GL (or, for the browser test, Chromium) is missing.
"""

import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from skinsim import render, runner  # noqa: E402
from skinsim.io import read_frame  # noqa: E402
from skinsim.pictures import FIELDS, PICTURES_JSON, SNAPSHOTS, Shot, render_run  # noqa: E402
from skinsim.report_page import report_series, write_report_page  # noqa: E402
from skinsim.rundir import read_report  # noqa: E402

pytestmark = [pytest.mark.render, pytest.mark.usefixtures("one_numba_thread")]

WHITE = np.array([255, 255, 255])
#: from just before the landing (1.20 s) to 0.25 s after the stop (1.28 s), as tests/cases/test_flagship.py
WINDOW = {"resolution": "coarse", "start_time": "1.15", "frames": "9"}
LANDED = 4  # t = 1.15 + 5/24 = 1.358 s: after the stop, the skin slid and the flesh stiffened
SIZE = (400, 480)


@pytest.fixture(scope="module")
def gl():
    ok, message = render.probe_rendering()
    if not ok:
        pytest.skip(message)


@pytest.fixture(scope="module")
def landing(gl, tmp_path_factory):
    out = tmp_path_factory.mktemp("flagship") / "run"
    from skinsim.cases.tutorial import flagship

    runner.run_case(flagship, dict(WINDOW), out, render=False, progress=None)
    return out


@pytest.fixture(scope="module")
def pictures(landing):
    lines = []
    paths = render_run(
        landing, frames=[LANDED], gif=True, size=(1200, 520), flipbook_size=(600, 300), progress=lines.append
    )
    return landing, paths, lines


def character(image: np.ndarray) -> np.ndarray:
    return np.any(np.abs(image.astype(int) - WHITE) > 8, axis=-1)


def chromaticity(rgb: np.ndarray) -> np.ndarray:
    rgb = rgb.astype(float)
    return rgb / np.maximum(rgb.sum(axis=-1, keepdims=True), 1.0)


def colour_map_share(image: np.ndarray, mask: np.ndarray, cmap: str, tol: float = 0.035) -> float:
    """Share of the masked pixels whose chromaticity (shading only scales a colour) is within
    ``tol`` of the colour map's."""
    import matplotlib

    table = chromaticity(255 * matplotlib.colormaps[cmap](np.linspace(0, 1, 256))[:, :3])
    pixels = chromaticity(image[mask])
    distance = np.linalg.norm(pixels[:, None, :] - table[None, :, :], axis=-1).min(axis=1)
    return float(np.mean(distance < tol))


def panel(shot: Shot, layers, title=None) -> np.ndarray:
    with render.Renderer(SIZE) as r:
        return r.draw(layers, shot.camera, title=title)


def no_bars(layers):
    import dataclasses

    return [dataclasses.replace(layer, show_scalar_bar=False) for layer in layers]


@pytest.fixture(scope="module")
def shot(landing):
    shot = Shot(landing, fields=("sliding", "stiff_phase"))
    shot.fix(shot.source.indices)
    return shot


@pytest.mark.parametrize("field", ["sliding", "stiff_phase"])
def test_colour_field_covers_the_character_on_the_landing(shot, field):
    plain = panel(shot, shot.simulation_layers(LANDED, "none"))
    coloured = panel(shot, no_bars(shot.simulation_layers(LANDED, field)))
    mask = character(plain)
    assert 0.08 < mask.mean() < 0.8  # framed: the character is there and not the whole picture
    cmap = FIELDS[field].cmap
    assert colour_map_share(coloured, mask, cmap) > 0.85
    # the check can fail: the plain skin colour is not the colour map's
    assert colour_map_share(plain, mask, cmap) < 0.1
    assert np.abs(coloured.astype(int) - plain.astype(int))[mask].mean() > 25
    # something happens on the landing: the field's top third shows on part of the body
    values, _ = shot.values(LANDED, field)
    assert np.mean(values > shot.ranges[field][1] / 3) > 0.02


def test_the_characters_pixels_come_from_the_skin(shot, landing):
    # the skin alone, built here from its frame file, against the default layers of a snapshot
    x, point, _ = read_frame(landing / f"skin.{LANDED:04d}.vtu")
    triangles = shot.simulated(LANDED)[1]
    spec = FIELDS["sliding"]
    skin_only = render.Layer(
        x,
        triangles,
        scalars=spec.scale * point["sliding_distance"],
        scalar_name=spec.title,
        cmap=spec.cmap,
        clim=shot.ranges["sliding"],
        show_scalar_bar=False,
    )
    alone = panel(shot, [skin_only])
    default = panel(shot, no_bars(shot.simulation_layers(LANDED, "sliding")))
    mask = character(alone)
    assert np.abs(default.astype(int) - alone.astype(int))[mask].max() <= 2
    # the check can fail: the old pictures drew the flesh's surface opaque under the skin, and it
    # shows through (z-fighting) on a good share of the character
    fx, tets, _, _ = shot.read(LANDED)["flesh"]
    node_map, flesh_triangles, _ = shot.surface
    old = panel(shot, [render.Layer(fx[:, node_map], flesh_triangles, color="tan"), skin_only])
    assert np.mean(np.abs(old.astype(int) - alone.astype(int))[mask].max(axis=-1) > 30) > 0.05


def test_snapshot_has_panels_title_and_bars(pictures):
    import imageio.v3 as iio

    run, paths, lines = pictures
    image = np.asarray(iio.imread(run / SNAPSHOTS / f"frame.{LANDED:04d}.png"))[..., :3]
    assert image.shape == (520, 1200, 3)
    assert os.path.getsize(run / SNAPSHOTS / f"frame.{LANDED:04d}.png") < 300_000
    # three panels: the grey animation, then the two coloured simulations
    thirds = [image[40:, i * 400 : (i + 1) * 400] for i in range(3)]
    grey = thirds[0][character(thirds[0])].astype(int)
    assert np.ptp(grey, axis=-1).mean() < 12  # the animation is drawn grey
    for third, field in zip(thirds[1:], ("sliding", "stiff_phase"), strict=True):
        mask = character(third)
        assert colour_map_share(third, mask, FIELDS[field].cmap) > 0.7  # body and bar in the map
    assert character(image[:30]).mean() > 0.01  # the title band holds text
    assert any("snapshot 1/1" in line for line in lines)


def test_flipbook_has_every_frame_and_the_camera_holds_the_shot(pictures):
    import imageio.v3 as iio

    run, paths, lines = pictures
    assert {"animation.gif", "contact_sheet.png"} <= {p.name for p in paths}
    frames = iio.imread(run / SNAPSHOTS / "animation.gif", index=None)[..., :3]
    assert frames.shape[:3] == (9, 300, 600)
    for image in frames:
        # the character never leaves the picture: in each of the three panels, above the colour
        # bars, the outer columns stay background
        body = image[40:240]
        for left in (0, 200, 400):
            assert (
                not character(body[:, left : left + 2]).any() and not character(body[:, left + 198 : left + 200]).any()
            )
    assert not np.array_equal(frames[0], frames[-1])
    if render.can_write_mp4():
        import imageio.v2 as iio2

        with iio2.get_reader(run / SNAPSHOTS / "animation.mp4", format="FFMPEG") as reader:
            assert sum(1 for _ in reader) == 9
    assert any("flipbook frame 9/9" in line for line in lines)


def test_colour_ranges_are_the_shots(pictures):
    run, _, _ = pictures
    record = json.loads((run / SNAPSHOTS / PICTURES_JSON).read_text())
    hi = 0.0
    for k in range(9):
        _, point, _ = read_frame(run / f"skin.{k:04d}.vtu")
        hi = max(hi, float(np.percentile(1e3 * point["sliding_distance"], 99)))
    lo, top = record["fields"]["sliding"]["range"]
    assert lo == 0.0 and top == pytest.approx(max(hi, FIELDS["sliding"].min_range), rel=1e-12)
    assert record["seconds"]["snapshot"] and len(record["seconds"]["flipbook"]) == 9


@pytest.fixture(scope="module")
def page(pictures):
    run, _, _ = pictures
    lines = []
    path = write_report_page(run, progress=lines.append)
    return run, path, lines


def _json_block(text: str, element_id: str):
    m = re.search(rf'<script type="application/json" id="{element_id}">(.*?)</script>', text, re.S)
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_report_page_plots_report_json(page):
    run, path, lines = page
    report = read_report(run)
    series = _json_block(path.read_text(encoding="utf-8"), "skinsim-series")
    assert series == report_series(report, Shot(run))
    assert series["t"] == [f["t"] for f in report["frames"]]
    by_key = {s["key"]: s["values"] for chart in series["charts"] for s in chart["series"]}
    for key, scale in [
        ("flesh.substeps", 1),
        ("skin.substeps", 1),
        ("flesh.dt_min", 1e3),
        ("flesh.kinetic_energy", 1),
        ("flesh.elastic_energy", 1),
        ("flesh.ballistic_energy", 1),
        ("flesh.max_stretch", 1),
        ("flesh.min_J", 1),
        ("skin.normal_offset_max", 1e3),
        ("skin.sliding_max", 1e3),
    ]:
        layer, entry = key.split(".")
        assert by_key[key] == [scale * f[layer][entry] for f in report["frames"]], key
    # the stiff-phase share, counted here from the frame files
    shares = []
    for k in range(9):
        _, _, cell = read_frame(run / f"flesh.{k:04d}.vtu")
        active = cell["active"] > 0
        shares.append(100.0 * np.mean(cell["stretch_excess"][active] > 0))
    assert by_key["flesh.stiff_share"] == pytest.approx(shares, abs=1e-12)
    assert max(shares) > 0  # the landing stiffens the flesh
    assert any("report.html" in line for line in lines)


def test_report_page_is_self_contained(page):
    _, path, _ = page
    text = path.read_text(encoding="utf-8")
    assert not re.search(r'(src|href)="(https?:)?//', text)  # nothing from the network
    assert text.count('src="data:image/png;base64,') >= 2  # the snapshot and the contact sheet


def test_report_page_command_remakes_the_page(page, tmp_path, capsys):
    from skinsim import report_page

    run, path, _ = page
    before = path.stat().st_mtime_ns
    assert report_page.main([str(run)]) == 0
    assert str(path) in capsys.readouterr().out and path.stat().st_mtime_ns >= before
    assert report_page.main([str(tmp_path / "nothing")]) == 2  # not a run directory


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _chromium(url: str, *args: str) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                f"--user-data-dir={profile}",
                "--enable-logging=stderr",
                "--v=0",
                *args,
                url,
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (Debian: apt-get install chromium)")
def test_report_page_opens_in_headless_chromium(page, tmp_path):
    import imageio.v3 as iio

    run, path, _ = page
    url = path.resolve().as_uri()
    dom = _chromium(url, "--dump-dom")
    assert dom.returncode == 0, dom.stderr[-2000:]
    console = [line for line in dom.stderr.splitlines() if ":CONSOLE" in line]
    assert console == []  # the page logs nothing; an uncaught error would show here
    assert 'data-ready="1"' in dom.stdout  # the script ran to its end
    counts = re.findall(r'data-series="([^"]+)" data-count="(\d+)"', dom.stdout)
    assert counts and all(int(n) == 9 for _, n in counts)  # every frame plotted, per series
    shot = tmp_path / "page.png"
    done = _chromium(url, "--window-size=1280,2400", f"--screenshot={shot}")
    assert done.returncode == 0 and shot.exists(), done.stderr[-2000:]
    image = np.asarray(iio.imread(shot))[..., :3]
    assert image.std() > 20 and character(image).mean() > 0.03
    # the charts were drawn: their first series' blue (#1f77b4) is on the screen
    blue = np.all(np.abs(image.astype(int) - np.array([31, 119, 180])) < 30, axis=-1)
    assert blue.sum() > 300
    assert [line for line in done.stderr.splitlines() if ":CONSOLE" in line] == []


def test_unknown_field_or_mode_is_a_usage_error(landing):
    with pytest.raises(runner.UsageError, match="fields"):
        render_run(landing, fields=("slidng",))
    with pytest.raises(runner.UsageError, match="flesh"):
        render_run(landing, flesh="xray")


def test_cutaway_shows_the_flesh_inside(shot, landing):
    cut = Shot(landing, fields=("sliding",), flesh="cutaway")
    cut.fix(cut.source.indices)
    hidden = panel(shot, no_bars(shot.simulation_layers(LANDED, "sliding")))
    inside = panel(cut, no_bars(cut.simulation_layers(LANDED, "sliding")))
    mask = character(inside)
    # the cut face is the flesh coloured by its stiff phase (the plasma map), not the skin
    assert colour_map_share(inside, mask, FIELDS["stiff_phase"].cmap) > 0.3
    assert np.abs(inside.astype(int) - hidden.astype(int))[mask | character(hidden)].mean() > 20


def test_overlay_draws_the_animation_over_each_simulation_panel(shot, landing):
    over = Shot(landing, fields=("sliding",), layout="overlay")
    over.fix(over.source.indices)
    assert over.n_panels == 1 and shot.n_panels == 3
    [(name, layers)] = over.panels(LANDED)
    assert "animation" in name and layers[-1].opacity < 1
    alone = panel(shot, no_bars(shot.simulation_layers(LANDED, "sliding")))
    overlaid = panel(over, no_bars(layers))
    mask = character(alone)
    # the translucent grey animation greys the colours: less colour-map chromaticity than alone
    cmap = FIELDS["sliding"].cmap
    assert colour_map_share(overlaid, mask, cmap) < colour_map_share(alone, mask, cmap) - 0.2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(pytest.main([str(Path(__file__)), "-q"]))
