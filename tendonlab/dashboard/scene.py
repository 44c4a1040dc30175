"""The 3D scene: the arm (URDF), the desired pose as a ghost, tendons coloured by tension,
end-effector trails.

Every node is created once in :class:`ArmScene.__init__` (or when a new preset brings a
new robot); :meth:`ArmScene.update` only changes poses, points and colours, inside one
``server.atomic()`` block (viser's performance tips).
"""
from __future__ import annotations

import collections
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import viser
import yourdfpy
from viser import transforms as tf
from viser.extras import ViserUrdf

from .colors import ACTUAL_RGB, DESIRED_RGB, fade, tension_rgb

DASHES = 8  # sub-segments per tendon path segment (every other one hidden when slack)


def _pt(point: Any) -> tuple[str, np.ndarray]:
    """(link, xyz) of a tendon path point (a dataclass/namedtuple or a dict)."""
    if isinstance(point, dict):
        return str(point["link"]), np.asarray(point["xyz"], dtype=float)
    if isinstance(point, (tuple, list)) and len(point) == 2 and isinstance(point[0], str):
        return point[0], np.asarray(point[1], dtype=float)
    return str(point.link), np.asarray(point.xyz, dtype=float)


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _linearize_colors(urdf: yourdfpy.URDF) -> None:
    """URDF material colours are sRGB, but the GLB that viser sends stores them as vertex
    colours, which three.js reads as *linear*: without this the arm looks washed out."""
    for mesh in urdf.scene.geometry.values():
        vis = getattr(mesh, "visual", None)
        if vis is None or getattr(vis, "kind", None) not in ("face", "vertex"):
            continue
        rgba = np.asarray(vis.face_colors if vis.kind == "face" else vis.vertex_colors)
        lin = rgba.astype(float)
        lin[:, :3] = 255.0 * _srgb_to_linear(rgba[:, :3])
        if vis.kind == "face":
            vis.face_colors = np.round(lin).astype(np.uint8)
        else:
            vis.vertex_colors = np.round(lin).astype(np.uint8)


def _load_urdf(path: Path, keep_visual_links: set[str] | None = None) -> yourdfpy.URDF:
    """Load a URDF with its meshes; optionally drop the visuals of all other links."""
    handler = partial(yourdfpy.filename_handler_magic, dir=path.parent)
    if keep_visual_links is None:
        urdf = yourdfpy.URDF.load(path, build_scene_graph=True, load_meshes=True, filename_handler=handler)
        _linearize_colors(urdf)
        return urdf
    bare = yourdfpy.URDF.load(path, build_scene_graph=False, load_meshes=False, filename_handler=handler)
    robot = bare.robot
    for link in robot.links:
        if link.name not in keep_visual_links:
            link.visuals = []
    return yourdfpy.URDF(robot=robot, build_scene_graph=True, load_meshes=True, filename_handler=handler)


def arm_links(urdf: yourdfpy.URDF, arm_joints: tuple[str, ...]) -> list[str]:
    """Links moved by the arm joints (children of the arm joints and everything below)."""
    children: dict[str, list[str]] = collections.defaultdict(list)
    for j in urdf.robot.joints:
        children[j.parent].append(j.child)
    out: list[str] = []
    stack = [urdf.joint_map[name].child for name in arm_joints]
    while stack:
        link = stack.pop()
        if link in out:
            continue
        out.append(link)
        stack.extend(children[link])
    return out


def end_effector_link(urdf: yourdfpy.URDF, arm_joints: tuple[str, ...]) -> str:
    """The child of the last arm joint, followed down fixed joints (e.g. ``ee``)."""
    link = urdf.joint_map[arm_joints[-1]].child
    while True:
        nxt = [j.child for j in urdf.robot.joints if j.parent == link and j.type == "fixed"]
        if not nxt:
            return link
        link = nxt[0]


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions (b may be (k, 4))."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """4x4 rotation about a unit axis (Rodrigues)."""
    x, y, z = axis
    c, s_, C = np.cos(angle), np.sin(angle), 1 - np.cos(angle)
    T = np.eye(4)
    T[:3, :3] = [[c + x * x * C, x * y * C - z * s_, x * z * C + y * s_],
                 [y * x * C + z * s_, c + y * y * C, y * z * C - x * s_],
                 [z * x * C - y * s_, z * y * C + x * s_, c + z * z * C]]
    return T


class Kinematics:
    """Forward kinematics of a URDF tree with revolute/continuous/fixed joints (numpy):
    world transforms of every link for joint angles by name. Small and cheap (a few
    4x4 products), so the 3D view and the tendon drawing need neither yourdfpy's scene
    graph nor Pinocchio at 30 Hz."""

    def __init__(self, urdf: yourdfpy.URDF):
        self.base = urdf.base_link
        order, seen = [], {self.base}
        pending = list(urdf.robot.joints)
        while pending:  # parents before children
            rest = []
            for j in pending:
                if j.parent in seen:
                    order.append(j)
                    seen.add(j.child)
                else:
                    rest.append(j)
            if len(rest) == len(pending):
                break
            pending = rest
        self.joints = [(j.name, j.parent, j.child, j.type,
                        np.eye(4) if j.origin is None else np.asarray(j.origin, float),
                        np.array([1.0, 0, 0]) if j.axis is None else np.asarray(j.axis, float) / np.linalg.norm(j.axis))
                       for j in order]

    def link_transforms(self, angles: dict[str, float]) -> dict[str, np.ndarray]:
        T = {self.base: np.eye(4)}
        for name, parent, child, jtype, origin, axis in self.joints:
            M = T[parent] @ origin
            if jtype in ("revolute", "continuous"):
                M = M @ _rot(axis, float(angles.get(name, 0.0)))
            T[child] = M
        return T


class _FastPoser:
    """Poses a ViserUrdf by setting only the rotations of its revolute/continuous joint
    frames (a revolute joint keeps its origin's translation), instead of
    ``ViserUrdf.update_cfg``, which recomputes every frame through yourdfpy's scene graph
    (~5 ms per call). Uses ViserUrdf's joint-frame list (private in viser 1.1.1, which
    the project pins); falls back to ``update_cfg`` if that changes."""

    def __init__(self, vurdf: ViserUrdf, urdf: yourdfpy.URDF):
        self.vurdf = vurdf
        self.items = []
        try:
            pairs = list(zip(vurdf._joint_map_values, vurdf._joint_frames))
        except AttributeError:
            pairs = []
        names = list(urdf.actuated_joint_names)
        ok = bool(pairs)
        for joint, frame in pairs:
            if joint.type in ("revolute", "continuous"):
                origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, float)
                q0 = tf.SO3.from_matrix(origin[:3, :3]).wxyz
                axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0, 0), float)
                axis = axis / np.linalg.norm(axis)
                self.items.append((names.index(joint.name), frame, np.asarray(q0, float), axis))
            elif joint.type != "fixed":
                ok = False
        self.ok = ok

    def update(self, cfg: np.ndarray) -> None:
        if not self.ok:
            self.vurdf.update_cfg(cfg)
            return
        for idx, frame, q0, axis in self.items:
            half = 0.5 * float(cfg[idx])
            qa = np.array([np.cos(half), *(np.sin(half) * axis)])
            frame.wxyz = _quat_mul(q0, qa)


class ArmScene:
    """Scene nodes for one preset (robot, ghost, tendons, trails, payload).

    Args:
        server: the viser server (scene shared by every connected tab).
        preset: the preset (urdf, joints, tendons[i].rotor_joint/.path, mismatch.payload_mass).
        prefix: scene-tree prefix; a new preset gets a new prefix so stale updates cannot
            touch new nodes.
        trail_len: points kept per end-effector trail (bounded).
    """

    def __init__(self, server: viser.ViserServer, preset, *, prefix: str = "/tendonlab",
                 trail_len: int = 240, tendon_thickness: float = 0.008):
        self.server = server
        self.prefix = prefix
        self.joints = tuple(preset.joints)
        self.rotor_joints = tuple(getattr(t, "rotor_joint", None) for t in preset.tendons)
        urdf_path = Path(preset.urdf)

        self._root = server.scene.add_frame(prefix, show_axes=False)
        server.scene.add_frame(f"{prefix}/robot", show_axes=False)
        server.scene.add_frame(f"{prefix}/ghost", show_axes=False)
        self.urdf = _load_urdf(urdf_path)
        moving = set(arm_links(self.urdf, self.joints))
        self.ghost_urdf = _load_urdf(urdf_path, keep_visual_links=moving)
        self.robot = ViserUrdf(server, self.urdf, root_node_name=f"{prefix}/robot")
        self.ghost = ViserUrdf(
            server, self.ghost_urdf, root_node_name=f"{prefix}/ghost",
            mesh_color_override=tuple(c / 255 for c in DESIRED_RGB) + (0.35,),
        )
        self.ee_link = end_effector_link(self.urdf, self.joints)
        self.kin = Kinematics(self.urdf)
        self._pose_robot = _FastPoser(self.robot, self.urdf)
        self._pose_ghost = _FastPoser(self.ghost, self.ghost_urdf)
        for vu, urdf in ((self.robot, self.urdf), (self.ghost, self.ghost_urdf)):
            vu.update_cfg(np.zeros(len(urdf.actuated_joint_names)))  # every frame posed once

        # cfg layout: URDF actuated joints <- q (arm joints) or theta (rotor joints)
        names = self.robot.get_actuated_joint_names()
        self._cfg_names = names
        self._q_index = np.array([self.joints.index(n) if n in self.joints else -1 for n in names])
        self._theta_index = np.array(
            [self.rotor_joints.index(n) if n in self.rotor_joints else -1 for n in names])
        self.n = len(self.joints)
        self.m = len(self.rotor_joints)

        # tendon path segments: (tendon index, link_a, xyz_a, link_b, xyz_b)
        self._segments = []
        for i, tendon in enumerate(preset.tendons):
            pts = [_pt(p) for p in getattr(tendon, "path", ())]
            for a, b in zip(pts[:-1], pts[1:]):
                self._segments.append((i, a[0], a[1], b[0], b[1]))
        self._seg_tendon = np.array([s[0] for s in self._segments], dtype=int)
        self._links = sorted({s[1] for s in self._segments} | {s[3] for s in self._segments})
        self._dash_on = (np.arange(len(self._segments) * DASHES) % 2) == 0
        k = max(1, len(self._segments) * DASHES)
        self.tendons = server.scene.add_line_segments(
            f"{prefix}/tendons", points=np.zeros((k, 2, 3)), colors=np.zeros((k, 2, 3), np.uint8),
            thickness=tendon_thickness, thickness_units="world", visible=bool(self._segments))

        self.trail_len = int(trail_len)
        self._trail_actual: collections.deque = collections.deque(maxlen=self.trail_len)
        self._trail_desired: collections.deque = collections.deque(maxlen=self.trail_len)
        z = np.zeros((2 * (self.trail_len - 1), 2, 3))
        self.trails = server.scene.add_line_segments(
            f"{prefix}/trails", points=z, colors=np.zeros(z.shape, np.uint8),
            thickness=2.5, thickness_units="screen")

        payload = float(getattr(getattr(preset, "mismatch", None), "payload_mass", 0.0) or 0.0)
        radius = 0.02 + 0.03 * min(payload, 2.0) ** (1 / 3)
        self.payload = server.scene.add_icosphere(
            f"{prefix}/payload", radius=radius, color=(40, 40, 40), visible=payload > 0)
        self.payload_label = server.scene.add_label(
            f"{prefix}/payload/label", f"payload {payload:g} kg", position=(0.0, 0.0, radius + 0.03),
            visible=payload > 0)
        self.last_t: float | None = None

    # ----------------------------------------------------------------- kinematics
    def cfg(self, q: np.ndarray, theta: np.ndarray | None) -> np.ndarray:
        out = np.zeros(len(self._cfg_names))
        mq = self._q_index >= 0
        out[mq] = np.asarray(q, float)[self._q_index[mq]]
        if theta is not None:
            mt = self._theta_index >= 0
            out[mt] = np.asarray(theta, float)[self._theta_index[mt]]
        return out

    def angles(self, cfg: np.ndarray) -> dict[str, float]:
        return dict(zip(self._cfg_names, (float(v) for v in cfg)))

    def tendon_points(self, T: dict[str, np.ndarray]) -> np.ndarray:
        """(segments, 2, 3) world coordinates of the tendon path segments, from link
        transforms ``T`` (:meth:`Kinematics.link_transforms`)."""
        out = np.zeros((len(self._segments), 2, 3))
        for s, (_, la, xa, lb, xb) in enumerate(self._segments):
            out[s, 0] = T[la][:3, :3] @ xa + T[la][:3, 3]
            out[s, 1] = T[lb][:3, :3] @ xb + T[lb][:3, 3]
        return out

    # ------------------------------------------------------------------- updates
    def clear_trails(self) -> None:
        self._trail_actual.clear()
        self._trail_desired.clear()

    def update(self, snap, f_max: float, slack_threshold: float = 0.0,
               show_ghost: bool = True, show_trails: bool = True) -> None:
        """Pose everything from a Snapshot (q, q_d, theta, tension). No node is created."""
        if self.last_t is not None and snap.t < self.last_t:
            self.clear_trails()  # reset: the run restarted
        self.last_t = float(snap.t)
        cfg = self.cfg(snap.q, snap.theta)
        cfg_d = self.cfg(snap.q_d, None)
        T = self.kin.link_transforms(self.angles(cfg))
        T_d = self.kin.link_transforms(self.angles(cfg_d))
        ee = T[self.ee_link][:3, 3].copy()
        ee_d = T_d[self.ee_link][:3, 3].copy()
        with self.server.atomic():
            self._pose_robot.update(cfg)
            if self._segments:
                seg = self.tendon_points(T)
                rgb = tension_rgb(np.asarray(snap.tension)[self._seg_tendon], f_max, slack_threshold)
                self.tendons.points, self.tendons.colors = self._dashed(seg, rgb, np.asarray(snap.tension))
            self.payload.position = ee
            if show_ghost:
                self._pose_ghost.update(cfg_d)
            if self.ghost.show_visual != show_ghost:
                self.ghost.show_visual = show_ghost
            self._trail_actual.append(ee)
            self._trail_desired.append(ee_d)
            if show_trails:
                self.trails.points, self.trails.colors = self._trail_arrays()
            if self.trails.visible != show_trails:
                self.trails.visible = show_trails

    def _dashed(self, seg: np.ndarray, rgb: np.ndarray, tension: np.ndarray):
        """Split each segment into DASHES pieces; a slack tendon keeps every other piece."""
        u = np.linspace(0.0, 1.0, DASHES + 1)
        a, b = seg[:, None, 0, :], seg[:, None, 1, :]
        starts = a + (b - a) * u[None, :-1, None]
        ends = a + (b - a) * u[None, 1:, None]
        pts = np.stack([starts, ends], axis=2).reshape(-1, 2, 3)
        slack = ~(tension[self._seg_tendon] > 0.0)
        hide = np.repeat(slack, DASHES) & ~self._dash_on
        pts[hide, 1] = pts[hide, 0]  # zero-length piece: a gap
        cols = np.repeat(rgb, DASHES, axis=0)[:, None, :].repeat(2, axis=1)
        return pts, cols

    def _trail_arrays(self):
        L = self.trail_len - 1
        pts = np.zeros((2 * L, 2, 3))
        cols = np.full((2 * L, 2, 3), 255, np.uint8)
        for k, (trail, rgb) in enumerate(((self._trail_actual, ACTUAL_RGB), (self._trail_desired, DESIRED_RGB))):
            p = np.asarray(trail)
            if len(p) < 2:
                if len(p) == 1:
                    pts[k * L:(k + 1) * L] = p[0]
                continue
            s = len(p) - 1
            block = pts[k * L:(k + 1) * L]
            block[:] = p[-1]  # unused segments collapse onto the newest point
            block[:s, 0], block[:s, 1] = p[:-1], p[1:]
            age = np.linspace(0.85, 0.0, s)  # oldest faded toward white
            c = fade(rgb, amount=age)
            cols[k * L:k * L + s] = c[:, None, :]
        return pts, cols

    def remove(self) -> None:
        self._root.remove()
