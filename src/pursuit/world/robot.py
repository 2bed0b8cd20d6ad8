"""World layer, robot model: builds (once, into a cache) a trimmed, decimated iCub URDF with a right-eye camera link.

The source is the official ``icub-models`` package (or a user URDF such as pyCub's ``full.urdf``). The trimmed copy
keeps the kinematic chain root -> right hand, root -> head (and the eye chain), keeps only the right-arm and hand
visuals, drops all collisions, decimates the meshes with ``fast-simplification`` and writes them as binary STL with
absolute paths, so pybullet and MuJoCo both load it without ``package://`` resolution (docs/world.md §1.2).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pursuit.config import ConfigError, Validated, param

log = logging.getLogger(__name__)

ARM_JOINTS = ("r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow")
WRIST_JOINTS = ("r_wrist_prosup", "r_wrist_pitch", "r_wrist_yaw")
EYE_JOINTS = ("r_eye_pan_joint", "eyes_tilt")  # order of eye_deg: [pan, tilt]
HAND_LINK = "r_hand"
EYE_LINK = "r_eye"
HEAD_LINK = "head"
ARM_ROOT_JOINT = "r_shoulder_pitch"  # every link below it (the right arm and hand) keeps its visuals
WRIST_LIMITS_DEG = ((-60.0, 60.0), (-80.0, 25.0), (-20.0, 25.0))
_BUILD_VERSION = "4"  # bump when the trimming code changes, so caches rebuild
_TINY_INERTIAL = '<inertial><mass value="0.01"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>'


class RobotModelError(RuntimeError):
    """The robot URDF cannot be found, read or parsed."""


@dataclass(frozen=True, kw_only=True)
class RobotConfig(Validated):
    """Which iCub model to use and how to pose its fixed joints."""

    model: str = param("iCubGazeboV2_5", doc="icub-models robot name (STL meshes; v2.x)")
    urdf_path: str = param("", doc="user URDF (e.g. pyCub iCub/full.urdf); empty uses icub-models")
    home_arm_deg: tuple[float, float, float, float] = param(
        (-82.0, 22.0, 40.0, 90.0), low=-180.0, high=180.0, doc="home (shoulder pitch, roll, yaw, elbow), deg"
    )
    wrist_deg: tuple[float, float, float] = param(
        (-60.0, 12.5, -5.0), low=-90.0, high=90.0, doc="fixed wrist (prosup, pitch, yaw), deg (docs/world.md §1.4)"
    )
    decimation: float = param(2.0, low=1.0, high=100.0, doc="mesh triangle reduction factor (arm+hand ~25k tris)")
    min_triangles: int = param(1200, low=4, doc="meshes at or below this many triangles are not decimated")
    palm_point_m: tuple[float, float, float] = param(
        (-0.056, -0.005, 0.038), low=-0.3, high=0.3, doc="hand centre in the r_hand frame, m"
    )
    cache_dir: str = param("", doc="cache folder; empty uses $PURSUIT_CACHE or ~/.cache/pursuit")

    def _check(self) -> None:
        for name, value, (lo, hi) in zip(WRIST_JOINTS, self.wrist_deg, WRIST_LIMITS_DEG):
            if not lo <= value <= hi:
                raise ConfigError(f"wrist_deg: {name} = {value} is outside the joint limits [{lo}, {hi}] deg")


@dataclass(frozen=True)
class RobotModel:
    """A built robot model.

    Attributes:
        cfg: the config it was built from.
        urdf_path: the trimmed URDF (absolute mesh paths, only right-arm visuals, no collisions).
        mesh_dir: folder of its decimated STL meshes (unique file names, as MuJoCo needs).
        n_triangles: total visual triangles.
        source: the URDF it was built from.
    """

    cfg: RobotConfig
    urdf_path: Path
    mesh_dir: Path
    n_triangles: int
    source: Path


def cache_root(cfg: RobotConfig) -> Path:
    """Cache folder: ``cfg.cache_dir``, else ``$PURSUIT_CACHE``, else ``~/.cache/pursuit``."""
    if cfg.cache_dir:
        return Path(cfg.cache_dir).expanduser()
    env = os.environ.get("PURSUIT_CACHE", "")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "pursuit"


def source_urdf(cfg: RobotConfig) -> Path:
    """The URDF to trim: the user's file or the installed icub-models one. Raises RobotModelError if unusable."""
    if cfg.urdf_path:
        path = Path(cfg.urdf_path).expanduser().resolve()
    else:
        import icub_models

        try:
            path = Path(icub_models.get_model_file(cfg.model))
        except Exception as err:  # noqa: BLE001 - icub_models raises various errors for unknown names
            raise RobotModelError(f"icub-models has no robot {cfg.model!r}: {err}") from None
    if not path.is_file():
        raise RobotModelError(f"robot URDF {str(path)!r} does not exist (set robot.urdf_path to a readable URDF)")
    if not os.access(path, os.R_OK):
        raise RobotModelError(f"robot URDF {str(path)!r} is not readable (check its permissions)")
    return path


def build_robot_model(cfg: RobotConfig | None = None) -> RobotModel:
    """Build the trimmed model into the cache on first use, or load the cached one.

    The cache key hashes the source URDF's bytes and every build setting, so editing either rebuilds.
    """
    cfg = cfg or RobotConfig()
    src = source_urdf(cfg)
    try:
        data = src.read_bytes()
    except OSError as err:
        raise RobotModelError(f"cannot read robot URDF {str(src)!r}: {err.strerror}") from None
    settings = {"v": _BUILD_VERSION, "src": str(src), "dec": cfg.decimation, "min": cfg.min_triangles}
    key = hashlib.sha256(data + json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]
    out = cache_root(cfg) / f"robot-{key}"
    if not (out / "model.urdf").is_file():
        _build_into(src, data, out, cfg)
    meta = json.loads((out / "meta.json").read_text())
    return RobotModel(cfg, out / "model.urdf", out / "meshes", int(meta["n_triangles"]), src)


def _build_into(src: Path, data: bytes, out: Path, cfg: RobotConfig) -> None:
    """Write the trimmed URDF and meshes to a temp folder, then move it into place (atomic for readers)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=out.parent))
    try:
        (tmp / "meshes").mkdir()
        try:
            root = ET.fromstring(data)
        except ET.ParseError as err:
            raise RobotModelError(f"robot URDF {str(src)!r} is not valid XML: {err}") from None
        robot, n_tri = _trim(root, src, tmp / "meshes", out / "meshes", cfg)
        ET.indent(robot)
        (tmp / "model.urdf").write_text(ET.tostring(robot, encoding="unicode"))
        meta = {"n_triangles": n_tri, "source": str(src), "decimation": cfg.decimation, "min_triangles": cfg.min_triangles}
        (tmp / "meta.json").write_text(json.dumps(meta))
        try:
            os.replace(tmp, out)
        except OSError:  # another process built it first
            shutil.rmtree(tmp, ignore_errors=True)
        log.info("built robot model %s (%d triangles) from %s", out, n_tri, src)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _tree(root: ET.Element) -> tuple[dict[str, ET.Element], dict[str, ET.Element]]:
    """Links by name and joints by child link name."""
    links = {e.get("name"): e for e in root.findall("link")}
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    return links, joints


def _ancestors(link: str, joints: dict[str, ET.Element]) -> set[str]:
    out = {link}
    while link in joints:
        link = joints[link].find("parent").get("link")
        out.add(link)
    return out


def _descendants(link: str, joints: dict[str, ET.Element]) -> set[str]:
    children: dict[str, list[str]] = {}
    for child, j in joints.items():
        children.setdefault(j.find("parent").get("link"), []).append(child)
    out, todo = set(), [link]
    while todo:
        name = todo.pop()
        out.add(name)
        todo += children.get(name, [])
    return out


def _trim(root: ET.Element, src: Path, tmp_mesh: Path, final_mesh: Path, cfg: RobotConfig) -> tuple[ET.Element, int]:
    """The trimmed robot element and its triangle count."""
    links, joints = _tree(root)
    for name in (HAND_LINK, HEAD_LINK):
        if name not in links:
            raise RobotModelError(f"robot URDF {str(src)!r} has no link {name!r}; is it an iCub model?")
    arm_root = [child for child, j in joints.items() if j.get("name") == ARM_ROOT_JOINT]
    if not arm_root:
        raise RobotModelError(f"robot URDF {str(src)!r} has no joint {ARM_ROOT_JOINT!r}; is it an iCub model?")
    keep = _ancestors(HAND_LINK, joints) | _ancestors(HEAD_LINK, joints) | _descendants(HAND_LINK, joints)
    if EYE_LINK in links:
        keep |= _ancestors(EYE_LINK, joints)
    visual = _descendants(arm_root[0], joints)
    robot = ET.Element("robot", name=root.get("name", "icub") + "_trimmed")
    robot.extend(root.findall("material"))  # named colours that visuals may refer to
    n_tri = 0
    for name, link in links.items():
        if name not in keep:
            continue
        new = ET.SubElement(robot, "link", name=name)
        # Massless links make pybullet warn and MuJoCo reject moving bodies: give them a tiny inertia.
        new.append(link.find("inertial") if link.find("inertial") is not None else ET.fromstring(_TINY_INERTIAL))
        for i, vis in enumerate(link.findall("visual") if name in visual else []):
            n_tri += _copy_visual(vis, new, f"{name}_{i}", src, tmp_mesh, final_mesh, cfg)
    for child, joint in joints.items():
        if child in keep:
            robot.append(joint)
    if EYE_LINK not in links:
        _add_right_eye(robot)
    return robot, n_tri


def _copy_visual(vis, link, stem, src, tmp_mesh, final_mesh, cfg) -> int:
    """Append ``vis`` to ``link``, with its mesh decimated and written as ``stem``.stl; returns its triangles."""
    mesh = vis.find("geometry/mesh")
    if mesh is not None:
        tris = load_mesh(resolve_mesh_path(mesh.get("filename"), src))
        tris = decimate(tris, cfg.decimation, cfg.min_triangles)
        write_stl(tmp_mesh / f"{stem}.stl", tris)
        mesh.set("filename", str(final_mesh / f"{stem}.stl"))
    link.append(vis)
    return 0 if mesh is None else len(tris)


def _add_right_eye(robot: ET.Element) -> None:
    """Attach pyCub's two eye joints to ``head`` (docs/world.md §1.3); ``r_eye`` is the camera (z optical, y down)."""
    for name in ("eyes_tilt_frame", EYE_LINK):
        robot.append(ET.fromstring(f'<link name="{name}">{_TINY_INERTIAL}</link>'))
    robot.append(ET.fromstring(
        '<joint name="eyes_tilt" type="revolute"><parent link="head"/><child link="eyes_tilt_frame"/>'
        '<origin xyz="0 0.104897 0.0455907" rpy="-2.356187 1.570796 0.785406"/><axis xyz="0 0 1"/>'
        '<limit lower="-0.7" upper="0.7" effort="10" velocity="10"/></joint>'))
    robot.append(ET.fromstring(
        '<joint name="r_eye_pan_joint" type="revolute"><parent link="eyes_tilt_frame"/><child link="r_eye"/>'
        '<origin xyz="0 0 0.034" rpy="0 -1.5707963267948966 0"/><axis xyz="0 1 0"/>'
        '<limit lower="-0.96" upper="0.7" effort="10" velocity="10"/></joint>'))


def resolve_mesh_path(filename: str, urdf: Path) -> Path:
    """Find a URDF mesh file: ``package://PKG/rest`` is searched for up the URDF's folders; others are relative."""
    if filename.startswith("package://"):
        pkg, _, rest = filename[len("package://"):].partition("/")
        for d in [urdf.parent, *urdf.parent.parents]:
            for cand in (d / pkg / rest, d / rest, *([d / rest] if d.name == pkg else [])):
                if cand.is_file():
                    return cand
        raise RobotModelError(f"cannot find mesh {filename!r} near {str(urdf)!r}")
    path = Path(filename.removeprefix("file://"))
    path = path if path.is_absolute() else urdf.parent / path
    if not path.is_file():
        raise RobotModelError(f"cannot find mesh {filename!r} (looked at {str(path)!r})")
    return path


def load_mesh(path: Path) -> np.ndarray:
    """Triangles of an STL (binary or ASCII) or OBJ file, float64 (T,3,3) in file units."""
    data = path.read_bytes()
    if path.suffix.lower() == ".obj":
        return _load_obj(data.decode(errors="replace"))
    if path.suffix.lower() != ".stl":
        raise RobotModelError(f"mesh {str(path)!r}: only STL and OBJ are supported (DAE renders black)")
    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if len(data) == 84 + 50 * n:
        rec = np.frombuffer(data, np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), n, 84)
        return rec["v"].astype(np.float64)
    nums = re.findall(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)", data)
    return np.array(nums, dtype=np.float64).reshape(-1, 3, 3)


def _load_obj(text: str) -> np.ndarray:
    verts, faces = [], []
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts and parts[0] == "f":
            idx = [int(p.split("/")[0]) for p in parts[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]  # fan triangulation
    return np.asarray(verts, np.float64)[np.asarray(faces, np.int64)]


def decimate(tris: np.ndarray, factor: float, min_triangles: int) -> np.ndarray:
    """Reduce a triangle soup (T,3,3) about ``factor``-fold with fast-simplification (quadric decimation)."""
    if factor <= 1.0 or len(tris) <= min_triangles:
        return tris
    import fast_simplification

    # STL is a triangle soup: weld shared corners first, or the decimator sees disconnected triangles.
    points, inverse = np.unique(np.round(tris.reshape(-1, 3), 9), axis=0, return_inverse=True)
    faces = inverse.reshape(-1, 3)
    reduction = 1.0 - max(1.0 / factor, min_triangles / len(tris))
    p_out, f_out = fast_simplification.simplify(points, faces, target_reduction=reduction)
    return np.asarray(p_out, np.float64)[np.asarray(f_out, np.int64)]


def write_stl(path: Path, tris: np.ndarray) -> None:
    """Write triangles (T,3,3) as binary STL, with face normals."""
    tris = np.asarray(tris, np.float32)
    normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    rec = np.zeros(len(tris), np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    rec["n"], rec["v"] = normals, tris
    path.write_bytes(b"pursuit trimmed iCub mesh".ljust(80, b" ") + len(tris).to_bytes(4, "little") + rec.tobytes())


__all__ = [
    "ARM_JOINTS",
    "EYE_JOINTS",
    "EYE_LINK",
    "HAND_LINK",
    "WRIST_JOINTS",
    "RobotConfig",
    "RobotModel",
    "RobotModelError",
    "build_robot_model",
    "cache_root",
    "decimate",
    "load_mesh",
    "resolve_mesh_path",
    "source_urdf",
    "write_stl",
]
