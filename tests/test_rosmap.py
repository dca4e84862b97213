"""ROS map input / output: map_server YAML + image (nav2 map_io semantics) and OccupancyGrid.

Oracles: pixel values worked out by hand from nav2's rules (module docstring of
seethrough.rosmap), images written byte by byte in the tests, and round trips.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from seethrough import Grid
from seethrough.laser import partition
from seethrough.rosmap import (
    log_odds_to_occupancy,
    occupancy_to_log_odds,
    read_occupancy_grid,
    read_ros_map,
    to_occupancy_grid,
    write_ros_map,
)

YAML = """image: {image}
resolution: {resolution}
origin: [{ox}, {oy}, {yaw}]
negate: {negate}
occupied_thresh: {occ}
free_thresh: {free}
"""


def write_yaml(path, image="m.pgm", resolution=0.05, ox=0.0, oy=0.0, yaw=0.0, negate=0,
               occ=0.65, free=0.196, mode=None):
    text = YAML.format(image=image, resolution=resolution, ox=ox, oy=oy, yaw=yaw,
                       negate=negate, occ=occ, free=free)
    if mode is not None:
        text += f"mode: {mode}\n"
    path.write_text(text)
    return path


def pgm_p5(pixels):
    """Binary PGM of a (h, w) uint8 array; row 0 is the top of the image."""
    px = np.asarray(pixels, dtype=np.uint8)
    h, w = px.shape
    return f"P5\n{w} {h}\n255\n".encode() + px.tobytes()


def read_row(tmp_path, pixels, **yaml_kw):
    """Occupancy of a one-row image under the given YAML fields."""
    (tmp_path / "m.pgm").write_bytes(pgm_p5([pixels]))
    occ, _ = read_ros_map(write_yaml(tmp_path / "m.yaml", **yaml_kw))
    return occ[0].tolist()


# --------------------------------------------------------------------------------------
# Orientation
# --------------------------------------------------------------------------------------


def test_dark_top_left_pixel_lands_in_the_top_left_cell(tmp_path):
    # 3 wide, 2 high; the first byte of the raster is the image's top-left pixel.
    (tmp_path / "m.pgm").write_bytes(b"P5\n3 2\n255\n" + bytes([0, 254, 254, 254, 254, 254]))
    occ, grid = read_ros_map(write_yaml(tmp_path / "m.yaml", resolution=0.5, ox=-1.0, oy=2.0))
    assert occ.dtype == np.int8 and occ.shape == (2, 3)
    want = np.zeros((2, 3), dtype=np.int8)
    want[1, 0] = 100  # row ny - 1 (top), column 0 (left)
    np.testing.assert_array_equal(occ, want)
    assert grid == Grid((2, 3), 0.5, (-1.0, 2.0))
    # The cell's world centre is the top-left of the map.
    x, y = grid.cell_to_world(1, 0)
    assert (float(x), float(y)) == (-0.75, 2.75)


def test_plain_pgm_with_comments(tmp_path):
    (tmp_path / "m.pgm").write_text("P2\n# made by hand\n3 2 # width height\n255\n"
                                    "254 254 0\n254 254 254\n")
    occ, _ = read_ros_map(write_yaml(tmp_path / "m.yaml"))
    np.testing.assert_array_equal(occ, [[0, 0, 0], [0, 0, 100]])


def test_sixteen_bit_pgm_scales_by_maxval(tmp_path):
    # maxval 1000: 0 -> shade 0 (occupied), 1000 -> shade 1 (free), 800 -> occ 0.2 (unknown).
    raster = np.array([0, 1000, 800], dtype=">u2").tobytes()
    (tmp_path / "m.pgm").write_bytes(b"P5\n3 1\n1000\n" + raster)
    occ, _ = read_ros_map(write_yaml(tmp_path / "m.yaml"))
    assert occ.tolist() == [[100, 0, -1]]


# --------------------------------------------------------------------------------------
# nav2 thresholds, by hand
# --------------------------------------------------------------------------------------


def test_trinary_thresholds(tmp_path):
    # occ = 1 - p/255: 0 -> 1.0; 89 -> 0.6510 > 0.65 -> 100; 90 -> 0.6471 -> -1;
    # 205 -> 0.19608 (not < 0.196) -> -1; 206 -> 0.19216 < 0.196 -> 0; 254 -> 0.
    assert read_row(tmp_path, [0, 89, 90, 205, 206, 254]) == [100, 100, -1, -1, 0, 0]


def test_trinary_negate(tmp_path):
    # Negated, occ = p/255: 0 -> 0 (free), 255 -> 1 (occupied), 128 -> 0.502 -> -1.
    assert read_row(tmp_path, [0, 255, 128], negate=1) == [0, 100, -1]


def test_scale_mode(tmp_path):
    # free 0.2, occupied 0.8; between them rint((occ - 0.2) / 0.6 * 100):
    # 128 -> occ 0.49804 -> 49.67 -> 50; 191 -> 0.25098 -> 8.50 (8.497) -> 8;
    # 100 -> 0.60784 -> 67.97 -> 68; 20 -> 0.92157 > 0.8 -> 100; 250 -> 0.0196 -> 0.
    got = read_row(tmp_path, [128, 191, 100, 20, 250], mode="scale", occ=0.8, free=0.2)
    assert got == [50, 8, 68, 100, 0]


def test_scale_mode_transparent_is_unknown(tmp_path):
    from PIL import Image

    gray = np.array([[128, 128, 0]], dtype=np.uint8)
    alpha = np.array([[255, 0, 254]], dtype=np.uint8)  # only fully opaque pixels count
    Image.fromarray(np.stack([gray, alpha], axis=2), mode="LA").save(tmp_path / "m.png")
    occ, _ = read_ros_map(write_yaml(tmp_path / "m.yaml", image="m.png", mode="scale",
                                     occ=0.8, free=0.2))
    assert occ.tolist() == [[50, -1, -1]]


def test_trinary_averages_in_alpha_like_map_server(tmp_path):
    from PIL import Image

    # Opaque gray 205 with alpha: shade = (3 * 205 + 255) / (4 * 255) = 0.8529,
    # occ = 0.1471 < 0.196 -> free (without alpha 205 is unknown); opaque black:
    # shade = 255 / 1020 = 0.25, occ = 0.75 -> occupied.
    rgba = np.array([[[205, 205, 205, 255], [0, 0, 0, 255]]], dtype=np.uint8)
    Image.fromarray(rgba, mode="RGBA").save(tmp_path / "m.png")
    occ, _ = read_ros_map(write_yaml(tmp_path / "m.yaml", image="m.png"))
    assert occ.tolist() == [[0, 100]]


def test_raw_mode(tmp_path):
    # The pixel value is the occupancy if it is 0..100; anything else is unknown.
    assert read_row(tmp_path, [0, 37, 100, 101, 255], mode="raw") == [0, 37, 100, -1, -1]


def test_rgb_png_uses_the_mean_of_the_channels(tmp_path):
    from PIL import Image

    # mean(255, 0, 0) = 85 -> occ = 0.667 > 0.65 -> occupied; mean(255, 255, 0) = 170 ->
    # occ = 0.333 -> unknown; white -> free.
    rgb = np.array([[[255, 0, 0], [255, 255, 0], [255, 255, 255]]], dtype=np.uint8)
    Image.fromarray(rgb, mode="RGB").save(tmp_path / "m.png")
    occ, _ = read_ros_map(write_yaml(tmp_path / "m.yaml", image="m.png"))
    assert occ.tolist() == [[100, -1, 0]]


# --------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------


def test_raw_round_trips_every_value_resolution_and_origin(tmp_path):
    rng = np.random.default_rng(7)
    occ = rng.integers(-1, 101, size=(13, 17)).astype(np.int8)
    grid = Grid((13, 17), 0.05, (-3.25, 1.5e-5))
    yaml_path, image = write_ros_map(tmp_path / "map.yaml", occ, grid, mode="raw")
    assert image.name == "map.pgm" and image.exists()
    back, g = read_ros_map(yaml_path)
    np.testing.assert_array_equal(back, occ)
    assert g == grid  # exact: resolution and origin survive the YAML text


def test_trinary_round_trip_and_intermediate_values(tmp_path):
    occ = np.array([[-1, 0, 100], [20, 21, 64], [65, 100, 0]], dtype=np.int8)
    grid = Grid((3, 3), 0.1, (2.0, -1.0))
    write_ros_map(tmp_path / "map.yaml", occ, grid)
    back, g = read_ros_map(tmp_path / "map.yaml")
    # map_saver: value <= rint(100 * 0.196) = 20 -> free, >= 65 -> occupied, else unknown.
    want = np.array([[-1, 0, 100], [0, -1, -1], [100, 100, 0]], dtype=np.int8)
    np.testing.assert_array_equal(back, want)
    assert g == grid
    # The image itself, top row first: 254 free, 0 occupied, 205 unknown.
    raw = (tmp_path / "map.pgm").read_bytes()
    assert raw.startswith(b"P5\n3 3\n255\n")
    assert list(raw[-9:]) == [0, 0, 254, 254, 205, 205, 205, 254, 0]


def test_scale_write_is_a_png_with_transparent_unknown(tmp_path):
    occ = np.array([[-1, 0, 50, 100]], dtype=np.int8)
    _, image = write_ros_map(tmp_path / "map.yaml", occ, Grid((1, 4)), mode="scale",
                             free_thresh=0.0, occupied_thresh=1.0)
    assert image.suffix == ".png"
    back, _ = read_ros_map(tmp_path / "map.yaml")
    # Pixels rint((100 - v) / 100 * 255) = 255, 128, 0: occ = 0, 0.498, 1 -> with the
    # thresholds 0 and 1, rint(occ * 100) = 0, 50, 100; unknown stays transparent.
    assert back.tolist() == [[-1, 0, 50, 100]]


def test_write_refuses_to_overwrite_without_force(tmp_path):
    occ = np.zeros((2, 2), dtype=np.int8)
    write_ros_map(tmp_path / "map.yaml", occ, Grid((2, 2)))
    with pytest.raises(FileExistsError, match="map"):
        write_ros_map(tmp_path / "map.yaml", occ + 100, Grid((2, 2)))
    write_ros_map(tmp_path / "map.yaml", occ + 100, Grid((2, 2)), force=True)
    assert (read_ros_map(tmp_path / "map.yaml")[0] == 100).all()


def test_write_validates_values_and_thresholds(tmp_path):
    with pytest.raises(ValueError, match="occupancy"):
        write_ros_map(tmp_path / "a.yaml", np.array([[0, 101]]), Grid((1, 2)))
    with pytest.raises(ValueError, match="occupancy"):
        write_ros_map(tmp_path / "a.yaml", np.zeros((2, 2)), Grid((1, 2)))
    with pytest.raises(ValueError, match="free_thresh"):
        # 205 (unknown) would read back as free.
        write_ros_map(tmp_path / "a.yaml", np.zeros((1, 2)), Grid((1, 2)), free_thresh=0.25)
    assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------------------
# Errors name the file and the field
# --------------------------------------------------------------------------------------


def test_malformed_yaml(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("image: m.pgm\nresolution: [0.05\n")
    with pytest.raises(ValueError, match=r"bad\.yaml.*malformed YAML.*line"):
        read_ros_map(p)
    p.write_text("- just\n- a list\n")
    with pytest.raises(ValueError, match="bad.yaml"):
        read_ros_map(p)


@pytest.mark.parametrize("field", ["image", "resolution", "origin", "negate",
                                   "occupied_thresh", "free_thresh"])
def test_missing_field(tmp_path, field):
    (tmp_path / "m.pgm").write_bytes(pgm_p5([[0]]))
    p = write_yaml(tmp_path / "m.yaml")
    p.write_text("\n".join(line for line in p.read_text().splitlines()
                           if not line.startswith(field + ":")))
    with pytest.raises(ValueError, match=rf"m\.yaml.*'{field}'"):
        read_ros_map(p)


@pytest.mark.parametrize(("kw", "field"), [
    ({"resolution": "abc"}, "resolution"),
    ({"resolution": -1}, "resolution"),
    ({"negate": 2}, "negate"),
    ({"occ": 0.1, "free": 0.5}, "free_thresh"),
    ({"occ": 1.5}, "occupied_thresh"),
    ({"yaw": 0.3}, "origin"),
    ({"mode": "fancy"}, "mode"),
])
def test_bad_field_values(tmp_path, kw, field):
    (tmp_path / "m.pgm").write_bytes(pgm_p5([[0]]))
    with pytest.raises(ValueError, match=rf"m\.yaml.*'{field}'"):
        read_ros_map(write_yaml(tmp_path / "m.yaml", **kw))


def test_missing_image_and_non_image(tmp_path):
    p = write_yaml(tmp_path / "m.yaml", image="nowhere.pgm")
    with pytest.raises(FileNotFoundError, match=r"m\.yaml.*'image'.*nowhere\.pgm"):
        read_ros_map(p)
    (tmp_path / "notes.png").write_text("this is not an image\n")
    p = write_yaml(tmp_path / "m.yaml", image="notes.png")
    with pytest.raises(ValueError, match=r"'image'.*notes\.png.*not an image"):
        read_ros_map(p)
    (tmp_path / "short.pgm").write_bytes(b"P5\n4 4\n255\n" + bytes(3))
    p = write_yaml(tmp_path / "m.yaml", image="short.pgm")
    with pytest.raises(ValueError, match=r"short\.pgm.*truncated"):
        read_ros_map(p)
    with pytest.raises(FileNotFoundError, match="absent.yaml"):
        read_ros_map(tmp_path / "absent.yaml")


def test_image_path_absolute_and_number_written_as_text(tmp_path):
    sub = tmp_path / "maps"
    sub.mkdir()
    (tmp_path / "img.pgm").write_bytes(pgm_p5([[0, 254]]))
    # yaml-cpp reads 1e-05 as a number; PyYAML would keep it a string.
    p = write_yaml(sub / "m.yaml", image=str(tmp_path / "img.pgm"), resolution="1e-05")
    occ, g = read_ros_map(p)
    assert occ.tolist() == [[100, 0]] and g.resolution == 1e-05


# --------------------------------------------------------------------------------------
# nav_msgs/OccupancyGrid and log-odds
# --------------------------------------------------------------------------------------


def test_occupancy_grid_message_is_row_major_from_the_origin():
    data = np.zeros(6, dtype=np.int8)
    data[0] = 100  # first element: cell (0, 0), the map's lower-left corner
    data[5] = -1  # last: top-right
    occ, grid = read_occupancy_grid(data, width=3, height=2, resolution=0.25,
                                    origin=(1.0, -2.0, 0.0))
    assert occ.tolist() == [[100, 0, 0], [0, 0, -1]]
    assert grid == Grid((2, 3), 0.25, (1.0, -2.0))
    fields = to_occupancy_grid(occ, grid)
    np.testing.assert_array_equal(fields["data"], data)
    assert (fields["width"], fields["height"], fields["origin"]) == (3, 2, (1.0, -2.0, 0.0))


def test_occupancy_grid_message_rejects_bad_values():
    with pytest.raises(ValueError, match="data"):
        read_occupancy_grid([0, 101], width=2, height=1, resolution=1.0)
    with pytest.raises(ValueError, match="data"):
        read_occupancy_grid([0, -2], width=2, height=1, resolution=1.0)
    with pytest.raises(ValueError, match="data"):
        read_occupancy_grid([0, 1, 2], width=2, height=1, resolution=1.0)
    with pytest.raises(ValueError, match="origin"):
        read_occupancy_grid([0, 1], width=2, height=1, resolution=1.0, origin=(0, 0, 0.5))


def test_occupancy_log_odds_conversions():
    occ = np.array([-1, 0, 50, 75, 25, 100])
    psi = occupancy_to_log_odds(occ)
    c = math.log(999.0)
    np.testing.assert_allclose(psi, [0.0, -c, 0.0, math.log(3.0), -math.log(3.0), c],
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(occupancy_to_log_odds([0, 100], clamp=2.0), [-2.0, 2.0])
    np.testing.assert_allclose(occupancy_to_log_odds([0, 100], clamp=(-1.0, 3.0)), [-1.0, 3.0])
    # Every occupancy value survives occ -> psi -> occ, but 50: p = 1/2 is psi = 0, the
    # prior, which reads back as unknown.
    every = np.arange(-1, 101)
    want = np.where(every == 50, -1, every)
    np.testing.assert_array_equal(log_odds_to_occupancy(occupancy_to_log_odds(every)), want)
    # With psi_th: the trinary map of the partition of Sec. IV.
    free, occupied, _ = partition(psi, 1.0)
    tri = log_odds_to_occupancy(psi, psi_th=1.0)
    assert tri.tolist() == [-1, 0, -1, 100, 0, 100]
    np.testing.assert_array_equal(tri == 0, free)
    np.testing.assert_array_equal(tri == 100, occupied)
    with pytest.raises(ValueError, match="occ"):
        occupancy_to_log_odds([120])
