"""Built-in maps and map files (.npy, .png, .pgm)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from seethrough import maps

EIGHT = np.ones((3, 3), dtype=bool)  # 8-connectivity: a diagonal gap counts as a leak


@pytest.mark.parametrize("shape", [(64, 64), (32, 48), (17, 16), (100, 80)])
@pytest.mark.parametrize("name", maps.BUILTIN_MAPS)
def test_builtin_maps_shape_and_values(name: str, shape: tuple[int, int]) -> None:
    x = maps.builtin_map(name, shape)
    assert x.shape == shape and x.dtype == np.uint8
    assert set(np.unique(x).tolist()) == {0, 1}
    # Obstacles somewhere, and a free border so robots and lasers fit around the map.
    assert 0.02 < x.mean() < 0.6
    assert x[0].sum() == x[-1].sum() == x[:, 0].sum() == x[:, -1].sum() == 0


@pytest.mark.parametrize("shape", [(64, 64), (32, 48), (16, 16)])
def test_fig13_hides_an_inner_structure(shape: tuple[int, int]) -> None:
    x = maps.builtin_map("fig13", shape)
    ny, nx = shape
    # The structure fills most of the grid.
    rows, cols = np.flatnonzero(x.any(axis=1)), np.flatnonzero(x.any(axis=0))
    assert rows[-1] - rows[0] + 1 >= 0.8 * ny and cols[-1] - cols[0] + 1 >= 0.8 * nx
    # Free space reachable from outside (8-connected to the free border).
    free_lab, _ = ndimage.label(x == 0, structure=EIGHT)
    outside = free_lab == free_lab[0, 0]
    # Obstacle pieces: the walls (largest) and at least one detached inner block.
    obs_lab, n_obs = ndimage.label(x == 1, structure=EIGHT)
    sizes = np.bincount(obs_lab.ravel())[1:]
    assert n_obs >= 2
    walls = obs_lab == 1 + int(np.argmax(sizes))
    block = (obs_lab > 0) & ~walls
    # No free cell touching the block is reachable from outside: it is not visible to a
    # laser outside, nor from anywhere a robot could drive to through the entrance.
    around_block = ndimage.binary_dilation(block, structure=EIGHT) & (x == 0)
    assert around_block.any() and not (around_block & outside).any()
    # The entrance lets the outside reach into the structure, from the lower right.
    wr, wc = np.flatnonzero(walls.any(axis=1)), np.flatnonzero(walls.any(axis=0))
    inner = np.zeros_like(outside)
    inner[wr[0] + 2 : wr[-1] - 1, wc[0] + 2 : wc[-1] - 1] = True
    reached = outside & inner
    assert reached.sum() > 0.2 * inner.sum()
    # Free cells of the bottom wall rows (the gap) lie in the right half.
    gap = outside[wr[0], wc[0] : wc[-1] + 1]
    gap_cols = wc[0] + np.flatnonzero(gap)
    assert gap_cols.size > 0 and gap_cols.min() > nx / 2
    # A hidden free region exists (the inner room).
    assert ((x == 0) & ~outside).sum() > 0.05 * inner.sum()


def test_sample_maps_differ_from_fig13() -> None:
    shape = (40, 40)
    fig13 = maps.builtin_map("fig13", shape)
    sample = maps.sample_maps(shape)
    assert len(sample) >= 4
    for x in sample:
        assert x.shape == shape and x.dtype == np.uint8
        assert set(np.unique(x).tolist()) == {0, 1}
        assert not np.array_equal(x, fig13)
    assert len({x.tobytes() for x in sample}) == len(sample)


def test_builtin_map_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="name: expected one of 'fig13'"):
        maps.builtin_map("castle")
    with pytest.raises(ValueError, match="shape: expected a pair"):
        maps.builtin_map("ring", (0, 4))


def _asymmetric() -> np.ndarray:
    # Obstacle in the bottom-left cell only, plus a bar on the top row's right half.
    x = np.zeros((5, 7), dtype=np.uint8)
    x[0, 0] = 1
    x[4, 4:] = 1
    x[2, 3] = 1
    return x


def test_load_npy_round_trip(tmp_path: Path) -> None:
    x = _asymmetric()
    for dtype in (np.uint8, bool, np.float64):
        np.save(tmp_path / "m.npy", x.astype(dtype))
        got = maps.load_map(tmp_path / "m.npy")
        assert got.dtype == np.uint8
        np.testing.assert_array_equal(got, x)


def test_load_png_orientation(tmp_path: Path) -> None:
    x = _asymmetric()
    # As drawn: image row 0 is the top of the map, black = obstacle.
    pixels = np.where(x[::-1] == 1, 0, 255).astype(np.uint8)
    assert pixels[-1, 0] == 0  # the bottom-left pixel of the picture is the obstacle
    Image.fromarray(pixels, mode="L").save(tmp_path / "g.png")
    np.testing.assert_array_equal(maps.load_map(tmp_path / "g.png"), x)
    rgb = np.repeat(pixels[..., None], 3, axis=2)
    rgb[pixels == 255] = [250, 240, 200]  # light colour: free
    rgb[pixels == 0] = [90, 20, 10]  # dark colour: obstacle
    Image.fromarray(rgb, mode="RGB").save(tmp_path / "c.PNG")
    np.testing.assert_array_equal(maps.load_map(tmp_path / "c.PNG"), x)


def test_load_pgm_p2_p5_orientation(tmp_path: Path) -> None:
    x = _asymmetric()
    ny, nx = x.shape
    pixels = np.where(x[::-1] == 1, 0, 255)
    ascii_body = "\n".join(" ".join(str(v) for v in row) for row in pixels)
    p2 = f"P2\n# made by hand\n{nx} {ny}\n255\n{ascii_body}\n"
    (tmp_path / "a.pgm").write_text(p2)
    np.testing.assert_array_equal(maps.load_map(tmp_path / "a.pgm"), x)
    p5 = f"P5 {nx}\n# comment\n{ny} 255\n".encode() + pixels.astype(np.uint8).tobytes()
    (tmp_path / "b.pgm").write_bytes(p5)
    np.testing.assert_array_equal(maps.load_map(tmp_path / "b.pgm"), x)
    # 16-bit raw: big-endian samples; 40000 of 65535 is light (free), 1000 dark.
    wide = np.where(x[::-1] == 1, 1000, 40000).astype(">u2")
    (tmp_path / "c.pgm").write_bytes(f"P5\n{nx} {ny}\n65535\n".encode() + wide.tobytes())
    np.testing.assert_array_equal(maps.load_map(tmp_path / "c.pgm"), x)


def test_load_map_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nothing.npy"):
        maps.load_map(tmp_path / "nothing.npy")
    (tmp_path / "m.txt").write_text("0 1")
    with pytest.raises(ValueError, match=r"m.txt: expected a map file ending in .npy"):
        maps.load_map(tmp_path / "m.txt")
    np.save(tmp_path / "two.npy", np.array([[0, 2], [1, 0]]))
    with pytest.raises(ValueError, match=r"two.npy: expected values 0/1 or bool.*\[2\]"):
        maps.load_map(tmp_path / "two.npy")
    np.save(tmp_path / "cube.npy", np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match=r"cube.npy: expected a 2-D map array"):
        maps.load_map(tmp_path / "cube.npy")
    (tmp_path / "bad.pgm").write_bytes(b"P6\n2 2\n255\n" + bytes(12))
    with pytest.raises(ValueError, match="bad.pgm: expected a PGM file starting with P2 or P5"):
        maps.load_map(tmp_path / "bad.pgm")
    (tmp_path / "short.pgm").write_bytes(b"P5\n4 4\n255\n" + bytes(5))
    with pytest.raises(ValueError, match=r"short.pgm: expected 16 pixels \(4 x 4\), got 5"):
        maps.load_map(tmp_path / "short.pgm")
    (tmp_path / "broken.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="broken.png: cannot read the PNG image"):
        maps.load_map(tmp_path / "broken.png")


def test_map_from_spec(tmp_path: Path) -> None:
    np.testing.assert_array_equal(maps.map_from_spec("ring", (20, 30)),
                                  maps.builtin_map("ring", (20, 30)))
    np.save(tmp_path / "m.npy", _asymmetric())
    np.testing.assert_array_equal(maps.map_from_spec(tmp_path / "m.npy"), _asymmetric())
    with pytest.raises(ValueError, match="map: expected a built-in map"):
        maps.map_from_spec("castle")
