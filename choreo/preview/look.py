"""The look of a preview: the robot's simulation scene dressed for the camera, and render quality.

The render model is :func:`choreo.robot.scene.build_spec` (the very scene the physics runs) plus
things that only change pixels: a floor with grid lines (so drift is visible), a key light, for
``high`` quality a gradient sky and a spotlight that casts the robot's shadow, and an off-screen
buffer of the video's size. It adds no bodies or joints, so its ``qpos`` is the simulation's.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from choreo.errors import ChoreoError, RobotConfigError
from choreo.robot.model import Robot
from choreo.robot.scene import FLOOR_NAME, build_spec


@dataclass(frozen=True)
class Quality:
    """Render settings. Shadows, reflections, multisampling and textures cost most with Mesa's software GL."""

    name: str
    shadows: bool
    reflections: bool
    multisamples: int
    sky: bool  # gradient skybox (else a dark background)
    floor: bool = True  # a floor surface under the grid lines (else the lines on the background)
    slices: int = 28  # MuJoCo's numslices for spheres, capsules, cylinders (numstacks = slices // 2 + 1)
    core_share: float = 1.0  # share of the cores for Mesa's rasterizer threads (the rest: x264, the writer)


QUALITIES = {
    "fast": Quality("fast", shadows=False, reflections=False, multisamples=0, sky=False, floor=False, slices=18,
                    core_share=0.5),
    "high": Quality("high", shadows=True, reflections=False, multisamples=4, sky=True, slices=28),
}
DEFAULT_QUALITY = "fast"
HIDDEN_GROUP = 5
"""Geom group not drawn by default (MuJoCo shows groups 0-2)."""


def quality(name: str) -> Quality:
    if name not in QUALITIES:
        raise ChoreoError(f"unknown quality {name!r}; use one of {', '.join(QUALITIES)}")
    return QUALITIES[name]


def render_model(robot: Robot, width: int, height: int, look: Quality) -> mujoco.MjModel:
    """The robot's scene dressed for the camera, with an off-screen buffer of ``width`` x ``height``."""
    spec = build_spec(robot.config)
    cell = max(0.05, round(0.7 * robot.height_m, 2))  # floor square (m), about 2/3 of the robot's height
    floor = spec.geom(FLOOR_NAME)
    if floor is not None:
        # the spotlight of ``high`` needs floor vertices inside its cone (MuJoCo lights per vertex)
        _grid_floor(spec, floor, cell, half=max(3.0, 8.0 * robot.height_m), segments=48 if look.shadows else 4,
                    surface=look.floor)
    if look.sky:
        spec.add_texture(name="choreo_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.42, 0.50, 0.60],
                         rgb2=[0.05, 0.06, 0.08], width=256, height=1536)
        spec.visual.rgba.haze = [0.30, 0.36, 0.44, 1.0]
    for light in spec.lights:  # only our spotlight casts shadows: one shadow, sharp, and half the cost
        light.castshadow = False
    key = spec.worldbody.add_light(name="choreo_key_light", pos=[2.0, -1.5, 3.0], dir=[-2.0, 1.5, -3.0],
                                   type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, castshadow=False)
    key.diffuse = [0.5, 0.5, 0.5] if not look.shadows else [0.25, 0.25, 0.25]
    key.specular = [0.2, 0.2, 0.2]
    if look.shadows:
        _shadow_light(spec, robot.height_m)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.visual.headlight.specular = [0.1, 0.1, 0.1]
    spec.visual.global_.offwidth = int(width)
    spec.visual.global_.offheight = int(height)
    spec.visual.quality.offsamples = int(look.multisamples)
    spec.visual.quality.numslices = int(look.slices)
    spec.visual.quality.numstacks = int(look.slices) // 2 + 1
    spec.visual.quality.shadowsize = 1024  # the spotlight cone is narrow: 1024 px is sharp enough
    spec.visual.map.zfar = 60.0
    try:
        model = spec.compile()
    except Exception as exc:
        raise RobotConfigError(f"robot {robot.name} does not compile for rendering: {exc}") from None
    if model.nq != robot.mj_model.nq:
        raise RobotConfigError(f"robot {robot.name}: render model has nq {model.nq}, simulation {robot.mj_model.nq}")
    return model


def _shadow_light(spec: mujoco.MjSpec, height_m: float) -> None:
    """A spotlight that follows the robot (its centre of mass) and casts the only shadow."""
    root = spec.worldbody.bodies[0]
    offset = np.array([0.5, -1.5, 2.4]) * height_m * 2.0  # front right, high: the shadow falls to the left
    light = root.add_light(name="choreo_shadow_light", pos=offset.tolist(), dir=(-offset).tolist(),
                           type=mujoco.mjtLightType.mjLIGHT_SPOT, castshadow=True, cutoff=25.0, exponent=2.0,
                           mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM)
    light.diffuse = [0.45, 0.45, 0.45]
    light.specular = [0.2, 0.2, 0.2]


def _grid_floor(spec: mujoco.MjSpec, floor: mujoco.MjsGeom, cell: float, half: float, segments: int,
                surface: bool = True) -> None:
    """A finite floor (``2 half`` m square): grid lines every ``cell`` m as one mesh, the surface as another.

    Mesa's software renderer pays mostly per draw call and per covered pixel: one mesh holding
    every grid line costs about a millisecond, while one box per line or a texture would cost
    several milliseconds a frame. The floor surface (``surface``) covers half the picture and costs
    about 2.3 ms of CPU a frame at 1280x720 (docs/performance.md), so the ``fast`` look leaves it
    out and draws the lines on the dark background. Both meshes are subdivided into ``segments``
    pieces a side because MuJoCo lights per vertex: a spotlight must find vertices inside its cone.
    """
    floor.group = HIDDEN_GROUP  # the physics floor stays; its look is replaced by the meshes below
    edges = np.linspace(-half, half, segments + 1)
    if surface:
        xs, ys = np.meshgrid(edges, edges, indexing="ij")
        quad = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
        _add_flat_mesh(spec, "choreo_floor_look", quad, _grid_faces(segments, segments), z=0.0,
                       rgba=[0.20, 0.22, 0.25, 1.0])
    ks = np.arange(-np.floor(half / cell), np.floor(half / cell) + 1) * cell
    width = max(0.0025, cell / 80.0)
    vertices, faces = [], []
    strip = _grid_faces(segments, 1)
    for k in ks:
        for along_x in (True, False):
            across = np.array([k - width, k + width])
            a, b = np.meshgrid(edges, across, indexing="ij")  # (segments + 1, 2)
            xy = np.stack([a.ravel(), b.ravel()], axis=1) if along_x else np.stack([b.ravel(), a.ravel()], axis=1)
            order = strip if along_x else strip[:, ::-1]  # keep every face's normal pointing up
            faces.append(order + sum(len(v) for v in vertices))
            vertices.append(np.hstack([xy, np.zeros((len(xy), 1))]))
    _add_flat_mesh(spec, "choreo_floor_grid", np.vstack(vertices), np.vstack(faces), z=0.0008,
                   rgba=[0.34, 0.36, 0.40, 1.0])


def _grid_faces(nx: int, ny: int) -> np.ndarray:
    """Triangles (2 nx ny, 3) of an (nx + 1) x (ny + 1) vertex grid (row-major over x), normals up."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    v00 = (i * (ny + 1) + j).ravel()
    v10, v01, v11 = v00 + ny + 1, v00 + 1, v00 + ny + 2
    return np.concatenate([np.stack([v00, v10, v11], axis=1), np.stack([v00, v11, v01], axis=1)])


def _add_flat_mesh(spec: mujoco.MjSpec, name: str, vertices: np.ndarray, faces: np.ndarray, z: float,
                   rgba: list[float]) -> None:
    """A visual-only mesh geom (no collisions, no mass) fixed to the world."""
    mesh = spec.add_mesh(name=name, uservert=vertices.ravel().tolist(), userface=faces.ravel().tolist())
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
    mesh.scale = [1.0, 1.0, 1.0]  # the robot's MJCF may set a default mesh scale (e.g. mm -> m)
    mesh.refpos = [0.0, 0.0, 0.0]
    mesh.refquat = [1.0, 0.0, 0.0, 0.0]
    spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, pos=[0.0, 0.0, z],
                            contype=0, conaffinity=0, group=1, rgba=rgba)


def apply_flags(scene: mujoco.MjvScene, look: Quality) -> None:
    """Switch the costly render effects of ``scene`` on or off as ``look`` says."""
    scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = look.shadows
    scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = look.reflections
    scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = look.sky
    scene.flags[mujoco.mjtRndFlag.mjRND_HAZE] = look.sky


def visual_faces(model: mujoco.MjModel) -> int:
    """Mesh triangles drawn in the default geom groups (0-2): what the software renderer pays per frame."""
    faces = 0
    for g in np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_MESH):
        if model.geom_group[g] <= 2:
            faces += int(model.mesh_facenum[model.geom_dataid[g]])
    return faces
