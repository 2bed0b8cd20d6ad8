"""World, textures for the moving plane: a user image folder (e.g. the McGill database), procedural dead leaves,
and the allow-listed scikit-image photos; plus the pre-filter that keeps nearest-neighbour rendering alias-free
(paper, "Training and Testing Environment"; docs/world.md §7).

Every texture is a greyscale float32 array in [0, 1], cropped to the target aspect (3:2) and resized with Pillow's
Lanczos filter to the target size (default 2142 x 1422, the paper's texture size). Loading is lazy with a small
LRU cache: a full-size texture is 12 MB, and the McGill database has about 850 images.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import os
import warnings
from collections import Counter, OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from PIL import Image

from pursuit.config import ConfigError, Validated, param
from pursuit.rng import numpy_stream
from pursuit.world.dead_leaves import dead_leaves, leaf_radii

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm")
# skimage.data loaders whose files ship in the wheel and are CC0 / public domain (docs/world.md §7.2). Never add a
# pooch-fetched loader here: offline it hangs for seconds and then fails.
BUNDLED_NAMES = ("grass", "gravel", "brick", "camera", "chelsea", "coffee", "astronaut", "rocket")
_DEAD_LEAVES_VERSION = 1  # bump when the generator changes, so cached PNGs are not reused
_LUMA = np.array([0.2125, 0.7154, 0.0721])  # Rec. 709 weights, as skimage.color.rgb2gray


@dataclass(frozen=True, kw_only=True)
class TextureConfig(Validated):
    """Where plane textures come from and how they are screened and sized."""

    dir: str = param("", doc="user image folder (searched recursively); '' = none")
    source: Literal["auto", "folder", "bundled", "dead_leaves"] = param(
        "auto", doc="auto: the folder if dir is set, else dead leaves + bundled skimage photos"
    )
    categories: tuple[str, ...] = param((), doc="only these first-level sub-folders of dir (empty = all)")
    size_px: tuple[int, ...] = param((2142, 1422), low=8, doc="target texture size (width, height), texels")
    n_dead_leaves: int = param(16, low=0, doc="number of procedural dead-leaves textures")
    dead_leaves_seed: int = param(0, low=0, doc="seed of the dead-leaves set (a fixed 'database', not the run seed)")
    dead_leaves_r_min_px: float = param(2.0, low=0.5, doc="smallest leaf radius, texels")
    dead_leaves_r_max_frac: float = param(0.25, low=0.0, low_open=True, high=1.0, doc="largest radius / width")
    min_side_px: int = param(256, low=1, doc="images whose shorter side is smaller are skipped")
    min_rms_contrast: float = param(0.03, low=0.0, doc="images with a smaller intensity SD (in [0,1]) are skipped")
    lru_size: int = param(4, low=1, doc="textures kept in memory")
    disk_cache: bool = param(True, doc="cache dead leaves as PNG ($PURSUIT_CACHE/textures, ~/.cache/pursuit/textures)")
    plane_width_deg: float = param(136.0, low=1.0, high=179.0, doc="horizontal angle of the plane, for texels/deg")
    min_texels_per_deg: float = param(5.0, low=0.0, doc="warn below this resolution at the plane centre")

    def _check(self) -> None:
        if len(self.size_px) != 2:
            raise ConfigError(f"size_px must be (width, height), got {self.size_px}")
        if self.source == "folder" and not self.dir:
            raise ConfigError("source = 'folder' needs dir to be set to an image folder")


# ---------------------------------------------------------------------------------------------------------------
# conversion


def to_grey(img: np.ndarray) -> np.ndarray:
    """Greyscale float64 in [0, 1] of an image array (H, W), (H, W, 1..4) of any integer or float dtype."""
    arr = np.asarray(img)
    if arr.dtype == bool:
        arr = arr.astype(float)
    elif np.issubdtype(arr.dtype, np.integer):
        top = 255.0 if arr.max(initial=0) <= 255 else (65535.0 if arr.max() <= 65535 else float(arr.max()))
        arr = arr / top
    arr = np.clip(arr.astype(float), 0.0, 1.0)
    if arr.ndim == 3:
        arr = arr[..., 0] if arr.shape[2] in (1, 2) else arr[..., :3] @ _LUMA
    return arr


def crop_to_aspect(img: np.ndarray, aspect: float) -> np.ndarray:
    """Central crop of (H, W) to width/height = ``aspect``."""
    h, w = img.shape
    if w / h > aspect:
        cw = max(1, round(h * aspect))
        x0 = (w - cw) // 2
        return img[:, x0 : x0 + cw]
    ch = max(1, round(w / aspect))
    y0 = (h - ch) // 2
    return img[y0 : y0 + ch, :]


def resize(img: np.ndarray, size_px: tuple[int, int]) -> np.ndarray:
    """Lanczos resize of (H, W) to ``size_px`` = (width, height); float32 clipped to [0, 1]."""
    out = Image.fromarray(np.ascontiguousarray(img, dtype=np.float32), mode="F").resize(size_px, Image.LANCZOS)
    return np.clip(np.asarray(out, dtype=np.float32), 0.0, 1.0)


def to_texture(img: np.ndarray, size_px: tuple[int, int]) -> np.ndarray:
    """Grey, crop to the aspect of ``size_px`` (width, height), resize: (height, width) float32 in [0, 1]."""
    grey = crop_to_aspect(to_grey(img), size_px[0] / size_px[1])
    return resize(grey, size_px)


def rms_contrast(img: np.ndarray) -> float:
    """SD of the [0, 1] intensities (flat images such as sky or snow score near 0)."""
    return float(np.std(img))


def texels_per_degree(width_texels: float, plane_width_deg: float = 136.0) -> float:
    """Texels per degree at the centre of a plane seen head-on that spans ``plane_width_deg`` horizontally."""
    return width_texels / (2 * math.tan(math.radians(plane_width_deg / 2))) * math.pi / 180


# ---------------------------------------------------------------------------------------------------------------
# sources


def cache_dir() -> Path:
    """``$PURSUIT_CACHE/textures`` if the variable is set, else ``~/.cache/pursuit/textures``."""
    root = os.environ.get("PURSUIT_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "pursuit") / "textures"


def dead_leaves_key(cfg: TextureConfig, index: int) -> str:
    """Cache key of dead-leaves texture ``index``: a hash of every setting that changes its pixels."""
    spec = {
        "v": _DEAD_LEAVES_VERSION, "seed": cfg.dead_leaves_seed, "index": index, "size": list(cfg.size_px),
        "r_min": cfg.dead_leaves_r_min_px, "r_max_frac": cfg.dead_leaves_r_max_frac,
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def make_dead_leaves(cfg: TextureConfig, index: int) -> np.ndarray:
    """Dead-leaves texture ``index`` of the set (stream ``world.texture.dead_leaves.<index>``), (H, W) float32."""
    width, height = cfg.size_px
    rng = numpy_stream(cfg.dead_leaves_seed, f"world.texture.dead_leaves.{index}")
    return dead_leaves(rng, width, height, cfg.dead_leaves_r_min_px, cfg.dead_leaves_r_max_frac * width)


def load_dead_leaves(cfg: TextureConfig, index: int) -> np.ndarray:
    """Dead-leaves texture ``index``, from the PNG cache when present (16-bit, so quantisation is < 1e-5)."""
    path = cache_dir() / f"dead_leaves_{dead_leaves_key(cfg, index)}.png"
    if cfg.disk_cache and path.exists():
        try:
            with Image.open(path) as im:
                return (np.asarray(im, dtype=np.float32) / 65535.0).astype(np.float32)
        except OSError:
            pass  # a damaged cache file is regenerated below
    tex = make_dead_leaves(cfg, index)
    q = np.round(tex * 65535.0).astype(np.uint16)
    if cfg.disk_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        Image.fromarray(q).save(tmp, format="PNG")
        os.replace(tmp, path)  # atomic: parallel runs never read a half-written file
    return q.astype(np.float32) / 65535.0


def load_bundled(name: str) -> np.ndarray | None:
    """A photo from ``skimage.data`` on the allow-list, or None (with a warning) when it cannot be loaded."""
    if name not in BUNDLED_NAMES:
        raise ValueError(f"{name!r} is not an allow-listed bundled image; allowed: {', '.join(BUNDLED_NAMES)}")
    try:
        return _bundled_pixels(name)
    except Exception as err:  # noqa: BLE001 - a missing or broken file degrades to the other sources
        warnings.warn(f"bundled texture {name!r} could not be loaded ({err}); skipped", stacklevel=2)
        return None


@functools.lru_cache(maxsize=None)
def _bundled_pixels(name: str) -> np.ndarray:
    """The decoded photo, read-only and decoded once per process: every world builds a texture library, and the
    eight PNG decodes cost about 0.1-0.2 s each time (a failure is not cached)."""
    import skimage.data

    img = np.asarray(getattr(skimage.data, name)())
    img.setflags(write=False)
    return img


def read_image(path: Path) -> np.ndarray:
    """Pixels of an image file (Pillow; ``tifffile`` as a fallback for TIFFs Pillow cannot decode)."""
    try:
        with Image.open(path) as im:
            if im.mode in ("P", "PA", "CMYK", "YCbCr", "LAB", "HSV"):
                im = im.convert("RGB")
            return np.asarray(im)
    except OSError:
        if path.suffix.lower() not in (".tif", ".tiff"):
            raise
        import tifffile

        return np.asarray(tifffile.imread(path))


def scan_folder(folder: str | Path, categories: tuple[str, ...] = ()) -> list[Path]:
    """Sorted image files under ``folder`` (recursive), skipping hidden and ``._*`` files and hidden folders.

    Raises:
        ConfigError: naming the folder when it does not exist or holds no image files.
    """
    root = Path(folder).expanduser()
    if not root.is_dir():
        raise ConfigError(f"texture folder {str(root)!r} does not exist or is not a folder")
    paths = sorted(
        p for p in root.rglob("*")
        if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()
        and not any(part.startswith(".") for part in p.relative_to(root).parts)
        and (not categories or category_of(root, p) in categories)
    )
    if not paths:
        kinds = " ".join(IMAGE_SUFFIXES)
        raise ConfigError(f"texture folder {str(root)!r} holds no image files ({kinds}; categories {categories})")
    return paths


def category_of(root: Path, path: Path) -> str:
    """First sub-folder of ``path`` below ``root`` ('' for files directly in ``root``)."""
    parts = path.relative_to(root).parts
    return parts[0] if len(parts) > 1 else ""


def screen(cfg: TextureConfig, name: str, img: np.ndarray) -> bool:
    """True when ``img`` is big enough and not nearly flat; otherwise warn, naming ``name``, and return False."""
    grey = to_grey(img)
    if min(grey.shape[:2]) < cfg.min_side_px:
        warnings.warn(f"texture {name} skipped: {grey.shape[1]}x{grey.shape[0]} px is below min_side_px = "
                      f"{cfg.min_side_px}", stacklevel=3)
        return False
    contrast = rms_contrast(grey)
    if contrast < cfg.min_rms_contrast:
        warnings.warn(f"texture {name} skipped: RMS contrast {contrast:.4f} is below min_rms_contrast = "
                      f"{cfg.min_rms_contrast}", stacklevel=3)
        return False
    return True


@dataclass(frozen=True)
class TextureEntry:
    """One texture of a bank: where it comes from and its native resolution.

    Attributes:
        source: 'folder', 'bundled' or 'dead_leaves'.
        name: file path, skimage loader name, or dead-leaves index as text.
        category: first sub-folder for folder images, else the source.
        native_width: width in texels of the 3:2 crop before resizing (sets the real texels per degree).
    """

    source: str
    name: str
    category: str
    native_width: int


def _native_width(shape: tuple[int, ...], aspect: float) -> int:
    h, w = shape[:2]
    return int(min(w, round(h * aspect)))


class TextureBank:
    """The set of plane textures; ``get(i)`` gives (H, W) float32 in [0, 1] at ``cfg.size_px``.

    Folder images are screened once when the bank is built (each file is read once); the pixels of every texture
    are produced only on demand and kept in an LRU cache of ``cfg.lru_size`` textures.

    Raises:
        ConfigError: for a folder that is missing, empty or holds no usable image (the message names it),
            or when no texture is available at all.
    """

    def __init__(self, cfg: TextureConfig) -> None:
        self.cfg = cfg
        self._bundled: dict[str, np.ndarray] = {}
        self._lru: OrderedDict[int, np.ndarray] = OrderedDict()
        use_folder = cfg.source == "folder" or (cfg.source == "auto" and cfg.dir)
        entries = self._folder_entries() if use_folder else []
        if not use_folder and cfg.source in ("auto", "dead_leaves"):
            w = cfg.size_px[0]
            entries += [TextureEntry("dead_leaves", str(i), "dead_leaves", w) for i in range(cfg.n_dead_leaves)]
        if not use_folder and cfg.source in ("auto", "bundled"):
            entries += self._bundled_entries()
        if not entries:
            raise ConfigError(f"no textures available for source = {cfg.source!r} (n_dead_leaves = "
                              f"{cfg.n_dead_leaves}, dir = {cfg.dir!r})")
        self.entries: tuple[TextureEntry, ...] = tuple(entries)
        log.info("textures: %s", self.summary())

    def summary(self) -> str:
        """One line: how many textures from which sources, their native widths and the size they are used at."""
        counts = Counter(e.source for e in self.entries)
        widths = [e.native_width for e in self.entries]
        where = f" from {self.cfg.dir}" if "folder" in counts else ""
        return (", ".join(f"{n} {src.replace('_', ' ')}" for src, n in counts.items()) + where
                + f"; native widths {min(widths)}-{max(widths)} texels, used at {self.cfg.size_px[0]}x"
                  f"{self.cfg.size_px[1]}")

    def _folder_entries(self) -> list[TextureEntry]:
        root = Path(self.cfg.dir).expanduser()
        aspect, out = self.cfg.size_px[0] / self.cfg.size_px[1], []
        for path in scan_folder(root, self.cfg.categories):
            try:
                img = read_image(path)
            except Exception as err:  # noqa: BLE001 - one unreadable file must not stop the run
                warnings.warn(f"texture {path} skipped: cannot be read ({err})", stacklevel=3)
                continue
            if screen(self.cfg, str(path), img):
                out.append(TextureEntry("folder", str(path), category_of(root, path), _native_width(img.shape, aspect)))
        if not out:
            raise ConfigError(f"texture folder {str(root)!r} holds no usable image (all too small, flat or unreadable)")
        return out

    def _bundled_entries(self) -> list[TextureEntry]:
        aspect, out = self.cfg.size_px[0] / self.cfg.size_px[1], []
        for name in BUNDLED_NAMES:
            img = load_bundled(name)
            if img is not None and screen(self.cfg, f"skimage.data.{name}", img):
                self._bundled[name] = img
                out.append(TextureEntry("bundled", name, "bundled", _native_width(img.shape, aspect)))
        return out

    def __len__(self) -> int:
        return len(self.entries)

    def sample(self, rng: np.random.Generator) -> int:
        """A uniformly drawn texture index (use the stream ``world.texture``)."""
        return int(rng.integers(len(self.entries)))

    def get(self, index: int) -> np.ndarray:
        """Texture ``index`` as (H, W) float32 in [0, 1]; do not modify it (it is shared through the cache)."""
        if index in self._lru:
            self._lru.move_to_end(index)
            return self._lru[index]
        tex = self._load(self.entries[index])
        tex.setflags(write=False)
        self._lru[index] = tex
        while len(self._lru) > self.cfg.lru_size:
            self._lru.popitem(last=False)
        return tex

    def _load(self, entry: TextureEntry) -> np.ndarray:
        size = (self.cfg.size_px[0], self.cfg.size_px[1])
        if entry.source == "dead_leaves":
            return load_dead_leaves(self.cfg, int(entry.name))
        img = self._bundled[entry.name] if entry.source == "bundled" else read_image(Path(entry.name))
        return to_texture(img, size)

    def report(self) -> dict[str, Any]:
        """Source, counts per source and category, and texels per degree at the plane centre (native pixels).

        Warns when the median resolution is below ``cfg.min_texels_per_deg`` (the fine fovea samples 5 px/deg).
        """
        width = self.cfg.size_px[0]  # resizing up adds no detail, resizing down removes it
        tpd = np.array([texels_per_degree(min(e.native_width, width), self.cfg.plane_width_deg) for e in self.entries])
        counts = Counter(f"folder:{e.category}" if e.source == "folder" else e.source for e in self.entries)
        out = {"source": self.cfg.source, "dir": self.cfg.dir, "count": len(self.entries), "counts": dict(counts),
               "texels_per_deg_min": float(tpd.min()), "texels_per_deg_median": float(np.median(tpd))}
        if out["texels_per_deg_median"] < self.cfg.min_texels_per_deg:
            warnings.warn(f"textures give only {out['texels_per_deg_median']:.1f} texels/deg at the plane centre "
                          f"(< {self.cfg.min_texels_per_deg}); the fine fovea will see blurred textures", stacklevel=2)
        return out

    def describe(self) -> str:
        """One log line built from :meth:`report`."""
        r = self.report()
        return (f"textures: source={r['source']} count={r['count']} {r['counts']} texels/deg at plane centre: "
                f"min {r['texels_per_deg_min']:.1f}, median {r['texels_per_deg_median']:.1f}")


# ---------------------------------------------------------------------------------------------------------------
# anti-aliasing for a nearest-neighbour renderer without mipmaps


__all__ = [
    "BUNDLED_NAMES", "IMAGE_SUFFIXES", "TextureBank", "TextureConfig", "TextureEntry", "cache_dir",
    "crop_to_aspect", "dead_leaves", "leaf_radii", "load_bundled", "load_dead_leaves", "make_dead_leaves",
    "read_image", "rms_contrast", "scan_folder", "screen", "texels_per_degree",
    "to_grey", "to_texture",
]
