"""A pybullet world (DIRECT mode: no GUI, no GPU) built from a synthetic `Scene`.

Objects get collision shapes from the very trimesh meshes the renderer draws (convex hulls, or the hulls of a
convex decomposition for concave families: `collision.convex_pieces`), masses from volume x material density,
and friction by material. Supports (floor, table, bin) are static compounds of their convex parts; the room's
walls are left out (nothing reaches them). `SimWorld.scene()` hands back the synthetic scene at the simulator's
current poses, so the renderer draws exactly what the physics holds.

Each body's frame is the mesh's centre of mass; `SimObject.mesh_in_body` maps the mesh frame into it.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pybullet as pb
import trimesh
from pybullet_utils import bullet_client

from backend.data.synthetic.scene import Scene, SceneObject
from backend.grasping.collision import convex_pieces, mass_properties

__all__ = ["SimObject", "SimWorld", "StepLimitReached", "FRICTION", "pose_to_matrix", "matrix_to_pose"]

FRICTION: dict[str, float] = {
    "glass": 0.45, "clear_plastic": 0.5, "cardboard_print": 0.6, "ceramic": 0.55, "tin_can": 0.5, "fruit": 0.7,
    "plastic_bottle": 0.55, "stone": 0.7, "toy": 0.65, "matte_part": 0.6, "plastic": 0.6,
}
_SUPPORT_FRICTION = 0.6


class StepLimitReached(RuntimeError):
    """The attempt used up its physics step budget (`TrialConfig.max_steps`)."""


def pose_to_matrix(pos, quat) -> np.ndarray:
    """4x4 transform from a pybullet (position, quaternion xyzw)."""
    m = np.eye(4)
    m[:3, :3] = np.asarray(pb.getMatrixFromQuaternion(quat), np.float64).reshape(3, 3)
    m[:3, 3] = pos
    return m


def matrix_to_pose(m: np.ndarray) -> tuple[list[float], list[float]]:
    """pybullet (position, quaternion xyzw) of a 4x4 transform."""
    r = m[:3, :3]
    q = trimesh.transformations.quaternion_from_matrix(np.block([[r, np.zeros((3, 1))], [np.zeros((1, 3)), 1.0]]))
    return [float(x) for x in m[:3, 3]], [float(q[1]), float(q[2]), float(q[3]), float(q[0])]


def _write_obj(pieces: list[np.ndarray], offset: np.ndarray, path: Path) -> None:
    """One OBJ object per convex piece (pybullet turns each into a hull of a compound), written atomically."""
    lines, base = [], 1
    for k, verts in enumerate(pieces):
        hull = trimesh.convex.convex_hull(verts - offset)
        lines.append(f"o piece{k}")
        lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in hull.vertices]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in hull.faces]
        base += len(hull.vertices)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


@dataclass
class SimObject:
    """One dynamic object: its scene entry, pybullet body id, mass and the mesh frame in the body (COM) frame."""

    scene_object: SceneObject
    body: int
    mass: float
    mesh_in_body: np.ndarray  # 4x4: mesh-frame point -> body-frame point (a translation by -COM)

    @property
    def instance_id(self) -> int:
        return self.scene_object.instance_id


class SimWorld:
    """The physics of one trial: supports, objects, gravity, a step counter with a hard budget.

    Args:
        scene: the synthetic scene (world frame, metres, z up).
        time_step: physics step in seconds.
        cache_dir: where collision OBJ files are written (content-addressed, reused); default a temp folder.
        visual: also give bodies visual shapes in their material colour (pybullet's own camera, GIFs).
    """

    def __init__(self, scene: Scene, *, time_step: float = 1.0 / 240.0, cache_dir: str | Path | None = None,
                 visual: bool = False) -> None:
        self.client = bullet_client.BulletClient(connection_mode=pb.DIRECT)
        self.time_step = float(time_step)
        self.base_scene = scene
        self.cache_dir = Path(cache_dir or Path(tempfile.gettempdir()) / "repsam_grasp_collision")
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self.visual = visual
        c = self.client
        c.setGravity(0, 0, -9.81)
        c.setTimeStep(self.time_step)
        c.setPhysicsEngineParameter(numSolverIterations=60, deterministicOverlappingPairs=1)
        self.support_bodies: list[int] = []
        for s in scene.supports:
            if s.name == "wall":
                continue
            self.support_bodies.append(self._static(s.mesh, s.material.albedo))
        self.objects: list[SimObject] = [self._dynamic(o) for o in scene.objects]
        self.by_instance = {o.instance_id: o for o in self.objects}
        self.steps = 0
        self.step_budget: int | None = None
        self._callbacks: list = []

    # -- building ---------------------------------------------------------------------------------------------
    def _obj_file(self, pieces: list[np.ndarray], offset: np.ndarray) -> str:
        h = hashlib.blake2b(digest_size=12)
        for p in pieces:
            h.update(np.ascontiguousarray(p, np.float64).tobytes())
        h.update(np.asarray(offset, np.float64).tobytes())
        path = self.cache_dir / f"{h.hexdigest()}.obj"
        if not path.exists():
            _write_obj(pieces, offset, path)
        return str(path)

    def _visual(self, file: str, rgb) -> int:
        if not self.visual:
            return -1
        srgb = [float(c) ** (1 / 2.2) for c in rgb]
        return self.client.createVisualShape(pb.GEOM_MESH, fileName=file, rgbaColor=[*srgb, 1.0])

    def _static(self, mesh: trimesh.Trimesh, rgb=(0.5, 0.5, 0.5)) -> int:
        parts = mesh.split(only_watertight=False) or [mesh]
        pieces = [np.asarray(p.convex_hull.vertices) for p in parts]
        file = self._obj_file(pieces, np.zeros(3))
        shape = self.client.createCollisionShape(pb.GEOM_MESH, fileName=file)
        body = self.client.createMultiBody(0.0, shape, self._visual(file, rgb), [0, 0, 0], [0, 0, 0, 1])
        self.client.changeDynamics(body, -1, lateralFriction=_SUPPORT_FRICTION, restitution=0.0)
        return body

    def _dynamic(self, o: SceneObject) -> SimObject:
        mass, com = mass_properties(o.mesh, o.material.name)
        pieces = convex_pieces(o.mesh)
        file = self._obj_file(pieces, com)
        shape = self.client.createCollisionShape(pb.GEOM_MESH, fileName=file)
        body_pose = o.pose @ trimesh.transformations.translation_matrix(com)
        pos, quat = matrix_to_pose(body_pose)
        rgb = o.material.tint if o.material.transparent else o.material.albedo
        body = self.client.createMultiBody(mass, shape, self._visual(file, rgb), pos, quat)
        mu = FRICTION.get(o.material.name, 0.6)
        self.client.changeDynamics(body, -1, lateralFriction=mu, spinningFriction=0.002, rollingFriction=0.0005,
                                   restitution=0.0, linearDamping=0.05, angularDamping=0.1)
        return SimObject(o, body, mass, trimesh.transformations.translation_matrix(-com))

    # -- state ------------------------------------------------------------------------------------------------
    def body_pose(self, body: int) -> np.ndarray:
        """4x4 world pose of a body's frame (for objects: the COM frame)."""
        pos, quat = self.client.getBasePositionAndOrientation(body)
        return pose_to_matrix(pos, quat)

    def object_pose(self, instance_id: int) -> np.ndarray:
        """4x4 model-to-world pose of an object's mesh frame, as the renderer wants it."""
        o = self.by_instance[instance_id]
        return self.body_pose(o.body) @ o.mesh_in_body

    def object_position(self, instance_id: int) -> np.ndarray:
        """float64[3] world position of an object's centre of mass (m)."""
        return np.asarray(self.client.getBasePositionAndOrientation(self.by_instance[instance_id].body)[0])

    def scene(self) -> Scene:
        """The synthetic scene with every object at its current simulated pose (objects that fell below the
        floor are left out)."""
        objs = []
        for o in self.objects:
            pose = self.object_pose(o.instance_id)
            if pose[2, 3] > -0.5:
                objs.append(replace(o.scene_object, pose=pose))
        return replace(self.base_scene, objects=objs)

    # -- stepping ---------------------------------------------------------------------------------------------
    def add_step_callback(self, fn) -> None:
        """Call `fn()` after every physics step (contact monitors, recorders)."""
        self._callbacks.append(fn)

    def remove_step_callback(self, fn) -> None:
        self._callbacks.remove(fn)

    def set_budget(self, steps: int | None) -> None:
        """Allow at most `steps` further physics steps (None: unbounded) before `StepLimitReached`."""
        self.step_budget = None if steps is None else self.steps + int(steps)

    def step(self, n: int = 1) -> None:
        """Advance the physics by n steps, raising `StepLimitReached` when the budget is spent."""
        for _ in range(int(n)):
            if self.step_budget is not None and self.steps >= self.step_budget:
                raise StepLimitReached(f"physics step budget exhausted after {self.steps} steps")
            self.client.stepSimulation()
            self.steps += 1
            for fn in self._callbacks:
                fn()

    def settle(self, seconds: float, *, tol: float = 2e-3) -> int:
        """Simulate until the objects rest (all speeds below `tol` m/s) or `seconds` have passed; returns steps."""
        n = max(1, int(round(seconds / self.time_step)))
        done = 0
        for i in range(n):
            self.step()
            done += 1
            if i % 24 == 23 and all(np.linalg.norm(self.client.getBaseVelocity(o.body)[0]) < tol for o in self.objects):
                break
        return done

    def close(self) -> None:
        """Disconnect the physics client."""
        try:
            self.client.disconnect()
        except Exception:
            pass

    def __enter__(self) -> "SimWorld":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
