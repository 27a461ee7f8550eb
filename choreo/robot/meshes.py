"""Finding the mesh files a robot description names, and making copies MuJoCo can read.

URDF mesh names are ``package://PKG/path``, ``file:///abs/path``, absolute paths or paths relative
to the URDF. :class:`PackageResolver` resolves them the way ROS tools do, in this order:

1. ``--package-dir PKG=DIR`` given by the user;
2. the folders of ``$ROS_PACKAGE_PATH`` (a folder named PKG, or one whose ``package.xml`` says
   ``<name>PKG</name>``) and ``$AMENT_PREFIX_PATH/*/share/PKG``;
3. ``package.xml`` files in the folders above the URDF and their sub-folders;
4. a folder named PKG above the URDF (or beside one of those folders).

A file that is still not found is looked for by name, ignoring case, under the package (or the URDF's
folder); a hit is reported as a warning. MuJoCo reads STL, OBJ and MSH meshes; other formats
(e.g. COLLADA ``.dae``) are converted to OBJ with trimesh.
"""

from __future__ import annotations

import os
import shutil
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MUJOCO_MESH_SUFFIXES = frozenset({".stl", ".obj", ".msh"})
_MAX_SCAN_DEPTH = 4  # how deep package.xml files are searched below a folder
_MAX_ANCESTORS = 6  # how many folders above the URDF are searched


@dataclass(frozen=True)
class MeshLookup:
    """Where a mesh name led: ``path`` (None if not found) and a note for the import log, if any."""

    uri: str
    path: Path | None
    note: str = ""


def parse_package_dirs(items: Iterable[str]) -> dict[str, Path]:
    """``["PKG=DIR", ...]`` -> ``{PKG: DIR}``; raises ValueError on a malformed item."""
    out: dict[str, Path] = {}
    for item in items:
        name, sep, folder = item.partition("=")
        if not sep or not name.strip() or not folder.strip():
            raise ValueError(f"--package-dir {item!r} must look like PKG=DIR")
        out[name.strip()] = Path(folder.strip()).expanduser()
    return out


def package_name(package_xml: Path) -> str | None:
    """The ``<name>`` of a ROS ``package.xml`` (None if unreadable)."""
    try:
        root = ET.parse(package_xml).getroot()
    except (ET.ParseError, OSError):
        return None
    node = root.find("name")
    return node.text.strip() if node is not None and node.text else None


def _package_xmls(folder: Path, depth: int) -> Iterator[Path]:
    """``package.xml`` files at most ``depth`` levels below ``folder`` (hidden folders skipped)."""
    if not folder.is_dir():
        return
    stack = [(folder, 0)]
    while stack:
        here, level = stack.pop()
        candidate = here / "package.xml"
        if candidate.is_file():
            yield candidate
        if level >= depth:
            continue
        try:
            subdirs = sorted(p for p in here.iterdir() if p.is_dir() and not p.name.startswith("."))
        except OSError:
            continue
        stack.extend((p, level + 1) for p in reversed(subdirs))


class PackageResolver:
    """Resolves mesh names of one robot description (see the module docstring for the order)."""

    def __init__(self, description: Path, package_dirs: dict[str, Path] | None = None,
                 environ: dict[str, str] | None = None) -> None:
        self.description = Path(description).resolve()
        self.base = self.description.parent
        self.package_dirs = {k: Path(v).resolve() for k, v in (package_dirs or {}).items()}
        self.environ = dict(os.environ if environ is None else environ)
        self._packages: dict[str, tuple[Path | None, str]] = {}

    # --- packages ----------------------------------------------------------------------------
    def _ancestors(self) -> list[Path]:
        return [self.base, *self.base.parents][:_MAX_ANCESTORS]

    def find_package(self, name: str) -> tuple[Path | None, str]:
        """The root folder of ROS package ``name`` and how it was found (``""`` if not found)."""
        if name not in self._packages:
            self._packages[name] = self._find_package(name)
        return self._packages[name]

    def _find_package(self, name: str) -> tuple[Path | None, str]:
        if name in self.package_dirs:
            return self.package_dirs[name], "--package-dir"
        for entry in filter(None, self.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep)):
            folder = Path(entry).expanduser()
            if folder.name == name and folder.is_dir():
                return folder.resolve(), "ROS_PACKAGE_PATH"
            if (folder / name).is_dir():
                return (folder / name).resolve(), "ROS_PACKAGE_PATH"
            for xml in _package_xmls(folder, _MAX_SCAN_DEPTH):
                if package_name(xml) == name:
                    return xml.parent.resolve(), "ROS_PACKAGE_PATH"
        for entry in filter(None, self.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
            share = Path(entry).expanduser() / "share" / name
            if share.is_dir():
                return share.resolve(), "AMENT_PREFIX_PATH"
        for folder in self._ancestors():
            depth = 0 if folder == self._ancestors()[-1] else 2
            for xml in _package_xmls(folder, depth):
                if package_name(xml) == name:
                    return xml.parent.resolve(), "package.xml"
        for folder in self._ancestors():
            if folder.name == name:
                return folder, "folder name"
            if (folder / name).is_dir():
                return (folder / name), "folder name"
        return None, ""

    # --- files -------------------------------------------------------------------------------
    def resolve(self, uri: str) -> MeshLookup:
        """Resolve one mesh name (URDF ``filename`` attribute)."""
        uri = uri.strip()
        search_root = self.base
        if uri.startswith("package://"):
            rest = uri[len("package://"):]
            name, _, relative = rest.partition("/")
            root, how = self.find_package(name)
            if root is None:
                return MeshLookup(uri, None, f"package {name!r} not found (give --package-dir {name}=DIR)")
            candidate = root / relative
            search_root = root
        elif uri.startswith("file://"):
            candidate = Path(uri[len("file://"):])
        else:
            candidate = Path(uri) if Path(uri).is_absolute() else self.base / uri
        if candidate.is_file():
            return MeshLookup(uri, candidate.resolve())
        found = find_ignoring_case(candidate, search_root)
        if found is not None:
            return MeshLookup(uri, found.resolve(), f"found {uri} as {found.name} (file name matched ignoring case)")
        return MeshLookup(uri, None, "file not found")


def find_ignoring_case(path: Path, search_root: Path) -> Path | None:
    """A file named like ``path`` ignoring case: first along its own folders, then anywhere under ``search_root``."""
    path = Path(path)
    parts = path.parts
    here = Path(parts[0]) if path.is_absolute() else Path(".")
    ok = True
    for part in parts[1:] if path.is_absolute() else parts:
        exact = here / part
        if exact.exists():
            here = exact
            continue
        try:
            match = next((p for p in here.iterdir() if p.name.lower() == part.lower()), None)
        except OSError:
            match = None
        if match is None:
            ok = False
            break
        here = match
    if ok and here.is_file():
        return here
    target = path.name.lower()
    if search_root.is_dir():
        count = 0
        for dirpath, dirnames, filenames in os.walk(search_root):
            dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
            for f in filenames:
                if f.lower() == target:
                    return Path(dirpath) / f
            count += 1
            if count > 2000:  # do not crawl a whole disk
                break
    return None


# --- mesh files ------------------------------------------------------------------------------
def _binary_stl_vertices(path: Path) -> np.ndarray | None:
    """Vertices (3N, 3) of a binary STL, or None if the file is not binary STL."""
    size = path.stat().st_size
    with path.open("rb") as f:
        header = f.read(84)
        if len(header) < 84:
            return None
        count = int.from_bytes(header[80:84], "little")
        if 84 + 50 * count != size:
            return None
        record = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
        data = np.fromfile(f, dtype=record, count=count)
    return data["v"].reshape(-1, 3).astype(np.float64)


def mesh_vertices(path: Path) -> np.ndarray:
    """The vertices (N, 3) of a mesh file, in the file's units (binary STL read directly, else trimesh)."""
    path = Path(path)
    if path.suffix.lower() == ".stl":
        verts = _binary_stl_vertices(path)
        if verts is not None:
            return verts
    import trimesh

    mesh = trimesh.load(str(path), force="mesh", process=False)
    return np.asarray(mesh.vertices, dtype=np.float64)


def mesh_bounds(path: Path, scale: np.ndarray | None = None) -> np.ndarray:
    """Axis-aligned bounds ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` (m) of a mesh file after ``scale``."""
    verts = mesh_vertices(path)
    if verts.size == 0:
        raise ValueError(f"mesh {path} has no vertices")
    if scale is not None:
        verts = verts * np.asarray(scale, dtype=np.float64)
    return np.stack([verts.min(axis=0), verts.max(axis=0)])


class MeshStore:
    """Copies (or converts) mesh files into one folder under unique names, once per source file.

    With ``convert=False`` any file is copied as it is (textures).
    """

    def __init__(self, folder: Path, convert: bool = True) -> None:
        self.folder = Path(folder)
        self.convert = convert
        self._names: dict[Path, str] = {}
        self._used: set[str] = set()

    def add(self, source: Path) -> str:
        """Store ``source``; returns its file name inside :attr:`folder`. Raises ValueError if unreadable."""
        source = Path(source).resolve()
        if source in self._names:
            return self._names[source]
        suffix = source.suffix.lower()
        keep = suffix in MUJOCO_MESH_SUFFIXES or not self.convert
        target_suffix = suffix if keep else ".obj"
        stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in source.stem) or "mesh"
        name = f"{stem}{target_suffix}"
        k = 1
        while name.lower() in self._used:
            k += 1
            name = f"{stem}_{k}{target_suffix}"
        self.folder.mkdir(parents=True, exist_ok=True)
        target = self.folder / name
        if keep:
            shutil.copyfile(source, target)
        else:
            import trimesh

            try:
                mesh = trimesh.load(str(source), force="mesh")
                if len(mesh.vertices) == 0:
                    raise ValueError("no vertices")
                mesh.export(str(target))
            except Exception as exc:
                raise ValueError(f"cannot convert {source.name} to OBJ: {exc}") from None
        self._used.add(name.lower())
        self._names[source] = name
        return name
