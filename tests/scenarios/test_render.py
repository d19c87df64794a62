"""Off-screen pictures of FieldWriter output (biomassfe.scenarios.render).

The data are real: a half column (x in [0, 0.05] m, y in [0, 0.1] m, symmetry at x = 0) of an
elastic material released under gravity, written twice by FieldWriter; an outlet (SinkLine
keeping y < 0.07 m, acting after the first write) removes the top of the column before the
second write, so that the second pictures must leave that band empty. The checks are on the
pictures' pixels: size, not blank, the colour-mapped region where the material is.
"""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

pytest.importorskip("dolfinx")
pytest.importorskip("gmsh")

import constitutive  # noqa: E402
import meshes  # noqa: E402
from biomassfe.scenarios import render  # noqa: E402
from biomassfe.solver import Fix, RigidWall, SinkLine, Solver, Stage  # noqa: E402
from biomassfe.solver.output import FieldWriter  # noqa: E402

HALF_WIDTH, HEIGHT, CUT = 0.05, 0.1, 0.07  # m
SIZE = 400  # px along the longer side of the material's frame
WALLS = [((0.0, 0.0), (0.2, 0.0)), ((HALF_WIDTH, 0.0), (HALF_WIDTH, 0.12))]


@pytest.fixture(scope="module", autouse=True)
def renderer():
    ok, why = render.available()
    if not ok and importlib.util.find_spec("pyvista") is None:
        pytest.skip(why)
    assert ok, why  # pyvista is installed (scripts/setup.sh), so it must render here


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fields")
    mesh = meshes.column(2 * HALF_WIDTH, HEIGHT, 0.01, half=True, floor_extent=0.1)
    s = Solver(mesh, constitutive.get("linear_elastic", "linear-elastic-verification"),
               void_ratio=1.0, gravity=(0.0, -9.81),
               fixes=[Fix(tags=("symmetry",), x=0.0, name="symmetry")],
               walls=[RigidWall(segment=mesh.walls["base"], name="floor")],
               sinks=[SinkLine((0.0, CUT), normal=(0.0, -1.0), start=0.004)])
    s.run(Stage(name="fall", duration=0.006), hooks=[FieldWriter(folder, every=0.005)])
    return folder


def coloured(img: np.ndarray) -> np.ndarray:
    """Pixels of the colour maps (viridis, plasma: saturated), not the white background,
    the dark walls, the grey outline or the black text."""
    img = img.astype(int)
    return (img.max(axis=2) - img.min(axis=2)) > 60


def material_mask(img: np.ndarray) -> np.ndarray:
    """Coloured pixels left of the scalar bar's strip."""
    mask = coloured(img)
    mask[:, img.shape[1] - render._Scene.BAR_PX:] = False
    return mask


def box(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return rows[0], rows[-1], cols[0], cols[-1]


def read_png(path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def test_the_run_has_inactive_cells_to_hide(run_folder):
    index = json.loads((run_folder / "index.json").read_text())
    assert len(index) == 2
    snaps = [render.read_snapshot(run_folder / e["file"]) for e in index]
    assert snaps[0].active_cells().all()
    top = snaps[1].points[snaps[1].cells].mean(axis=1)[:, 1] > CUT + 0.005
    assert not snaps[1].active_cells()[top].any() and snaps[1].active_cells().any()
    # DOLFINx pads the 2-D velocity to three components; the reader keeps them as written.
    assert snaps[1].point_data["velocity"].shape == (len(snaps[1].points), 3)


def test_pictures_show_the_material_where_it_is(run_folder, tmp_path):
    paths = render.render_fields(run_folder, tmp_path, walls=WALLS, title="column", size=SIZE)
    assert [p.name for p in paths] == ["velocity_00000.png", "velocity_00001.png",
                                       "density_00000.png", "density_00001.png"]
    imgs = {p.stem: read_png(p) for p in paths}
    head, pad, bar = render._Scene.HEAD_PX, render._Scene.PAD_PX, render._Scene.BAR_PX
    # Taller than wide: the height gets SIZE px, the width follows the aspect (+ the bar).
    frame_h = HEIGHT * 1.06  # the frame adds 3 % of the longer side on each side
    frame_w = HALF_WIDTH + 0.06 * HEIGHT
    px_per_m = SIZE / frame_h
    for name, img in imgs.items():
        assert img.shape[0] == SIZE + head + pad + (SIZE + head + pad) % 2, name
        assert abs(img.shape[1] - (frame_w * px_per_m + bar + 2 * pad)) <= 4, name
        assert (img != 255).any(axis=2).mean() > 0.2, f"{name} is (nearly) blank"
    # The whole column at the first time: the coloured box is the material's.
    x_px = pad + 0.03 * HEIGHT * px_per_m + np.array([0.0, HALF_WIDTH * px_per_m])
    y_bottom = img.shape[0] - 1 - pad - 0.03 * HEIGHT * px_per_m  # image rows grow downwards
    for name in ("velocity_00000", "density_00000"):
        mask = material_mask(imgs[name])
        r0, r1, c0, c1 = box(mask)
        # The right wall (6 px wide) covers the last pixels of the material.
        assert abs(c0 - x_px[0]) <= 4 and abs(c1 - x_px[1]) <= 7, (name, c0, c1, x_px)
        assert abs(r1 - y_bottom) <= 4 and abs(r0 - (y_bottom - HEIGHT * px_per_m)) <= 6, name
        assert mask[r0:r1 + 1, c0:c1 + 1].mean() > 0.9, f"{name}: holes in the material"
    # Second time: the top above the cut was removed, the same frame keeps the rest in place.
    for name in ("velocity_00001", "density_00001"):
        r0, r1, _, _ = box(material_mask(imgs[name]))
        assert abs(r1 - y_bottom) <= 4, name
        top = y_bottom - r0
        assert 0.6 * HEIGHT * px_per_m < top < (CUT + 0.01) * px_per_m, (name, top)
        band = material_mask(imgs[name])[: int(y_bottom - (CUT + 0.012) * px_per_m)]
        assert not band.any(), f"{name}: inactive cells were drawn"
    # One colour range per field for the whole run: the scalar bar (below the time) is the
    # same picture at both times, though the top speed grows some tenfold between them.
    for field in ("velocity", "density"):
        a, b = (imgs[f"{field}_0000{i}"][head:, -bar:] for i in (0, 1))
        assert np.array_equal(a, b), f"{field}: the colour range changed between times"


def test_mirror_shows_the_whole_column_and_picks_nearest_time(run_folder, tmp_path):
    (path,) = render.render_fields(run_folder, tmp_path, fields=("density",), times=[0.0049],
                                   mirror_x=True, walls=WALLS, size=SIZE)
    assert path.name == "density_00001.png"
    img = read_png(path)
    _, _, c0, c1 = box(material_mask(img))
    px_per_m = SIZE / (HEIGHT * 1.06)
    assert abs((c1 - c0) - 2 * HALF_WIDTH * px_per_m) <= 9  # both walls cover 3-4 px


def test_animation_has_one_frame_per_written_time(run_folder, tmp_path):
    from PIL import Image

    out = render.render_animation(run_folder, tmp_path / "sub" / "velocity.gif", fps=5,
                                  walls=WALLS, size=SIZE)
    with Image.open(out) as gif:
        assert gif.n_frames == 2
        frames = []
        for i in range(gif.n_frames):
            gif.seek(i)
            frames.append(np.asarray(gif.convert("RGB")))
            assert gif.info["duration"] == 200
    png = read_png(render.render_fields(run_folder, tmp_path, fields=("velocity",),
                                        times=[0.0], size=SIZE, walls=WALLS)[0])
    assert frames[0].shape == png.shape
    for frame in frames:
        assert material_mask(frame).mean() > 0.05


def test_bad_input_is_refused_with_its_name(run_folder, tmp_path):
    with pytest.raises(ValueError, match="index.json"):
        render.render_fields(tmp_path, tmp_path / "out")
    with pytest.raises(ValueError, match=r"'speed'.*density"):
        render.render_fields(run_folder, tmp_path, fields=("speed",))
    # The elastic material has no friction angle, so FieldWriter wrote no M/M_c.
    with pytest.raises(ValueError, match=r"'stress_ratio' is not in .*fields_00000\.xdmf"):
        render.render_fields(run_folder, tmp_path, fields=("stress_ratio",))
    with pytest.raises(ValueError, match="wall"):
        render.render_fields(run_folder, tmp_path, walls=[(0.0, 1.0)])
    with pytest.raises(ValueError, match="GIF"):
        render.render_animation(run_folder, tmp_path / "a.mp4")
    with pytest.raises(ValueError, match="'nonsense'"):
        render.render_animation(run_folder, tmp_path / "a.gif", field="nonsense")
