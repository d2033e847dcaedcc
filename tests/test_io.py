"""Readers and writers: formats, bit depths, stacks, Koala .bin, damaged files."""
import pickle

import numpy as np
import pytest
import tifffile
from PIL import Image

from holopose.io import read_image, read_koala_bin, read_stack, write_image, write_koala_bin


@pytest.fixture
def img8():
    return np.random.default_rng(0).integers(0, 256, size=(40, 56), dtype=np.uint8)


@pytest.mark.parametrize("suffix", [".tif", ".png", ".npy"])
def test_round_trip_8bit(tmp_path, img8, suffix):
    p = write_image(tmp_path / f"a{suffix}", img8)
    out = read_image(p)
    assert out.dtype == np.uint8 and np.array_equal(out, img8)


def test_tiff_bit_depths_and_lzw(tmp_path):
    rng = np.random.default_rng(1)
    img12 = rng.integers(0, 4096, size=(32, 32), dtype=np.uint16)   # 12-bit in uint16
    img16 = rng.integers(0, 65536, size=(32, 32), dtype=np.uint16)
    tifffile.imwrite(tmp_path / "lzw12.tif", img12, compression="lzw")
    tifffile.imwrite(tmp_path / "raw16.tif", img16)
    with tifffile.TiffFile(tmp_path / "lzw12.tif") as t:
        assert t.pages[0].compression == 5   # LZW
    assert np.array_equal(read_image(tmp_path / "lzw12.tif"), img12)
    assert np.array_equal(read_image(tmp_path / "raw16.tif"), img16)
    write_image(tmp_path / "w16.tif", img16)
    assert np.array_equal(read_image(tmp_path / "w16.tif"), img16)


def test_multipage_stack(tmp_path, img8):
    stack = np.stack([img8, img8 // 2, img8 // 3])
    write_image(tmp_path / "s.tif", stack)
    assert np.array_equal(read_stack(tmp_path / "s.tif"), stack)
    assert np.array_equal(read_image(tmp_path / "s.tif", page=2), stack[2])
    with pytest.raises(ValueError, match="page 5"):
        read_image(tmp_path / "s.tif", page=5)


def test_png_16bit_and_bmp(tmp_path, img8):
    Image.fromarray(img8).save(tmp_path / "a.bmp")
    assert np.array_equal(read_image(tmp_path / "a.bmp"), img8)
    img16 = (img8.astype(np.uint16) * 200)
    write_image(tmp_path / "b.png", img16)
    assert np.array_equal(read_image(tmp_path / "b.png"), img16)


def test_koala_bin_round_trip(tmp_path):
    data = np.random.default_rng(2).normal(size=(20, 30)).astype(np.float32)
    write_koala_bin(tmp_path / "k.bin", data, pixel_um=0.6107, height_conversion=53.714e-9)
    k = read_koala_bin(tmp_path / "k.bin")
    assert np.array_equal(k.data, data)
    assert k.pixel_um == pytest.approx(0.6107, rel=1e-6)
    assert k.height_conversion == pytest.approx(53.714e-9, rel=1e-6)
    assert np.array_equal(read_image(tmp_path / "k.bin"), data)
    raw = (tmp_path / "k.bin").read_bytes()
    assert len(raw) == 23 + 4 * 600
    (tmp_path / "t.bin").write_bytes(raw[:-10])
    with pytest.raises(ValueError, match="truncated"):
        read_koala_bin(tmp_path / "t.bin")
    (tmp_path / "h.bin").write_bytes(raw[:10])
    with pytest.raises(ValueError, match="truncated"):
        read_image(tmp_path / "h.bin")


def test_damaged_and_unsupported_files(tmp_path, img8):
    write_image(tmp_path / "a.tif", img8, compress=False)
    raw = (tmp_path / "a.tif").read_bytes()
    (tmp_path / "cut.tif").write_bytes(raw[: len(raw) // 3])
    with pytest.raises(ValueError, match="truncated|cannot read"):
        read_image(tmp_path / "cut.tif")
    (tmp_path / "junk.png").write_bytes(b"not a png at all" * 10)
    with pytest.raises(ValueError, match="cannot read"):
        read_image(tmp_path / "junk.png")
    (tmp_path / "empty.tif").write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        read_image(tmp_path / "empty.tif")
    with pytest.raises(FileNotFoundError):
        read_image(tmp_path / "missing.tif")
    (tmp_path / "x.jpg2").write_bytes(b"12345")
    with pytest.raises(ValueError, match="unsupported"):
        read_image(tmp_path / "x.jpg2")
    with pytest.raises(ValueError, match="unsupported"):
        write_image(tmp_path / "x.gif", img8)


def test_pickled_npy_is_refused(tmp_path):
    obj = np.array([{"evil": 1}], dtype=object)
    with open(tmp_path / "o.npy", "wb") as fh:
        np.save(fh, obj, allow_pickle=True)
    with pytest.raises(ValueError, match="object arrays are refused|pickle"):
        read_image(tmp_path / "o.npy")
    assert pickle  # the module is only imported to make the intent explicit


def test_writes_are_atomic(tmp_path, img8, monkeypatch):
    target = tmp_path / "a.tif"
    write_image(target, img8)
    before = target.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(tifffile, "imwrite", boom)
    with pytest.raises(RuntimeError):
        write_image(target, img8 // 2)
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.tif"]


def test_images_as_users_have_them(tmp_path):
    """JPEG, RGB (to luminance, BT.601), 16-bit grey PNG (kept), multi-frame GIF, BigTIFF and an
    RGB TIFF: each read as one grey frame of the right values; a damaged JPEG is refused."""
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (40, 56), dtype=np.uint8)
    Image.fromarray(grey).save(tmp_path / "g.jpg", quality=100)
    got = read_image(tmp_path / "g.jpg")
    assert got.shape == grey.shape and np.abs(got.astype(int) - grey).mean() < 3
    rgb = rng.integers(0, 256, (40, 56, 3), dtype=np.uint8)
    luma = rgb.astype(float) @ np.array([0.299, 0.587, 0.114])
    Image.fromarray(rgb).save(tmp_path / "c.png")
    assert np.abs(read_image(tmp_path / "c.png").astype(float) - luma).max() <= 1.0
    tifffile.imwrite(tmp_path / "c.tif", rgb, photometric="rgb")
    assert np.abs(read_image(tmp_path / "c.tif") - luma).max() < 1e-3
    deep = (rng.integers(0, 4096, (40, 56)) * 16).astype(np.uint16)
    Image.fromarray(deep).save(tmp_path / "d.png")
    got16 = read_image(tmp_path / "d.png")
    assert got16.dtype == np.uint16 and np.array_equal(got16, deep)
    frames = [Image.fromarray(np.full((20, 30), v, dtype=np.uint8)) for v in (10, 200)]
    frames[0].save(tmp_path / "m.gif", save_all=True, append_images=frames[1:])
    stack = read_stack(tmp_path / "m.gif")
    assert stack.shape == (2, 20, 30) and abs(int(stack[1].mean()) - 200) <= 2
    assert abs(int(read_image(tmp_path / "m.gif", page=1).mean()) - 200) <= 2
    with pytest.raises(ValueError, match="page 2 does not exist"):
        read_image(tmp_path / "m.gif", page=2)
    tifffile.imwrite(tmp_path / "big.tif", np.stack([deep, deep[::-1]]), bigtiff=True)
    assert np.array_equal(read_image(tmp_path / "big.tif", page=1), deep[::-1])
    assert read_stack(tmp_path / "big.tif").shape == (2, 40, 56)
    (tmp_path / "bad.jpg").write_bytes((tmp_path / "g.jpg").read_bytes()[:200])
    with pytest.raises(ValueError, match="bad.jpg"):
        read_image(tmp_path / "bad.jpg")


def test_a_jpeg_hologram_end_to_end(tmp_path):
    """A simulated hologram saved as JPEG (quality 95) goes through `holopose pose`: decoded,
    X, Y within 5 nm, Z within 0.2 um (at quality 75 the artefacts cost 0.8 um of Z)."""
    import json

    from click.testing import CliRunner

    import holopose as hp
    from holopose.cli.main import cli
    s = hp.SetUp.default().replace(shape=(768, 768))
    pose = hp.Pose(x_um=30_000.0, y_um=40_000.0, z_um=20.0, alpha_rad=0.4)
    Image.fromarray(hp.simulate_hologram(s, pose, seed=1)).save(tmp_path / "h.jpg", quality=95)
    res = CliRunner().invoke(cli, ["pose", str(tmp_path / "h.jpg"), "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output.strip().splitlines()[-1])
    assert rec["decoded"] and abs(rec["z_um"] - 20.0) < 0.2
    assert abs(rec["x_um"] - 30_000.0) < 0.005 and abs(rec["y_um"] - 40_000.0) < 0.005
