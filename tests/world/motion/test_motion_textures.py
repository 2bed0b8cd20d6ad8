"""Plane textures: dead leaves, user folder screening, bundled photos, the bank, and the anti-alias pre-filter."""

import warnings

import numpy as np
import pytest
from PIL import Image

from pursuit.config import ConfigError
from pursuit.rng import numpy_stream
from pursuit.world.texture_filter import prefilter, prefilter_for_view, texels_per_pixel
from pursuit.world.textures import (
    BUNDLED_NAMES,
    TextureBank,
    TextureConfig,
    crop_to_aspect,
    dead_leaves,
    leaf_radii,
    load_bundled,
    load_dead_leaves,
    texels_per_degree,
    to_texture,
)

SMALL = dict(size_px=(96, 64), min_side_px=16)


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PURSUIT_CACHE", str(tmp_path / "cache"))


def amplitude_slope(img: np.ndarray, f_lo=0.02, f_hi=0.35) -> float:
    """Log-log slope of the radially averaged amplitude spectrum (Hann window), cycles/px."""
    h, w = img.shape
    win = np.outer(np.hanning(h), np.hanning(w))
    amp = np.abs(np.fft.fft2((img - img.mean()) * win))
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(h), np.fft.fftfreq(w), indexing="ij"))
    bins = np.geomspace(f_lo, f_hi, 16)
    idx = np.digitize(f.ravel(), bins)
    centres, means = [], []
    for k in range(1, len(bins)):
        sel = idx == k
        centres.append(f.ravel()[sel].mean())
        means.append(amp.ravel()[sel].mean())
    return float(np.polyfit(np.log(centres), np.log(means), 1)[0])


def test_leaf_radii_distribution():
    r = leaf_radii(numpy_stream(0, "t"), 200_000, 2.0, 64.0)
    assert r.min() >= 2.0 and r.max() <= 64.0
    # P(r > 4) for pdf ∝ r^-3 on [2, 64]
    expect = (4.0**-2 - 64.0**-2) / (2.0**-2 - 64.0**-2)
    assert abs(np.mean(r > 4.0) - expect) < 0.01


def test_dead_leaves_covers_reproducible_and_natural_spectrum():
    a = dead_leaves(numpy_stream(0, "t"), 256, 256, 2.0, 64.0)
    b = dead_leaves(numpy_stream(0, "t"), 256, 256, 2.0, 64.0)
    assert a.shape == (256, 256) and a.dtype == np.float32
    assert np.isfinite(a).all() and a.min() >= 0 and a.max() <= 1  # every pixel got a leaf
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, dead_leaves(numpy_stream(1, "t"), 256, 256, 2.0, 64.0))
    assert -1.4 <= amplitude_slope(a) <= -0.8
    assert 0.2 < a.std() < 0.4  # uniform grey levels: SD ≈ 0.29


def test_dead_leaves_bank_and_png_cache(tmp_path):
    cfg = TextureConfig(source="dead_leaves", n_dead_leaves=2, **SMALL)
    bank = TextureBank(cfg)
    assert len(bank) == 2
    x = bank.get(1)
    assert x.shape == (64, 96) and x.dtype == np.float32
    assert list((tmp_path / "cache" / "textures").glob("dead_leaves_*.png"))
    again = load_dead_leaves(cfg, 1)  # read back from the PNG
    np.testing.assert_allclose(again, x, atol=1e-5)
    assert not np.array_equal(bank.get(0), x)
    with pytest.raises(ValueError):
        x[0, 0] = 0.5  # cached arrays are read-only


def _write(path, arr, **kw):
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr).save(path, **kw)


def test_user_folder_screening(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "mcgill"
    _write(root / "foliage" / "merry_a.tif", (rng.random((80, 120, 3)) * 255).astype(np.uint8),
           tiffinfo={270: "merry    0.0125"})
    _write(root / "foliage" / "b.png", (rng.random((70, 100)) * 65535).astype(np.uint16))
    _write(root / "snow" / "flat.png", np.full((80, 120), 200, np.uint8))
    _write(root / "tiny.jpg", (rng.random((8, 8, 3)) * 255).astype(np.uint8))
    _write(root / "._hidden.png", (rng.random((80, 120)) * 255).astype(np.uint8))
    (root / "notes.txt").write_text("not an image")
    (root / "broken.png").write_bytes(b"not a png")
    cfg = TextureConfig(dir=str(root), **SMALL)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        bank = TextureBank(cfg)
    messages = " ".join(str(w.message) for w in caught)
    assert "flat.png" in messages and "tiny.jpg" in messages and "broken.png" in messages
    assert [e.category for e in bank.entries] == ["foliage", "foliage"]
    for i in range(len(bank)):
        t = bank.get(i)
        assert t.shape == (64, 96) and t.dtype == np.float32 and 0 <= t.min() and t.max() <= 1
    with pytest.warns(UserWarning, match="texels/deg"):  # 96 texels wide is far below 5 texels/deg
        report = bank.report()
    assert report["counts"] == {"folder:foliage": 2} and report["count"] == 2
    assert bank.summary() == f"2 folder from {root}; native widths 100-120 texels, used at 96x64"
    only = TextureBank(TextureConfig(dir=str(root), categories=("foliage",), **SMALL))
    assert len(only) == 2


def test_user_folder_errors_name_the_folder(tmp_path):
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    with pytest.raises(ConfigError, match="empty_dir"):
        TextureBank(TextureConfig(dir=str(empty), **SMALL))
    with pytest.raises(ConfigError, match="missing_dir"):
        TextureBank(TextureConfig(dir=str(tmp_path / "missing_dir"), **SMALL))
    flat = tmp_path / "flat_dir"
    _write(flat / "a.png", np.zeros((80, 120), np.uint8))
    with pytest.warns(UserWarning, match="a.png"), pytest.raises(ConfigError, match="flat_dir"):
        TextureBank(TextureConfig(dir=str(flat), **SMALL))
    with pytest.raises(ConfigError):
        TextureConfig(source="folder")


def test_bundled_loader_offline():
    img = load_bundled("grass")
    assert img is not None and img.shape == (512, 512)
    with pytest.raises(ValueError):
        load_bundled("eagle")  # pooch-fetched: never allowed
    bank = TextureBank(TextureConfig(source="bundled", **SMALL))
    assert 1 <= len(bank) <= len(BUNDLED_NAMES)
    t = bank.get(bank.sample(np.random.default_rng(0)))
    assert t.shape == (64, 96) and t.dtype == np.float32


def test_auto_without_folder_mixes_dead_leaves_and_bundled():
    bank = TextureBank(TextureConfig(n_dead_leaves=1, **SMALL))
    sources = {e.source for e in bank.entries}
    assert sources == {"dead_leaves", "bundled"}
    with pytest.warns(UserWarning, match="texels/deg"):
        assert "count=" in bank.describe()


def test_conversion_helpers():
    rgb = np.zeros((30, 90, 3), np.uint8)
    rgb[..., 1] = 255
    t = to_texture(rgb, (30, 20))
    assert t.shape == (20, 30) and np.allclose(t, 0.7154, atol=1e-3)
    assert crop_to_aspect(np.zeros((100, 100)), 1.5).shape == (67, 100)
    assert texels_per_degree(2142) == pytest.approx(7.55, abs=0.01)


def test_texels_per_pixel():
    # 2142 texels over 1.98 m, 0.4 m away, f = 285.6 px: 1.515 texels per pixel
    assert texels_per_pixel(1.98, 0.4, 285.6, 2142) == pytest.approx(2142 * 0.4 / (285.6 * 1.98))
    with pytest.raises(ValueError):
        texels_per_pixel(0.0, 0.4, 285.6, 2142)


def test_prefilter_downsample_removes_aliases():
    y, x = np.mgrid[0:256, 0:384]
    grating = (0.5 + 0.4 * np.cos(2 * np.pi * 0.4 * x)).astype(np.float32)  # 0.4 cycles/texel
    ratio = 4.0  # sampling Nyquist: 0.125 cycles/texel
    naive = grating[::4, ::4]
    out, after = prefilter(grating, ratio)
    assert out.shape == (64, 96) and after == pytest.approx(1.0)
    assert naive.std() > 0.2  # nearest-neighbour sampling aliases the grating at full contrast
    assert out[4:-4, 4:-4].std() < 0.01 * naive.std()
    low = (0.5 + 0.4 * np.cos(2 * np.pi * 0.05 * x)).astype(np.float32)  # passband content survives
    assert prefilter(low, ratio)[0][4:-4, 4:-4].std() > 0.2
    same, r = prefilter(grating, 0.8)
    assert same is grating and r == 0.8


def test_prefilter_blur_energy_above_nyquist():
    noise = np.random.default_rng(0).random((256, 256)).astype(np.float32)
    ratio = 4.0
    out, after = prefilter(noise, ratio, mode="blur")
    assert out.shape == noise.shape and after == ratio
    win = np.outer(np.hanning(256), np.hanning(256))  # no wrap-around edges in the periodic FFT
    spec = lambda a: np.abs(np.fft.fft2((a - a.mean()) * win)) ** 2  # noqa: E731
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(256), np.fft.fftfreq(256), indexing="ij"))
    high = f > 1 / (2 * ratio)
    assert spec(out)[high].sum() / spec(out).sum() < 0.015
    assert spec(noise)[high].sum() / spec(noise).sum() > 0.5


def test_prefilter_for_view():
    tex = np.random.default_rng(0).random((142, 214)).astype(np.float32)
    out, after = prefilter_for_view(tex, plane_width_m=0.2, distance_m=0.4, focal_px=28.56)
    assert after <= 1.05 and out.shape[1] < tex.shape[1]


def test_texture_config_round_trip():
    from pursuit.config import from_dict, to_dict

    cfg = TextureConfig(dir="/data/mcgill", categories=("foliage", "man-made"))
    assert from_dict(TextureConfig, to_dict(cfg)) == cfg
    assert from_dict(TextureConfig, to_dict(TextureConfig())) == TextureConfig()
    with pytest.raises(ConfigError):
        TextureConfig(size_px=(100,))
