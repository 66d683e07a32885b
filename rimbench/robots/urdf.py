"""Load and check a URDF robot description.

yourdfpy parses the model; before that we walk the XML ourselves so that a malformed file,
a xacro file not yet expanded, a bad number, an unknown joint type, a kinematic loop or a
missing mesh is reported on one line naming the file, the line and the element, instead of
a traceback from deep inside a parser (which knows no line numbers).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import yourdfpy
from lxml import etree

from rimbench.errors import RimbenchError

# Joint types the MuJoCo builder turns into MuJoCo joints (or welds, for fixed).
SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")
# Valid URDF joint types that the builder cannot express as one MuJoCo joint.
UNSUPPORTED_JOINT_TYPES = ("floating", "planar")
MESH_EXTENSIONS = (".stl", ".obj", ".dae", ".ply", ".glb", ".gltf")
# Numeric attributes of the URDF elements yourdfpy reads, with the least count of numbers
# each holds. Extra numbers pass: yourdfpy and pybullet ignore them, and published files
# have them (rpy="r p y 0"). Numbers split at whitespace and commas (yourdfpy allows commas
# in sizes and scales).
NUMERIC_ATTRIBUTES = {
    "origin": {"xyz": 3, "rpy": 3},
    "axis": {"xyz": 3},
    "limit": {"lower": 1, "upper": 1, "effort": 1, "velocity": 1},
    "dynamics": {"damping": 1, "friction": 1},
    "safety_controller": {"soft_lower_limit": 1, "soft_upper_limit": 1, "k_position": 1,
                          "k_velocity": 1},
    "calibration": {"rising": 1, "falling": 1},
    "mimic": {"multiplier": 1, "offset": 1},
    "mass": {"value": 1},
    "inertia": {name: 1 for name in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")},
    "box": {"size": 3},
    "cylinder": {"radius": 1, "length": 1},
    "sphere": {"radius": 1},
    "mesh": {"scale": 1},
    "color": {"rgba": 4},
}
# A mesh scale is one factor or one per axis: yourdfpy keeps every number it is given.
MESH_SCALE_COUNTS = (1, 3)
# Attributes without which yourdfpy fails (with a bare KeyError).
REQUIRED_ATTRIBUTES = {"box": ("size",), "cylinder": ("radius", "length"), "sphere": ("radius",)}
GEOMETRY_TAGS = ("box", "cylinder", "sphere", "mesh")
XACRO_MARKS = ("$(", "${")


@dataclass
class RobotDescription:
    """A parsed, validated URDF: the yourdfpy model plus the kinematic tree and mesh paths."""

    path: Path
    urdf: yourdfpy.URDF
    root_link: str
    # child link -> its parent joint; parent link -> its child joints, in file order.
    parent_joint: dict[str, yourdfpy.Joint] = field(default_factory=dict)
    child_joints: dict[str, list[yourdfpy.Joint]] = field(default_factory=dict)
    # mesh filename as written in the URDF -> resolved file on disk
    mesh_files: dict[str, Path] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.urdf.robot.name

    @property
    def links(self) -> dict[str, yourdfpy.Link]:
        return self.urdf.link_map

    @property
    def joints(self) -> dict[str, yourdfpy.Joint]:
        return self.urdf.joint_map

    def material_rgba(self, material: yourdfpy.Material | None) -> np.ndarray | None:
        """The colour of a visual's material, following references to robot-level materials."""
        if material is None:
            return None
        if material.color is not None:
            return np.asarray(material.color.rgba, dtype=float)
        named = self.urdf._material_map.get(material.name) if material.name else None
        if named is not None and named.color is not None:
            return np.asarray(named.color.rgba, dtype=float)
        return None


def resolve_mesh_path(filename: str, urdf_dir: Path, package_dirs: dict[str, Path]) -> Path:
    """Where a URDF mesh reference points: package://pkg/rel, file://abs, or a relative path.

    A ROS package is found in `package_dirs` or, as a ROS workspace lays it out, as a folder
    named after the package in the URDF's folder or one of its ancestors.
    """
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        package, _, rel = rest.partition("/")
        roots = [package_dirs[package]] if package in package_dirs else []
        for ancestor in [urdf_dir, *urdf_dir.parents]:
            if ancestor.name == package:
                roots.append(ancestor)
            roots.append(ancestor / package)
        for root in roots:
            candidate = root / rel
            if candidate.is_file():
                return candidate
        return (roots[0] / rel) if roots else Path(rel)
    if filename.startswith("file://"):
        return Path(unquote(urlparse(filename).path))
    path = Path(filename)
    return path if path.is_absolute() else urdf_dir / path


def _xacro_hint(path: Path) -> str:
    stem = path.name.removesuffix(".xacro").removesuffix(".urdf")
    return f"run xacro first (xacro {stem}.urdf.xacro > {stem}.urdf)"


def _count_numbers(value: str) -> int | None:
    """How many numbers a numeric attribute holds, or None if one of them is not a number."""
    words = value.replace(",", " ").split()
    try:
        for word in words:
            float(word)
    except ValueError:
        return None
    return len(words)


def _check_xacro(robot, path: Path) -> None:
    """A xacro file, or one half expanded, fails later in confusing ways: say so first."""
    for element in robot.iter(etree.Element):  # elements only: comments may mention $(arg)
        where = f"{path}:{element.sourceline}"
        qname = etree.QName(element)
        if "xacro" in (qname.namespace or ""):
            raise RimbenchError(f"{where}: <xacro:{qname.localname}> is xacro, not URDF: "
                                f"{_xacro_hint(path)}")
        for attribute, value in element.attrib.items():
            if any(mark in value for mark in XACRO_MARKS):
                raise RimbenchError(f"{where}: <{qname.localname} {attribute}='{value}'>: "
                                    f"unexpanded xacro expression: {_xacro_hint(path)}")


def _check_values(robot, path: Path) -> None:
    """Geometry and numbers that yourdfpy would reject without naming a line."""
    for geometry in robot.iterfind("link/*/geometry"):
        shapes = [child.tag for child in geometry.iterchildren(etree.Element)]
        if not shapes or shapes[0] not in GEOMETRY_TAGS:
            found = f"<{shapes[0]}>" if shapes else "nothing"
            raise RimbenchError(f"{path}:{geometry.sourceline}: <geometry> holds {found}; "
                                f"expected one of {', '.join(GEOMETRY_TAGS)}")
    for top in robot.iterchildren("link", "joint", "material"):
        for element in top.iter(*NUMERIC_ATTRIBUTES):
            where = f"{path}:{element.sourceline}: <{element.tag}>"
            for attribute in REQUIRED_ATTRIBUTES.get(element.tag, ()):
                if element.get(attribute) is None:
                    raise RimbenchError(f"{where} has no {attribute}=...")
            for attribute, least in NUMERIC_ATTRIBUTES[element.tag].items():
                value = element.get(attribute)
                if value is None:
                    continue
                count = _count_numbers(value)
                if count is None or count < least:
                    raise RimbenchError(f"{where} {attribute}='{value}': expected {least} "
                                        f"number{'' if least == 1 else 's'}")
                if element.tag == "mesh" and count not in MESH_SCALE_COUNTS:
                    raise RimbenchError(f"{where} scale='{value}': expected 1 or 3 numbers")


def load_urdf(path: str | os.PathLike, package_dirs: dict[str, str | os.PathLike] | None = None
              ) -> RobotDescription:
    """Parse and validate a URDF file; every problem is a RimbenchError naming file and element."""
    path = Path(path)
    if not path.is_file():
        raise RimbenchError(f"{path}: URDF file not found")
    packages = {k: Path(v) for k, v in (package_dirs or {}).items()}
    robot = _parse_robot(path)
    _check_xacro(robot, path)
    links = _links(robot, path)
    root = _root_link(links, _joint_tree(robot, links, path), path)
    mesh_files = _mesh_files(links, path, packages)
    _check_values(robot, path)
    try:
        model = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False,
                                   filename_handler=lambda fname: str(mesh_files.get(fname, fname)))
    except Exception as exc:  # yourdfpy raises many types on bad attribute values
        raise RimbenchError(f"{path}: could not parse URDF: {type(exc).__name__}: {exc}") from None

    parent_joint, child_joints = {}, {}
    for joint in model.robot.joints:
        parent_joint[joint.child] = joint
        child_joints.setdefault(joint.parent, []).append(joint)
    return RobotDescription(path=path, urdf=model, root_link=root, parent_joint=parent_joint,
                            child_joints=child_joints, mesh_files=mesh_files)


def _where(path: Path, element) -> str:
    return f"{path}:{element.sourceline}"


def _parse_robot(path: Path):
    """The <robot> element of a well-formed URDF file."""
    try:
        tree = etree.parse(str(path))
    except etree.XMLSyntaxError as exc:
        # An undeclared xacro: prefix is an XML namespace error.
        hint = f"; {_xacro_hint(path)}" if "xacro" in exc.msg else ""
        raise RimbenchError(f"{path}:{exc.lineno}: malformed URDF: {exc.msg}{hint}") from None
    robot = tree.getroot()
    if robot.tag != "robot":
        raise RimbenchError(f"{path}:{robot.sourceline}: malformed URDF: root element is "
                            f"<{robot.tag}>, expected <robot>")
    return robot


def _links(robot, path: Path) -> dict:
    """Link name -> its <link> element, each named once."""
    links = {}
    for link in robot.findall("link"):
        name = link.get("name")
        if not name:
            raise RimbenchError(f"{_where(path, link)}: <link> without a name")
        if name in links:
            raise RimbenchError(f"{_where(path, link)}: link '{name}' defined twice")
        links[name] = link
    return links


def _joint_tree(robot, links: dict, path: Path) -> dict[str, list[str]]:
    """Parent link -> child links, from joints of a supported type between defined links,
    each child with one parent joint."""
    parents: dict[str, str] = {}          # child link -> parent joint name
    edges: dict[str, list[str]] = {}      # parent link -> child links
    for joint in robot.findall("joint"):
        where = _where(path, joint)
        name = joint.get("name")
        jtype = joint.get("type")
        if not name:
            raise RimbenchError(f"{where}: <joint> without a name")
        if jtype in UNSUPPORTED_JOINT_TYPES:
            raise RimbenchError(f"{where}: joint '{name}': joint type '{jtype}' is not "
                                f"supported (supported: {', '.join(SUPPORTED_JOINT_TYPES)})")
        if jtype not in SUPPORTED_JOINT_TYPES:
            raise RimbenchError(f"{where}: joint '{name}': unknown joint type '{jtype}' "
                                f"(supported: {', '.join(SUPPORTED_JOINT_TYPES)})")
        ends = {}
        for end in ("parent", "child"):
            element = joint.find(end)
            link_name = element.get("link") if element is not None else None
            if not link_name:
                raise RimbenchError(f"{where}: joint '{name}' has no <{end} link=...>")
            if link_name not in links:
                raise RimbenchError(f"{where}: joint '{name}': {end} link '{link_name}' "
                                    f"is not defined")
            ends[end] = link_name
        child = ends["child"]
        if child in parents:
            raise RimbenchError(f"{where}: joint '{name}': kinematic loop: link '{child}' "
                                f"already has parent joint '{parents[child]}'")
        if jtype in ("revolute", "prismatic"):
            limit = joint.find("limit")
            if limit is None or limit.get("lower") is None or limit.get("upper") is None:
                raise RimbenchError(f"{where}: {jtype} joint '{name}' needs "
                                    f"<limit lower=... upper=...>")
        parents[child] = name
        edges.setdefault(ends["parent"], []).append(child)
    return edges


def _root_link(links: dict, edges: dict[str, list[str]], path: Path) -> str:
    """The one link without a parent joint, from which every link is reached."""
    children = {child for linked in edges.values() for child in linked}
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        if not roots:
            raise RimbenchError(f"{path}: kinematic loop: every link has a parent joint")
        raise RimbenchError(f"{path}: the URDF has {len(roots)} root links ({', '.join(roots)}); "
                            f"expected one tree")
    reached, stack = set(), [roots[0]]
    while stack:
        link = stack.pop()
        reached.add(link)
        stack.extend(edges.get(link, []))
    if len(reached) != len(links):
        cut_off = sorted(set(links) - reached)
        raise RimbenchError(f"{path}: kinematic loop: links {', '.join(cut_off)} are not reachable "
                            f"from the root link '{roots[0]}'")
    return roots[0]


def _mesh_files(links: dict, path: Path, packages: dict[str, Path]) -> dict[str, Path]:
    """Mesh filename as written -> the file on disk, for every visual and collision mesh."""
    mesh_files: dict[str, Path] = {}
    for link_name, link in links.items():
        for kind in ("visual", "collision"):
            for mesh in link.findall(f"{kind}/geometry/mesh"):
                where = f"{_where(path, mesh)}: link '{link_name}' <{kind}> mesh"
                filename = mesh.get("filename")
                if not filename:
                    raise RimbenchError(f"{where} has no filename")
                resolved = resolve_mesh_path(filename, path.parent, packages)
                if resolved.suffix.lower() not in MESH_EXTENSIONS:
                    raise RimbenchError(f"{where} '{filename}': unsupported mesh format "
                                        f"(supported: {', '.join(MESH_EXTENSIONS)})")
                if not resolved.is_file():
                    raise RimbenchError(f"{where} '{filename}' not found (looked for {resolved})")
                mesh_files[filename] = resolved
    return mesh_files
