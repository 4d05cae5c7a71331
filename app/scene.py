"""The 3D scene in viser: table, R_val and the training region, the arm, tendons and the object.

MuJoCo's world has +y up (the table is y = 0); viser is told so. The arm's units are boxes of
different sizes, drawn as one batched unit-cube mesh with per-instance scales (one message per
frame instead of 24). Everything else is built once per model from the geoms themselves, so a
new object shape or obstacle needs no code here.
"""

from __future__ import annotations

from typing import Any

import contourpy
import mujoco
import numpy as np
import trimesh
import viser

from app.live import Frame
from data.region import TRAINING_BAND
from sim.env import Env
from sim.workspace import Workspace

TABLE_RGB = (236, 234, 225)
LIGHTING = ("full", "simple")
"""The 3D view's lighting. full: viser's default lights with shadows and its environment map.
simple: the lights without shadows, no environment map. A page rendered on the CPU (no GPU) spends
most of a frame on shadows and the environment map: in two replay browser tests on 2 cores,
Chromium's GPU process used 84-90 s of CPU with full and 46 s with simple, and the browser tests ran
about 3x quicker (the suite's browser tests use simple). The page's click grasp, though, started
moving later with simple (a median 6.5 s after the click at N = 32, against 3.4 s with full, on an
AMD family-23 CPU, 4 clicks each, twice): so the app keeps full."""
ARM_RGB = (160, 62, 8)  # dark: the default lights wash the upward faces out
OBJECT_RGB = (64, 140, 217)
OBSTACLE_RGB = (115, 115, 128)
TENDON_RGB = ((200, 40, 40), (40, 90, 200))
WORKSPACE_RGB = (80, 170, 80)
TRAIN_RGB = (230, 150, 30)
TABLE_HALF_M = (0.42, 0.36)
"""Half extents of the drawn table in x and z [m], centred at z = 0.14: R_val and the straight arm fit."""
TABLE_CENTER_Z_M = 0.14
CAMERA_POSITION = (0.0, 0.84, 0.30)
CAMERA_LOOK_AT = (0.0, 0.0, 0.12)
CAMERA_FOV_RAD = 0.9
"""The initial view: from above and beyond the tip, so +x is to the right and the base at the top."""
STILL_M = 2e-5
"""Unit motion below this between frames is not drawn (a resting arm sends no updates)."""
LINE_Y_M = 0.0008
"""Region outlines float just above the table top so they are not z-fighting it."""


def _wxyz(xmat: np.ndarray) -> np.ndarray:
    """Row-major 3×3 rotations (n, 9) → unit quaternions (n, 4) in viser's (w, x, y, z)."""
    q = np.empty((len(xmat), 4))
    for i, m in enumerate(xmat):
        mujoco.mju_mat2Quat(q[i], m)
    return q


def outline_segments(mask_fn, x_range: tuple[float, float], z_range: tuple[float, float], n: int = 300) -> np.ndarray:
    """Boundary of a region {mask_fn(x, z)} as line segments on the table, (k, 2, 3) [m]."""
    xs = np.linspace(*x_range, n)
    zs = np.linspace(*z_range, n)
    mask = mask_fn(xs[None, :], zs[:, None]).astype(float)
    segs = []
    for line in contourpy.contour_generator(xs, zs, mask).lines(0.5):
        pts = np.asarray(line)  # (k, 2): x, z
        p = np.column_stack([pts[:, 0], np.full(len(pts), LINE_Y_M), pts[:, 1]])
        segs.append(np.stack([p[:-1], p[1:]], axis=1))
    return np.concatenate(segs) if segs else np.zeros((0, 2, 3))


def geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """A geom's surface in its own frame (box, cylinder or mesh); None for types the app does not draw."""
    t, size = model.geom_type[g], model.geom_size[g]
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=40)
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        m = model.geom_dataid[g]
        v0, nv = model.mesh_vertadr[m], model.mesh_vertnum[m]
        f0, nf = model.mesh_faceadr[m], model.mesh_facenum[m]
        return trimesh.Trimesh(model.mesh_vert[v0 : v0 + nv].copy(), model.mesh_face[f0 : f0 + nf].copy())
    return None


class SceneView:
    """Owns the viser scene nodes of one LiveSim and updates them from its frames."""

    def __init__(self, server: viser.ViserServer, env: Env, workspace: Workspace, lighting: str = "full") -> None:
        """``lighting``: one of LIGHTING, checked by ``app.server.start`` before anything starts."""
        self.server = server
        self.lighting = lighting
        self.scene = server.scene
        self.workspace = workspace
        self._version = -1
        self._target: tuple[float, float] | None = None
        self._shown: np.ndarray | None = None
        self.sent = 0  # pose updates pushed to the browsers (benchmarks/app.py reads it)
        self._units = np.asarray(env.index.unit_bodies)
        self._static_geoms: list[tuple[int, Any]] = []  # (MuJoCo geom id, scene handle) of the fixed parts
        self.scene.set_up_direction("+y")
        self.scene.world_axes.visible = False
        self._static(env)

    def connect(self, client: viser.ClientHandle) -> None:
        """Set up a newly connected browser's lighting (viser applies it per browser)."""
        if self.lighting == "simple":
            client.scene.configure_default_lights(cast_shadow=False)
            client.scene.configure_environment_map(hdri=None)

    def _static(self, env: Env) -> None:
        ws = self.workspace
        hx, hz = TABLE_HALF_M
        self.table = self.scene.add_box(
            "/table", color=TABLE_RGB, dimensions=(2 * hx, 0.01, 2 * hz), position=(0.0, -0.005, TABLE_CENTER_Z_M),
            receive_shadow=True,
        )
        xr = (ws.x_min - 0.02, ws.x_max + 0.02)
        zr = (ws.z_min - 0.02, ws.r_out + 0.02)
        self.scene.add_line_segments(
            "/regions/workspace", outline_segments(ws.contains, xr, zr), WORKSPACE_RGB, thickness=2.0,
            thickness_units="screen",
        )
        train = outline_segments(lambda x, z: TRAINING_BAND.contains(x, z) & ws.contains(x, z), xr, zr, n=500)
        self.scene.add_line_segments("/regions/training", train, TRAIN_RGB, thickness=2.5, thickness_units="screen")
        self.scene.add_label("/regions/label_x", "+x →", position=(ws.x_max - 0.03, LINE_Y_M, ws.r_out + 0.03))
        self.scene.add_label("/regions/label_z", "+z ↓  (R_val: green, training region: orange)",
                             position=(-0.08, LINE_Y_M, ws.r_out + 0.03))
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up, cam.fov = CAMERA_POSITION, CAMERA_LOOK_AT, (0.0, 1.0, 0.0), CAMERA_FOV_RAD

    def _rebuild(self, frame: Frame) -> None:
        """(Re)create the nodes that depend on the model: units, mount, object, obstacles, tendons."""
        m = frame.model
        unit_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in set(self._units.tolist())]
        self._unit_geoms = np.array(unit_geoms)
        scales = 2 * m.geom_size[self._unit_geoms]  # (n, 3) box extents [m]
        cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
        self.arm = self.scene.add_batched_meshes_simple(
            "/arm/units", cube.vertices, cube.faces,
            batched_wxyzs=_wxyz(frame.geom_xmat[self._unit_geoms]), batched_positions=frame.geom_xpos[self._unit_geoms],
            batched_scales=scales, batched_colors=np.tile(np.array(ARM_RGB, dtype=np.uint8), (len(scales), 1)), lod="off", cast_shadow=False,
        )
        self._static_geoms = []
        for g in range(m.ngeom):
            if g in unit_geoms or m.geom_group[g] == 3 or m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
                continue
            mesh = geom_mesh(m, g)
            if mesh is None:
                continue
            body = m.geom_bodyid[g]
            is_obj = m.body(body).name.startswith("object")
            rgb = OBJECT_RGB if is_obj else OBSTACLE_RGB if m.geom(g).name.startswith("obst") else (75, 75, 75)
            h = self.scene.add_mesh_simple(
                f"/geoms/{m.geom(g).name or g}", mesh.vertices, mesh.faces, color=rgb,
                wxyz=_wxyz(frame.geom_xmat[[g]])[0], position=frame.geom_xpos[g], flat_shading=False,
            )
            self._static_geoms.append((g, h))
        self.tendons = [
            self.scene.add_line_segments(f"/tendons/{i}", self._segments(p), TENDON_RGB[i], thickness=0.0015)
            for i, p in enumerate(frame.tendon_paths)
        ]

    @staticmethod
    def _segments(path: np.ndarray) -> np.ndarray:
        # Lift the tendon a little so it draws over the unit tops instead of inside them.
        p = path + np.array([0.0, 0.004, 0.0])
        return np.stack([p[:-1], p[1:]], axis=1)  # (k-1, 2, 3)

    def update(self, frame: Frame) -> None:
        """Push one frame (poses of the moving parts; static parts only when the model changed)."""
        with self.server.atomic():
            if frame.version != self._version:
                for _, h in self._static_geoms:
                    h.remove()
                self._rebuild(frame)
                self._version, self._target, self._shown = frame.version, frame.target, None
            elif frame.target != self._target:
                for g, h in self._static_geoms:
                    h.position = frame.geom_xpos[g]
                self._target, self._shown = frame.target, None
            pos = frame.geom_xpos[self._unit_geoms]
            if self._shown is not None and np.abs(pos - self._shown).max() < STILL_M:
                return  # nothing visible moved: send nothing, and the browser need not redraw
            self._shown = pos
            self.sent += 1
            self.arm.batched_positions = pos
            self.arm.batched_wxyzs = _wxyz(frame.geom_xmat[self._unit_geoms])
            for h, p in zip(self.tendons, frame.tendon_paths, strict=True):
                h.points = self._segments(p)


def table_point(ray_origin: np.ndarray, ray_direction: np.ndarray) -> tuple[float, float] | None:
    """Where a click ray meets the table plane y = 0, as (x, z) [m]; None if it points away from it."""
    o, d = np.asarray(ray_origin, dtype=float), np.asarray(ray_direction, dtype=float)
    if abs(d[1]) < 1e-9:
        return None
    s = -o[1] / d[1]
    if s <= 0:
        return None
    p = o + s * d
    return float(p[0]), float(p[2])

