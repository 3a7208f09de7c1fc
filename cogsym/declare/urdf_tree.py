"""A URDF file read once: its elements parsed and checked into one tree (:class:`UrdfTree`).

:func:`check_urdf` reads a URDF and refuses, before anything is derived, what cogsym cannot
take, naming the joint, link or file and the field: a floating or planar joint (a moving
base), a joint whose parent or child link is not declared, a link that is the child of
two joints (a closed chain), no root link or several, a frame that is not a link, a
prismatic joint between base and end effector, an actuated joint without ``<limit>`` or
with a missing, zero or non-finite ``velocity``/``effort`` (a revolute joint also needs
``lower < upper``), a moving link with ``<visual>`` or ``<collision>`` but no
``<inertial>`` (its mass would silently be zero) or with a negative mass, and a
mesh file that is not there. Its default end effector is the arm's tool frame: the leaf reached
through the most revolute and continuous joints that no joint of :func:`gripper_joints` leads to.

The element readers (:func:`xyz`, :func:`origin_transform`, :func:`resolve_mesh`, :func:`read_mesh`)
are the ones every reader of a URDF in cogsym uses (the dynamics, the derivation, the view).
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cogsym.errors import MissingExtraError, ModelError

#: the joint types cogsym controls (adam's fixed-base revolute chain)
ACTUATED = ("revolute", "continuous")
#: words that mark a gripper's joint in its name (any case); all but the first also in its child
#: link's name (a link named "gripper" is the palm the arm carries, a "jaw" moves on it)
GRIPPER_WORDS = ("gripper", "finger", "jaw", "claw", "thumb", "knuckle")


def xyz(element, key: str, default, size: int = 3) -> np.ndarray:
    """The ``size`` numbers of attribute ``key`` of a URDF element (``default`` where the element or
    the attribute is absent); ModelError naming the element and attribute if they are not finite numbers."""
    text = element.get(key) if element is not None else None
    if text is None:
        return np.array(default, float)
    try:
        v = np.array([float(s) for s in text.split()])
    except ValueError:
        v = np.array([])
    if v.size != size or not np.all(np.isfinite(v)):
        raise ModelError(f"URDF: <{element.tag} {key}={text!r}> is not {size} finite numbers")
    return v


def rpy_matrix(rpy) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    (cr, cp, cy), (sr, sp, sy) = np.cos(rpy), np.sin(rpy)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def origin_transform(element) -> np.ndarray:
    """The homogeneous transform (4, 4) of an ``<origin xyz rpy>`` (the identity where it is absent)."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(xyz(element, "rpy", [0.0, 0.0, 0.0]))
    T[:3, 3] = xyz(element, "xyz", [0.0, 0.0, 0.0])
    return T


def resolve_mesh(urdf: Path, filename: str) -> Path:
    """The file a ``<mesh filename>`` names (it may not exist): ``package://PKG/rest`` is looked for
    under a folder named PKG, or holding one, among the URDF's parent folders and in
    $ROS_PACKAGE_PATH; ``file://`` and plain paths are taken as they are (relative to the URDF's folder)."""
    if filename.startswith("package://"):
        pkg, _, rest = filename[len("package://"):].partition("/")
        parents = Path(urdf).resolve().parents
        roots = [p for p in parents if p.name == pkg] + [p / pkg for p in parents]
        roots += [Path(d) / pkg for d in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if d]
        for root in roots:
            if (root / rest).is_file():
                return root / rest
        return roots[0] / rest
    path = Path(filename[len("file://"):] if filename.startswith("file://") else filename)
    return path if path.is_absolute() else Path(urdf).parent / path


def read_mesh(path: Path, scale=(1.0, 1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (k, 3) in metres, triangles (f, 3) of vertex indices) of a mesh file (STL, COLLADA,
    OBJ, ...: what trimesh reads), scaled per axis; ModelError naming the file if it cannot be read."""
    try:
        import trimesh
    except ImportError:
        raise MissingExtraError(f"reading the mesh {path} needs trimesh: pip install 'cogsym[robots]'") from None
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # trimesh raises many types for a file it cannot read
        raise ModelError(f"mesh {path} cannot be read ({type(exc).__name__}: {exc})") from None
    vertices = np.asarray(getattr(mesh, "vertices", ()), float).reshape(-1, 3)
    if vertices.size == 0:
        raise ModelError(f"mesh {path} has no vertices")
    return vertices * np.asarray(scale, float), np.asarray(mesh.faces, np.int64).reshape(-1, 3)


def read_urdf(path: Path) -> ET.Element:
    """The ``<robot>`` element of the URDF file at ``path``; ModelError saying why it cannot be read."""
    try:
        root = ET.fromstring(Path(path).read_text())
    except FileNotFoundError:
        raise ModelError(f"URDF {path} does not exist") from None
    except OSError as exc:
        raise ModelError(f"URDF {path} cannot be read: {exc.strerror or exc}") from None
    except (ET.ParseError, UnicodeDecodeError) as exc:
        raise ModelError(f"URDF {path} is not valid XML: {exc}") from None
    if root.tag != "robot":
        raise ModelError(f"URDF {path}: the root element is <{root.tag}>, not <robot>")
    if root.find("link") is None:
        srdf = any(root.find(tag) is not None for tag in ("group", "disable_collisions", "virtual_joint",
                                                          "group_state", "end_effector"))
        raise ModelError(f"URDF {path}: no <link>" + (": an SRDF (semantic groups of a URDF's joints), not the URDF; "
                                                      "pass the robot's .urdf" if srdf else "; a URDF declares its links"))
    return root


def urdf_error(path: Path, what: str) -> ModelError:
    return ModelError(f"URDF {path}: {what}")


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    element: Any = field(repr=False, compare=False)


@dataclass(frozen=True)
class UrdfTree:
    """A checked URDF: its links (name -> element), joints (name -> :class:`UrdfJoint`, file
    order), the joint above each child link and the root link."""

    path: Path
    links: dict
    joints: dict
    parent_joint: dict
    root: str

    def path_joints(self, base: str, tip: str) -> list[UrdfJoint]:
        """The joints from link ``base`` down to link ``tip`` (ModelError if tip is not below base)."""
        out, at, seen = [], tip, set()
        while at != base:
            if at in seen:
                raise urdf_error(self.path, f"the joints above link {tip!r} form a loop (through {at!r})")
            seen.add(at)
            if at not in self.parent_joint:
                raise urdf_error(self.path, f"link {tip!r} is not below the base link {base!r}: no chain joins them "
                                        f"(choose --base among the links above {tip!r})")
            joint = self.parent_joint[at]
            out.append(joint)
            at = joint.parent
        return out[::-1]

    def below(self, link: str, stop=()) -> list[str]:
        """Every link in the subtree of ``link``, itself included, not passing a joint named in ``stop``."""
        children: dict[str, list[str]] = {}
        for j in self.joints.values():
            if j.name not in stop:
                children.setdefault(j.parent, []).append(j.child)
        out, todo = [], [link]
        while todo:
            at = todo.pop()
            out.append(at)
            todo.extend(children.get(at, []))
        return out

    def joints_below(self, link: str) -> list[UrdfJoint]:
        """The joints in the subtree of ``link``."""
        links = set(self.below(link))
        return [j for j in self.joints.values() if j.parent in links]


def read_tree(path) -> UrdfTree:
    """The tree of the URDF at ``path``, read once: every link and joint named once, every joint's
    parent and child declared links, each link the child of one joint at most, one root link (a
    ModelError naming what is not so)."""
    path = Path(path)
    root = read_urdf(path)
    links = {}
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise urdf_error(path, "a <link> has no name attribute")
        if name in links:
            raise urdf_error(path, f"link {name!r} is declared twice")
        links[name] = link
    joints, parent_joint = {}, {}
    for el in root.findall("joint"):
        name, kind = el.get("name"), el.get("type")
        if not name:
            raise urdf_error(path, "a <joint> has no name attribute")
        if kind not in ("revolute", "continuous", "prismatic", "fixed", "floating", "planar"):
            raise urdf_error(path, f"joint {name!r} has type={kind!r}; URDF joints are revolute, continuous, prismatic, "
                               "fixed, floating or planar")
        ends = {}
        for end in ("parent", "child"):
            e = el.find(end)
            ends[end] = e.get("link") if e is not None else None
            if ends[end] is None:
                raise urdf_error(path, f"joint {name!r} has no <{end} link=...>")
            if ends[end] not in links:
                raise urdf_error(path, f"joint {name!r}: <{end} link={ends[end]!r}> is not a declared link")
        joint = UrdfJoint(name, kind, ends["parent"], ends["child"], el)
        if joint.child in parent_joint:
            raise urdf_error(path, f"link {joint.child!r} is the child of joints {parent_joint[joint.child].name!r} and "
                               f"{name!r}: a closed chain, which cogsym does not take (a URDF is a tree)")
        joints[name], parent_joint[joint.child] = joint, joint
    roots = [n for n in links if n not in parent_joint]
    if len(roots) != 1:
        raise urdf_error(path, f"{len(roots)} root links ({', '.join(roots) or 'none: the joints form a loop'}); a "
                           "fixed-base arm has one")
    return UrdfTree(path, links, joints, parent_joint, roots[0])


def check_urdf(path, base: str | None = None, end_effector: str | None = None, joints_given=None, *,
               meshes: bool = True) -> tuple[UrdfTree, str, str, list[str]]:
    """The checked tree of the URDF at ``path`` (:func:`read_tree`), the base and end-effector links
    and the controlled joints: ``joints_given``, each checked (it exists, is revolute or continuous,
    lies between base and end effector), or the actuated joints between them (a prismatic one is then
    refused). With ``meshes``, the collision meshes of the moving links (what control spheres are
    derived from) must be there. See the module docstring for the rest that is refused."""
    tree = read_tree(path)
    path, links, joints = tree.path, tree.links, tree.joints
    for name in (base, end_effector):
        if name is not None and name not in links:
            raise urdf_error(path, f"no link {name!r} (a frame must be a link); its links are {', '.join(links)}")
    base = base or tree.root
    if end_effector is None:
        end_effector = _tool_frame(tree, base)
    chain = tree.path_joints(tree.root, end_effector)
    for joint in chain:  # a floating or planar joint above the end effector moves the arm's base
        if joint.type in ("floating", "planar"):
            raise urdf_error(path, f"joint {joint.name!r} is {joint.type!r}: a moving base. cogsym controls fixed-base "
                               "arms; fix the base (a fixed joint to the world) or describe the arm alone")
    chain = tree.path_joints(base, end_effector)
    if joints_given is None:
        actuated = []
        for joint in chain:
            if joint.type == "prismatic":
                raise urdf_error(path, f"joint {joint.name!r} between {base!r} and {end_effector!r} is prismatic; cogsym "
                                   "controls revolute and continuous joints (make it fixed in the URDF)")
            if _actuated(joint):
                actuated.append(joint.name)
        if not actuated:
            raise urdf_error(path, f"no revolute or continuous joint between {base!r} and {end_effector!r}")
    else:
        actuated = list(joints_given)
        on_chain = {j.name for j in chain}
        for name in actuated:
            if name not in joints:
                raise urdf_error(path, f"no joint named {name!r}; its revolute joints are "
                                   + ", ".join(n for n, j in joints.items() if j.type in ACTUATED))
            if joints[name].type not in ACTUATED:
                raise urdf_error(path, f"joint {name!r} is {joints[name].type!r}; cogsym controls revolute and continuous "
                                   "joints (leave it out of joints, and it is fixed)")
            if name not in on_chain:
                raise urdf_error(path, f"joint {name!r} is not between the base {base!r} and the end effector "
                                   f"{end_effector!r}")
    for name in actuated:
        _check_limit(tree, joints[name])
    moving = tree.below(joints[actuated[0]].child)
    for link in moving:
        _check_inertial(tree, link)
    for link in moving if meshes else ():
        for col in tree.links[link].findall("collision"):
            for mesh in col.iter("mesh"):
                filename = mesh.get("filename")
                if not filename:
                    raise urdf_error(path, f"link {link!r} has a <collision> <mesh> without filename")
                if not resolve_mesh(path, filename).is_file():
                    raise urdf_error(path, f"link {link!r}: collision mesh file {filename!r} is not there (looked for "
                                       f"{resolve_mesh(path, filename)})")
    return tree, base, end_effector, actuated


def _actuated(joint: UrdfJoint) -> bool:
    """A joint cogsym controls: revolute or continuous, and not a mimic of another."""
    return joint.type in ACTUATED and joint.element.find("mimic") is None


def gripper_joints(tree: UrdfTree) -> dict[str, str]:
    """The joints of the tree that belong to a gripper rather than to the arm, each with why: a
    mimic joint (of any type), a joint another joint mimics (a gripper's drive), a revolute,
    continuous or prismatic joint whose name holds one of :data:`GRIPPER_WORDS` (or whose child
    link's name holds a finger's, jaw's, ... word), and a prismatic joint with no revolute or
    continuous joint below it (a finger's slide). The default end effector is never behind one of them."""
    mimicked = {}
    for j in tree.joints.values():
        m = j.element.find("mimic")
        if m is not None and m.get("joint"):
            mimicked.setdefault(m.get("joint"), j.name)
    out = {}
    for j in tree.joints.values():
        m = j.element.find("mimic")
        if m is not None:
            out[j.name] = f"mimics joint {m.get('joint')!r}"
        elif j.type == "fixed":
            continue
        elif j.name in mimicked:
            out[j.name] = f"joint {mimicked[j.name]!r} mimics it: a gripper's drive"
        elif word := next((w for w in GRIPPER_WORDS if w in j.name.lower()), None):
            out[j.name] = f"its name says {word!r}"
        elif word := next((w for w in GRIPPER_WORDS[1:] if w in j.child.lower()), None):
            out[j.name] = f"it moves link {j.child!r}, a {word}"
        elif j.type == "prismatic" and not any(k.type in ACTUATED for k in tree.joints_below(j.child)):
            out[j.name] = "a prismatic joint with no revolute joint below it: a finger's slide"
    return out


def _tool_frame(tree: UrdfTree, base: str) -> str:
    """The arm's tool frame below ``base``: among the links that no joint of :func:`gripper_joints`
    leads to, a leaf of what is left reached through the most revolute and continuous joints; among
    those behind the same last such joint, one reached through fixed joints only (a flange or tool
    frame), the first the file declares."""
    order = {name: i for i, name in enumerate(tree.links)}
    gripper = gripper_joints(tree)
    arm = tree.below(base, stop=gripper)
    leaves = sorted((n for n in arm if not any(j.parent == n and j.name not in gripper for j in tree.joints.values())),
                    key=order.get)
    paths = {leaf: tree.path_joints(base, leaf) for leaf in leaves}
    count = {leaf: sum(_actuated(j) for j in p) for leaf, p in paths.items()}
    best = max(count.values(), default=0)
    if best == 0:
        raise urdf_error(tree.path, f"no revolute or continuous joint below the base link {base!r}")
    tips = [leaf for leaf in leaves if count[leaf] == best]
    last = {[j.name for j in paths[leaf] if _actuated(j)][-1] for leaf in tips}
    if len(last) > 1:
        raise urdf_error(tree.path, f"the end effector is not clear: links {', '.join(tips)} end chains of {best} joints "
                                "(give --end-effector)")

    def moves_after_last(leaf: str) -> bool:
        p = paths[leaf]
        k = max(i for i, j in enumerate(p) if _actuated(j))
        return any(j.type != "fixed" for j in p[k + 1:])

    return sorted(tips, key=lambda leaf: (moves_after_last(leaf), order[leaf]))[0]


def _check_limit(tree: UrdfTree, joint: UrdfJoint) -> None:
    path, limit = tree.path, joint.element.find("limit")
    if limit is None:
        raise urdf_error(path, f"actuated joint {joint.name!r} has no <limit>: cogsym takes its speed and torque bounds "
                           "from <limit velocity=... effort=...> (and a revolute joint's range from lower/upper)")
    keys = ("velocity", "effort") + (("lower", "upper") if joint.type == "revolute" else ())
    values = {}
    for key in keys:
        text = limit.get(key)
        try:
            values[key] = float(text)
        except (TypeError, ValueError):
            raise urdf_error(path, f"joint {joint.name!r}: <limit {key}=...> is "
                               f"{'missing' if text is None else repr(text)}; give a finite number") from None
        if not math.isfinite(values[key]):
            raise urdf_error(path, f"joint {joint.name!r}: <limit {key}={text!r}> is not finite")
    for key in ("velocity", "effort"):
        if values[key] <= 0:
            raise urdf_error(path, f"joint {joint.name!r}: <limit {key}={limit.get(key)!r}>; cogsym needs the joint's "
                               f"{'speed' if key == 'velocity' else 'torque'} bound, a number > 0 (never assumes none)")
    if joint.type == "revolute" and not values["lower"] < values["upper"]:
        raise urdf_error(path, f"joint {joint.name!r}: <limit lower={values['lower']} upper={values['upper']}>; "
                           "expected lower < upper")


def _check_inertial(tree: UrdfTree, link: str) -> None:
    path, el = tree.path, tree.links[link]
    inertial = el.find("inertial")
    if inertial is None:
        if el.find("visual") is not None or el.find("collision") is not None:
            raise urdf_error(path, f"link {link!r} moves and has geometry but no <inertial>: its mass would be taken as "
                               "zero; add <inertial> (<mass value>, <origin>, <inertia>)")
        return
    mass, inertia = inertial.find("mass"), inertial.find("inertia")
    if mass is None or inertia is None:
        raise urdf_error(path, f"link {link!r}: <inertial> without <{'mass' if mass is None else 'inertia'}>")
    try:
        m = float(mass.get("value"))
    except (TypeError, ValueError):
        raise urdf_error(path, f"link {link!r}: <mass value={mass.get('value')!r}> is not a number") from None
    if not (math.isfinite(m) and m >= 0):
        raise urdf_error(path, f"link {link!r}: <mass value={mass.get('value')!r}>; expected a finite number >= 0 kg")
    for key in ("ixx", "iyy", "izz"):
        try:
            v = float(inertia.get(key, "nan"))
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v >= 0):
            raise urdf_error(path, f"link {link!r}: <inertia {key}={inertia.get(key)!r}>; expected a finite number >= 0")


# the geometry of a link ----------------------------------------------------------------------------


def c_identifier(text: str) -> str:
    name = re.sub(r"\W", "_", text).strip("_") or "link"
    return name if name[0].isalpha() else f"l_{name}"


def model_name(path: Path) -> str:
    """The model name of a URDF arm: its file name, as a C identifier (it prefixes C symbols)."""
    return c_identifier(path.stem.lower())
