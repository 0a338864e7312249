"""The model file's text as Drake can parse it with a SceneGraph: every mesh URI resolved to a file,
STL and DAE collision meshes and STL visual meshes converted to OBJ in a cache, and the mimic
tags of locked joints taken out.

With a SceneGraph, Drake 1.51's Parser computes a convex hull of each collision mesh and takes
only .obj, .vtk and .gltf for it; Meshcat draws .obj, .gltf and .dae visuals and leaves an .stl
one out. The conversion uses trimesh, the `[arms]` extra, and is cached by the source file's
path, size and time, so it runs once per mesh and machine. The controller's model has no
SceneGraph and never needs any of this.
"""

import hashlib
import os
import re
import tempfile
from pathlib import Path

from drake_prioctl.errors import ConfigError
from drake_prioctl.robots.description import ARMS_EXTRA

#: The mesh kinds converted to OBJ, per role.
CONVERTED = {"collision": (".stl", ".dae"), "visual": (".stl",)}
_BLOCK = re.compile(r"<(visual|collision)\b[^>]*?(?:/>|>.*?</\1\s*>)", re.S)
_URDF_MESH = re.compile(r'(<mesh\b[^>]*?\bfilename\s*=\s*)(["\'])(.*?)\2', re.S)
_SDF_URI = re.compile(r"(<uri>)\s*(.*?)\s*(</uri>)", re.S)
_PACKAGE = re.compile(r"^(?:package|model)://([^/]+)/(.*)$")


def cache_dir(environ=os.environ) -> Path:
    """The folder of the converted meshes: $DRAKE_PRIOCTL_CACHE/meshes, else the per-user cache
    folder (``$XDG_CACHE_HOME`` or ``~/.cache``)/drake-prioctl/meshes, else a per-user folder in
    the temporary directory when that one cannot be written."""
    root = environ.get("DRAKE_PRIOCTL_CACHE")
    if not root:
        base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        root = str(Path(base) / "drake-prioctl")
    folder = Path(root) / "meshes"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if os.access(folder, os.W_OK):
            return folder
    except OSError:
        pass
    folder = Path(tempfile.gettempdir()) / f"drake-prioctl-{os.getuid()}" / "meshes"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def to_obj(source: Path, folder: Path | None = None) -> Path:
    """`source` (.stl or .dae) as an OBJ file in the cache, converted on first use."""
    stat = source.stat()
    key = hashlib.sha1(f"{source.resolve()}|{stat.st_size}|{stat.st_mtime_ns}".encode())
    target = (folder or cache_dir()) / key.hexdigest()[:16] / f"{source.stem}.obj"
    if target.is_file():
        return target
    try:
        import trimesh
    except ImportError:
        raise ConfigError(
            "collision",
            "mesh",
            f"trimesh to convert {source.name} to .obj ({ARMS_EXTRA}), or collision: none",
        ) from None
    try:
        mesh = trimesh.load(str(source), force="mesh")
    except Exception as e:  # trimesh reads .dae only with pycollada installed
        raise ConfigError(
            "collision",
            str(source),
            f"a mesh trimesh can read ({type(e).__name__}: {e}; .dae needs pycollada), "
            "or collision: none",
        ) from None
    if len(mesh.faces) == 0:
        raise ConfigError("collision", str(source), "a mesh with faces, or collision: none")
    target.parent.mkdir(parents=True, exist_ok=True)
    # Written beside and renamed: two processes (a sweep's workers) may convert at once.
    partial = target.with_suffix(f".{os.getpid()}.part")
    mesh.export(str(partial), file_type="obj")
    os.replace(partial, target)
    return target


def resolve_uri(uri: str, model_dir: Path, packages: dict[str, Path], model: str) -> Path:
    """The file a mesh URI of the model names: package:// (and SDF model://) through
    `packages`, file://, absolute, or relative to the model's folder."""
    match = _PACKAGE.match(uri)
    if match:
        package, rest = match.groups()
        if package not in packages:
            raise ConfigError(
                f"packages.{package}",
                sorted(packages),
                f"a folder for the package {package!r} that {model} uses ({uri})",
            )
        path = packages[package] / rest
    elif uri.startswith("file://"):
        path = Path(uri.removeprefix("file://"))
    elif "://" in uri:
        raise ConfigError("model", uri, "mesh URIs that are package://, file:// or paths")
    else:
        path = Path(uri) if Path(uri).is_absolute() else model_dir / uri
    if not path.is_file():
        raise ConfigError("model", uri, f"a mesh file that exists (looked for {path})")
    return path


def mesh_uris(text: str, fmt: str) -> list[tuple[str, str]]:
    """(role, URI) of every mesh of the model text: role is "visual" or "collision"."""
    pattern = _URDF_MESH if fmt == "urdf" else _SDF_URI
    found = []
    for block in _BLOCK.finditer(text):
        for match in pattern.finditer(block.group(0)):
            found.append((block.group(1), match.group(3) if fmt == "urdf" else match.group(2)))
    return found


def prepare(
    text: str,
    fmt: str,
    *,
    model_dir: Path,
    packages: dict[str, Path],
    model: str,
    collision: str,
    convert: bool,
) -> str:
    """The model text with each mesh URI resolved to a file:// URI (every package checked),
    the meshes of CONVERTED converted to OBJ when `convert`, and the robot's collision
    elements taken out when `collision` is "none"."""
    pattern = _URDF_MESH if fmt == "urdf" else _SDF_URI

    def block(match: re.Match) -> str:
        role, body = match.group(1), match.group(0)
        if role == "collision" and collision == "none":
            return ""

        def uri(m: re.Match) -> str:
            raw = m.group(3) if fmt == "urdf" else m.group(2)
            path = resolve_uri(raw, model_dir, packages, model)
            if convert and path.suffix.lower() in CONVERTED[role]:
                path = to_obj(path)
            new = f"file://{path}"
            return (
                f"{m.group(1)}{m.group(2)}{new}{m.group(2)}"
                if fmt == "urdf"
                else (f"{m.group(1)}{new}{m.group(3)}")
            )

        return pattern.sub(uri, body)

    return _BLOCK.sub(block, text)


def strip_mimic(text: str, fmt: str, joints) -> str:
    """The model text without the mimic tags of `joints` (locked joints are welded, and a
    coupler constraint on a weld would not parse)."""
    for name in joints:
        joint = re.compile(
            rf'<joint\b[^>]*\bname\s*=\s*["\']{re.escape(name)}["\'].*?</joint\s*>', re.S
        )
        text = joint.sub(
            lambda m: re.sub(
                r"<(?:drake:)?mimic\b[^>]*?(?:/>|>.*?</(?:drake:)?mimic\s*>)",
                "",
                m.group(0),
                flags=re.S,
            ),
            text,
        )
    return text


def has_mimic(text: str, name: str) -> str | None:
    """The joint that joint `name` mimics in the model text, or None."""
    joint = re.search(
        rf'<joint\b[^>]*\bname\s*=\s*["\']{re.escape(name)}["\'].*?</joint\s*>', text, re.S
    )
    if joint is None:
        return None
    mimic = re.search(r'<(?:drake:)?mimic\b[^>]*?\bjoint\s*=\s*["\']([^"\']+)["\']', joint.group(0))
    return mimic.group(1) if mimic else None


__all__ = ["cache_dir", "has_mimic", "mesh_uris", "prepare", "resolve_uri", "strip_mimic", "to_obj"]
