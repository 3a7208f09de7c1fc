"""What a replay draws of an arm: each link's shape in its own frame, and each link's pose over a run.

A URDF arm (:class:`UrdfGeometry`): the link tree of its URDF, every joint but the controlled
ones fixed at 0 (as :class:`~cogsym.declare.urdf.UrdfArm` has it), each link's world pose

    T_child(q) = T_parent(q) T_origin Rot(e, q_j)      (Rodrigues about the joint's axis e;
                                                        no rotation for a fixed joint),

evaluated with numpy for all samples at once (tests/test_view.py checks it against the model's
own CasADi frames). A link's shape is its ``<collision>`` geometry (what the derived control
spheres cover, :mod:`cogsym.declare.derive`), or its ``<visual>`` geometry where it has no
collision geometry that can be read (meshes of any format trimesh reads, boxes, cylinders,
spheres), or a capsule from its origin to each child joint where it has
neither. A mesh finer than :data:`MAX_FACES` triangles is thinned by vertex clustering.

A planar arm (:class:`PlanarGeometry`, :class:`~cogsym.declare.robots.PlanarArm`) moves in the
world's x-z plane: its plane's (x, y) is the world's (x, z), so that its gravity (-y) points down
(-z) as a URDF arm's does; link i is a capsule from joint i to joint i + 1.

Both give, for q of shape (N, n): :meth:`poses` (N, L, 4, 4) of the drawn links,
:meth:`point` (N, 3) of a point fixed to a frame, and :meth:`joint_axes` (N, n, 3) twice, the
controlled joints' positions and axes in the world.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cogsym.declare.urdf_tree import ACTUATED, origin_transform, read_mesh, read_tree, resolve_mesh, xyz
from cogsym.errors import ModelError

#: the most triangles a link's mesh keeps: the replay draws every triangle of every link at every
#: frame in the page's canvas, and a few thousand in all keep that above 30 frames a second
MAX_FACES = 1500
#: the radius of a capsule drawn for a URDF link that has no shape that can be read [m]
CAPSULE_RADIUS_M = 0.035
#: the planar plane (x, y, z out of it) in world axes: x -> x, y -> z (up), z -> -y (a rotation)
PLANE_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class Mesh:
    """Triangles: ``vertices`` (V, 3) in metres and ``faces`` (F, 3), indices into them."""

    vertices: np.ndarray
    faces: np.ndarray

    def transformed(self, T: np.ndarray) -> "Mesh":
        """The mesh moved by the homogeneous transform ``T`` (4, 4)."""
        return Mesh(self.vertices @ T[:3, :3].T + T[:3, 3], self.faces)

    @staticmethod
    def merged(meshes: Sequence["Mesh"]) -> "Mesh":
        """One mesh of all of ``meshes``' triangles."""
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return Mesh(np.concatenate([m.vertices for m in meshes]),
                    np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]))


@dataclass(frozen=True)
class Link:
    """A drawn link: its frame's name, its mesh in that frame, and what the mesh was made from."""

    name: str
    mesh: Mesh
    source: str


# ----------------------------------------------------------------------------------------------
# meshes


def simplified(mesh: Mesh, max_faces: int = MAX_FACES) -> Mesh:
    """``mesh`` with at most ``max_faces`` triangles: its vertices clustered on a grid whose cell
    grows until few enough triangles are left (each cluster at the mean of its vertices)."""
    if len(mesh.faces) <= max_faces:
        return mesh
    v = mesh.vertices
    cell = float(np.max(np.ptp(v, axis=0))) / 64.0 or 1.0
    while True:
        keys = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)
        _, cluster = np.unique(keys, axis=0, return_inverse=True)
        cluster = cluster.reshape(-1)
        counts = np.bincount(cluster)
        centres = np.stack([np.bincount(cluster, weights=v[:, k]) for k in range(3)], axis=1) / counts[:, None]
        faces = cluster[mesh.faces]
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
        faces = np.unique(faces, axis=0)
        if len(faces) <= max_faces:
            return Mesh(centres, faces)
        cell *= 1.4


def box_mesh(size) -> Mesh:
    """A box of edge lengths ``size`` (3,) centred at the origin."""
    h = 0.5 * np.asarray(size, float)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * h
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return Mesh(corners, np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]))


def sphere_mesh(radius: float, rings: int = 8, segments: int = 12) -> Mesh:
    """A UV sphere of ``radius`` centred at the origin."""
    theta = np.linspace(0.0, math.pi, rings + 1)[1:-1]
    phi = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    ring = np.stack([np.outer(np.sin(theta), np.cos(phi)), np.outer(np.sin(theta), np.sin(phi)),
                     np.outer(np.cos(theta), np.ones_like(phi))], axis=-1).reshape(-1, 3)
    vertices = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]]) * radius
    faces, bottom = [], len(vertices) - 1
    for s in range(segments):
        t = (s + 1) % segments
        faces.append((0, 1 + s, 1 + t))
        for r in range(rings - 2):
            a, b = 1 + r * segments, 1 + (r + 1) * segments
            faces += [(a + s, b + s, b + t), (a + s, b + t, a + t)]
        last = 1 + (rings - 2) * segments
        faces.append((last + s, bottom, last + t))
    return Mesh(vertices, np.array(faces))


def cylinder_mesh(radius: float, length: float, segments: int = 16) -> Mesh:
    """A closed cylinder of ``radius`` along z, from -length/2 to length/2."""
    phi = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(phi), radius * np.sin(phi)], axis=1)
    vertices = np.concatenate([np.c_[ring, np.full(segments, -length / 2)], np.c_[ring, np.full(segments, length / 2)],
                               [[0.0, 0.0, -length / 2], [0.0, 0.0, length / 2]]])
    faces = []
    for s in range(segments):
        t = (s + 1) % segments
        faces += [(s, t, segments + t), (s, segments + t, segments + s),
                  (2 * segments, t, s), (2 * segments + 1, segments + s, segments + t)]
    return Mesh(vertices, np.array(faces))


def capsule_mesh(a, b, radius: float) -> Mesh:
    """A capsule of ``radius`` around the segment from point ``a`` to point ``b`` (3,)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    sphere = sphere_mesh(radius, rings=8, segments=12)
    v = sphere.vertices.copy()
    v[v[:, 2] > 0, 2] += length  # the upper half moved up: a capsule along z from 0 to length
    z = (b - a) / length if length > 0 else np.array([0.0, 0.0, 1.0])
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    return Mesh(v @ R.T + a, sphere.faces)


# ----------------------------------------------------------------------------------------------
# transforms


def _rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rot(axis, angle) for every angle: (N, 4, 4), by Rodrigues' formula."""
    e = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
    c, s = np.cos(angles)[:, None, None], np.sin(angles)[:, None, None]
    out = np.tile(np.eye(4), (len(angles), 1, 1))
    out[:, :3, :3] = c * np.eye(3) + (1 - c) * np.outer(e, e) + s * K
    return out


# ----------------------------------------------------------------------------------------------
# URDF arms


@dataclass(frozen=True)
class _Joint:
    name: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    index: int | None  # its column of q, None for a joint held fixed


def _shape(geometry, urdf: Path) -> tuple[Mesh | None, str]:
    """The mesh of one URDF ``<geometry>`` and what it is, or (None, why it is not drawn)."""
    if geometry is None or len(geometry) == 0:
        return None, "an empty <geometry>"
    g = geometry[0]
    if g.tag == "mesh":
        name = g.get("filename", "")
        path = resolve_mesh(urdf, name)
        if not path.is_file():
            return None, f"{name} not found"
        try:
            vertices, faces = read_mesh(path, xyz(g, "scale", [1.0, 1.0, 1.0]))
        except ModelError as exc:
            return None, str(exc)
        return Mesh(vertices, faces), path.name
    if g.tag == "box":
        return box_mesh(xyz(g, "size", [0.0, 0.0, 0.0])), "box"
    if g.tag == "cylinder":
        return cylinder_mesh(float(g.get("radius", 0.0)), float(g.get("length", 0.0))), "cylinder"
    if g.tag == "sphere":
        return sphere_mesh(float(g.get("radius", 0.0))), "sphere"
    if g.tag == "capsule":  # not URDF's, but some files use it
        half = 0.5 * float(g.get("length", 0.0))
        return capsule_mesh([0.0, 0.0, -half], [0.0, 0.0, half], float(g.get("radius", 0.0))), "capsule"
    return None, f"<{g.tag}> not read"


def link_shape(link, urdf: Path, child_offsets: Sequence[np.ndarray]) -> tuple[Mesh | None, str]:
    """The mesh of a URDF ``<link>`` in its frame (see the module docstring) and what it was made
    from; None for a link with nothing to draw (no geometry and no child joint away from it)."""
    notes = []
    for tag in ("collision", "visual"):
        meshes, made = [], []
        for element in link.findall(tag):
            mesh, what = _shape(element.find("geometry"), urdf)
            if mesh is None:
                notes.append(f"{tag} {what}")
                continue
            meshes.append(mesh.transformed(origin_transform(element.find("origin"))))
            made.append(what)
        if meshes:
            mesh = Mesh.merged(meshes)
            thin = simplified(mesh)
            source = f"{tag}: {', '.join(dict.fromkeys(made))}" + (
                f" ({len(mesh.faces)} triangles thinned to {len(thin.faces)})" if thin is not mesh else "")
            return thin, "; ".join([source, *notes])
    offsets = [o for o in child_offsets if np.linalg.norm(o) > 1e-3]
    if not offsets:
        return None, "; ".join(notes) or "no geometry"
    mesh = Mesh.merged([capsule_mesh(np.zeros(3), o, CAPSULE_RADIUS_M) for o in offsets])
    return mesh, "; ".join([f"capsule to {len(offsets)} child joint(s)", *notes])


class UrdfGeometry:
    """The shapes and poses of a URDF arm whose controlled joints are ``joints`` (base to tip)."""

    up = (0.0, 0.0, 1.0)

    def __init__(self, urdf: str | Path, joints: Sequence[str]):
        self.urdf = Path(urdf)
        tree = read_tree(self.urdf)
        index = {name: k for k, name in enumerate(joints)}
        links = tree.links
        children: dict[str, list[_Joint]] = {}
        for j in tree.joints.values():
            k = index.get(j.name)
            if k is not None and j.type not in ACTUATED:
                raise ModelError(f"URDF {self.urdf}: joint {j.name!r} is {j.type!r}; a controlled "
                                 "joint must be revolute or continuous")
            axis = xyz(j.element.find("axis"), "xyz", [1.0, 0.0, 0.0])
            children.setdefault(j.parent, []).append(
                _Joint(j.name, j.parent, j.child, origin_transform(j.element.find("origin")), axis, k))
        self.root = tree.root
        self._order, todo = [], [self.root]
        while todo:  # parents before children
            for j in children.get(todo.pop(0), []):
                self._order.append(j)
                todo.append(j.child)
        missing = [name for name in joints if name not in {j.name for j in self._order}]
        if missing:
            raise ModelError(f"URDF {self.urdf}: no joint {missing[0]!r} reached from its root link {self.root!r}")
        self.joints = tuple(joints)
        self.frames = tuple([self.root] + [j.child for j in self._order])
        drawn = []
        for name in self.frames:
            offsets = [j.origin[:3, 3] for j in children.get(name, [])]
            mesh, source = link_shape(links[name], self.urdf, offsets)
            if mesh is not None:
                drawn.append(Link(name, mesh, source))
        self.links = tuple(drawn)
        self.skipped = {name: link_shape(links[name], self.urdf, [])[1] for name in self.frames
                        if name not in {link.name for link in drawn}}

    def frame_poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Every link's world pose, (N, 4, 4) each, at the joint angles ``q`` (N, n)."""
        q = np.atleast_2d(np.asarray(q, float))
        poses = {self.root: np.tile(np.eye(4), (len(q), 1, 1))}
        for j in self._order:
            T = poses[j.parent] @ j.origin
            poses[j.child] = T if j.index is None else T @ _rotations(j.axis, q[:, j.index])
        return poses

    def poses(self, q: np.ndarray) -> np.ndarray:
        """The drawn links' world poses, (N, L, 4, 4), in the order of :attr:`links`."""
        frames = self.frame_poses(q)
        return np.stack([frames[link.name] for link in self.links], axis=1)

    def point(self, frame: str, offset, q: np.ndarray) -> np.ndarray:
        """The world position (N, 3) of the point ``offset`` (3,) in link ``frame``'s axes."""
        if frame not in self.frames:
            raise ModelError(f"URDF {self.urdf}: no link {frame!r}; its links are {', '.join(self.frames)}")
        T = self.frame_poses(q)[frame]
        return T[:, :3, :3] @ np.asarray(offset, float) + T[:, :3, 3]

    def joint_axes(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The controlled joints' world positions and unit axes, (N, n, 3) each."""
        q = np.atleast_2d(np.asarray(q, float))
        frames = self.frame_poses(q)
        pos, axes = np.zeros((len(q), len(self.joints), 3)), np.zeros((len(q), len(self.joints), 3))
        for j in self._order:
            if j.index is not None:
                T = frames[j.parent] @ j.origin
                pos[:, j.index] = T[:, :3, 3]
                axes[:, j.index] = T[:, :3, :3] @ (j.axis / np.linalg.norm(j.axis))
        return pos, axes


# ----------------------------------------------------------------------------------------------
# planar arms


class PlanarGeometry:
    """A planar arm of link ``lengths`` (m) drawn in the world's x-z plane (see the module docstring)."""

    up = (0.0, 0.0, 1.0)

    def __init__(self, lengths: Sequence[float]):
        self.lengths = tuple(float(v) for v in lengths)
        self.radius = 0.03 * sum(self.lengths)
        self.frames = ("base", *(f"link{i}" for i in range(len(self.lengths))), "end_effector")
        self.links = (Link("base", sphere_mesh(1.6 * self.radius), "the base: a sphere"),) + tuple(
            Link(f"link{i}", capsule_mesh(np.zeros(3), [length, 0.0, 0.0], self.radius), f"capsule of {length:g} m")
            for i, length in enumerate(self.lengths))
        self.skipped: dict[str, str] = {}

    def frame_poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Each frame's world pose, (N, 4, 4): ``base``, ``link<i>`` at joint i with its x axis along
        link i, and ``end_effector`` at the tip."""
        q = np.atleast_2d(np.asarray(q, float))
        theta = np.cumsum(q, axis=1)
        origin = np.zeros((len(q), 2))
        out = {"base": np.tile(np.eye(4), (len(q), 1, 1))}
        for i, length in enumerate(self.lengths):
            T = np.tile(np.eye(4), (len(q), 1, 1))
            c, s = np.cos(theta[:, i]), np.sin(theta[:, i])
            planar = np.zeros((len(q), 3, 3))
            planar[:, 0, 0], planar[:, 0, 1], planar[:, 1, 0], planar[:, 1, 1], planar[:, 2, 2] = c, -s, s, c, 1.0
            T[:, :3, :3] = PLANE_TO_WORLD @ planar @ PLANE_TO_WORLD.T
            T[:, :3, 3] = np.c_[origin, np.zeros(len(q))] @ PLANE_TO_WORLD.T
            out[f"link{i}"] = T
            origin = origin + length * np.stack([c, s], axis=1)
        tip = out[f"link{len(self.lengths) - 1}"].copy()
        tip[:, :3, 3] = np.c_[origin, np.zeros(len(q))] @ PLANE_TO_WORLD.T
        out["end_effector"] = tip
        return out

    def poses(self, q: np.ndarray) -> np.ndarray:
        frames = self.frame_poses(q)
        return np.stack([frames[link.name] for link in self.links], axis=1)

    def point(self, frame: str, offset, q: np.ndarray) -> np.ndarray:
        """The world position (N, 3) of the point ``offset`` (3,) in frame ``frame``'s axes."""
        if frame not in self.frames:
            raise ModelError(f"planar arm: no frame {frame!r}; its frames are {', '.join(self.frames)}")
        T = self.frame_poses(q)[frame]
        return T[:, :3, :3] @ np.asarray(offset, float) + T[:, :3, 3]

    def joint_axes(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The joints' world positions and axes (the plane's normal, world -y), (N, n, 3) each."""
        q = np.atleast_2d(np.asarray(q, float))
        frames = self.frame_poses(q)
        pos = np.stack([frames[f"link{i}"][:, :3, 3] for i in range(len(self.lengths))], axis=1)
        return pos, np.broadcast_to(PLANE_TO_WORLD[:, 2], pos.shape).copy()


def planar_to_world(p: np.ndarray) -> np.ndarray:
    """Planar points (N, 2) as world points (N, 3) (see the module docstring)."""
    p = np.asarray(p, float)
    return np.c_[p[:, :2], np.zeros(len(p))] @ PLANE_TO_WORLD.T
