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
