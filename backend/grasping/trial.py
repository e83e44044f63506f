"""One grasp trial: render -> prompt -> mask -> plan -> execute -> outcome, with up to `max_regrasps` retries.

`prepare_trial(scenario, seed, trial, cfg)` fixes everything that is not the model: the scene (objects, supports,
lights), the camera, the target and the first rendered view, all drawn from `trial_seed(scenario, seed, trial)`.
`run_trial(prepared, segmenter, model=...)` then runs one model on a fresh simulator of that scene, so every
model starts from the same physics state and sees the same first image; a trial is deterministic for a given
(scenario, seed, trial index, model).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from backend.data.frame import RGBDFrame
from backend.data.synthetic.builder import build_scene
from backend.data.synthetic.raycast import Raycaster
from backend.data.synthetic.render import pixel_rays
from backend.data.synthetic.scene import Scene
from backend.data.synthetic.sensor import Camera, SensorConfig
from backend.errors import ConfigError
from backend.grasping.camera import trial_camera, world_points
from backend.grasping.config import TrialConfig
from backend.grasping.execution import execute_grasp, retreat
from backend.grasping.planner import PlannerConfig, plan_grasp, silhouette_proxy
from backend.grasping.render_bridge import render_view, sensor_config
from backend.grasping.robot import Robot, make_robot
from backend.grasping.scenarios import scenario_domain, trial_seed
from backend.grasping.scene import SimWorld, StepLimitReached
from backend.grasping.segmenters import Segmenter, interior_point, mask_iou

__all__ = ["PreparedTrial", "TrialResult", "prepare_trial", "prepare_scene", "run_trial", "support_height", "OUTCOME_FIELDS"]

OUTCOME_FIELDS = ("success", "collision", "slip", "regrasps", "failure", "iou", "attempts_outcomes")


@dataclass
class PreparedTrial:
    """Everything of a trial that does not depend on the model."""

    scenario: str
    seed: int
    trial: int
    config: TrialConfig
    scene: Scene  # as generated (before settling)
    camera: Camera
    sensor: SensorConfig
    support_z: float  # height of the surface the objects rest on (m)
    target: int  # instance id of the object to grasp (0: no usable target in this scene)
    frame: RGBDFrame  # the first view, rendered after settling
    settled: dict[int, np.ndarray]  # instance id -> 4x4 pose after settling (to check the replay)
    entropy: list[int]
    target_info: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)  # physics_s (build + settle), render_s (first view)

    def rng(self, *tag: int) -> np.random.Generator:
        """An independent generator for one purpose of this trial (same for every model)."""
        return np.random.default_rng([*self.entropy, *tag])


@dataclass
class TrialResult:
    """The record of one (model, scenario, seed, trial): one JSON line of trials.jsonl."""

    model: str
    scenario: str
    seed: int
    trial: int
    success: bool
    collision: bool  # the robot touched a non-target object during approach / closing (any attempt)
    slip: bool  # the target drifted > slip_threshold in the hand during lift / hold (any attempt)
    regrasps: int  # attempts after the first
    failure: str  # "" on success, else why the last attempt failed
    iou: float  # mask IoU of the model on the first view (NaN when there was no target)
    planning_s: float  # planner wall time, all attempts (s)
    execution_s: float  # physics wall time, all attempts (s)
    render_s: float  # rendering wall time (s; the first view is shared between models, not counted)
    segmentation_s: float  # model wall time (s)
    steps: int  # physics steps, all attempts
    target: dict[str, Any]
    attempts: list[dict[str, Any]]
    grasp_offset_m: float = float("nan")  # first grasp's distance from the target's true centroid (m)
    finger_on_target: float = float("nan")  # first grasp's share of finger contacts on the target (0..1)

    @property
    def attempts_outcomes(self) -> list[str]:
        return [a["outcome"] for a in self.attempts]

    def outcome(self) -> dict[str, Any]:
        """The timing-free part of the record (what must be identical when a trial is rerun)."""
        return {k: getattr(self, k) for k in OUTCOME_FIELDS}

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("iou", "grasp_offset_m", "finger_on_target"):
            v = getattr(self, k)
            d[k] = None if not np.isfinite(v) else round(float(v), 6)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrialResult":
        d = dict(d)
        for k in ("iou", "grasp_offset_m", "finger_on_target"):
            d[k] = float("nan") if d.get(k) is None else float(d[k])
        return cls(**d)


def support_height(scene: Scene) -> float:
    """Height (m) of the support surface under the workspace centre: a ray straight down onto the supports."""
    rc = Raycaster([s.mesh for s in scene.supports if s.name != "wall"])
    origin = np.array([[scene.target[0], scene.target[1], 5.0]])
    hit = rc.cast(origin, np.array([[0.0, 0.0, -1.0]]))
    return float(5.0 - hit.t[0]) if np.isfinite(hit.t[0]) else 0.0


def _min_width(mesh_vertices: np.ndarray) -> float:
    """Smallest horizontal caliper width (m) of points float[N, 3] (over 36 directions)."""
    xy = mesh_vertices[:, :2]
    ang = np.linspace(0, np.pi, 36, endpoint=False)
    proj = xy @ np.stack([np.cos(ang), np.sin(ang)])
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


def _home(support_z: float, scene: Scene) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = np.array([[-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])  # hand z down, fingers close along world y
    m[:3, 3] = [scene.target[0] - 0.1, scene.target[1], support_z + 0.45]
    return m


def _build(prep_scene: Scene, support_z: float, cfg: TrialConfig, *, visual: bool = False
           ) -> tuple[SimWorld, Robot, np.ndarray]:
    world = SimWorld(prep_scene, time_step=cfg.time_step, visual=visual)
    home = _home(support_z, prep_scene)
    base = np.array([prep_scene.target[0] - 0.5, prep_scene.target[1], support_z])
    robot = make_robot(cfg.robot, world, base=base, home=home, finger_friction=cfg.finger_friction)
    world.set_budget(int(cfg.settle_s * 3 / cfg.time_step) + 10)
    world.settle(cfg.settle_s * 3)
    world.set_budget(None)
    return world, robot, home


def prepare_trial(scenario: str, seed: int, trial: int, cfg: TrialConfig | None = None) -> PreparedTrial:
    """Build the scenario's scene for (seed, trial), pose the camera, settle, render the first view, pick the
    target: everything `run_trial` needs apart from the model (see `prepare_scene`).

    Raises:
        ConfigError: unknown scenario or a negative seed / trial index.
    """
    cfg = cfg or TrialConfig()
    if trial < 0 or seed < 0:
        raise ConfigError(f"seed and trial index must be >= 0, got seed={seed}, trial={trial}")
    domain = scenario_domain(scenario)
    entropy = trial_seed(scenario, seed, trial)
    rng = np.random.default_rng(entropy)
    scene = build_scene(domain, rng)
    camera = trial_camera(domain, scene, rng, width=cfg.image_width, height=cfg.image_height)
    sensor = sensor_config(domain.sensor, noise=cfg.sensor_noise)
    return prepare_scene(scene, camera, sensor, cfg, entropy=entropy, scenario=scenario, seed=seed, trial=trial)


def prepare_scene(scene: Scene, camera: Camera, sensor: SensorConfig, cfg: TrialConfig, *, entropy: list[int],
                  scenario: str = "custom", seed: int = 0, trial: int = 0, target: int | None = None) -> PreparedTrial:
    """Settle any synthetic scene in the simulator, render the first view and pick the target.

    Args:
        scene, camera, sensor: what to simulate and how it is seen.
        cfg: trial settings. entropy: seeds every random choice that follows (noise, target, planner).
        target: the instance to grasp; None draws it uniformly among objects that show enough pixels, are not
            mostly occluded and fit between the open fingers in some direction (the same for every model).
    """
    support_z = support_height(scene)
    t0 = time.perf_counter()
    world, _, _ = _build(scene, support_z, cfg)
    t1 = time.perf_counter()
    try:
        settled = {o.instance_id: world.object_pose(o.instance_id) for o in world.objects}
        frame = render_view(world, camera, sensor, np.random.default_rng([*entropy, 1000]), full_masks=True)
        now = world.scene()
    finally:
        world.close()
    timings = {"physics_s": t1 - t0, "render_s": time.perf_counter() - t1}
    if target is None:
        min_px = cfg.min_target_pixels * cfg.image_width * cfg.image_height / (640 * 480)
        cands = []
        for o in now.objects:
            vis = int((frame.instances == o.instance_id).sum())
            full = int(frame.meta["full_masks"][o.instance_id].sum())
            if vis >= min_px and full > 0 and vis / full >= cfg.min_visible_fraction \
                    and settled[o.instance_id][2, 3] > support_z - 0.05 and _min_width(o.world_mesh().vertices) <= 0.07:
                cands.append(o.instance_id)
        target_rng = np.random.default_rng([*entropy, 2000])
        target = cands[int(target_rng.integers(len(cands)))] if cands else 0
    obj = next((o for o in scene.objects if o.instance_id == target), None)
    if target and obj is None:
        raise ConfigError(f"target instance {target} is not in the scene (ids: {[o.instance_id for o in scene.objects]})")
    info = {} if obj is None else {"instance": obj.instance_id, "family": obj.family, "material": obj.material.name,
                                   "transparent": obj.material.transparent}
    frame.meta.pop("full_masks", None)
    return PreparedTrial(scenario, int(seed), int(trial), cfg, scene, camera, sensor, support_z, int(target or 0),
                         frame, settled, list(entropy), info, timings)


def run_trial(prep: PreparedTrial, segmenter: Segmenter, *, model: str, planner: PlannerConfig | None = None,
              on_world: Callable[[SimWorld, Robot], None] | None = None, visual: bool = False) -> TrialResult:
    """Run one model on a prepared trial in a fresh simulator.

    Args:
        prep: from `prepare_trial`.
        segmenter: (frame, (x, y)) -> bool[H, W] mask.
        model: the row name recorded with the result.
        planner: planner settings (default: `PlannerConfig(n_candidates=cfg.planner_candidates)`).
        on_world: called with the fresh world and robot before the first attempt (recorders add step callbacks).
        visual: give the bodies visual shapes (for pybullet's own camera; no effect on the outcome).
    """
    cfg = prep.config
    pcfg = planner or PlannerConfig(n_candidates=cfg.planner_candidates)
    attempts: list[dict[str, Any]] = []
    t_plan = t_exec = t_render = t_seg = 0.0
    steps = 0
    success = collision = slip = False
    first_iou = first_offset = first_share = float("nan")
    if prep.target == 0:
        return TrialResult(model, prep.scenario, prep.seed, prep.trial, False, False, False, 0, "no_target",
                           first_iou, 0.0, 0.0, 0.0, 0.0, 0, {}, [])
    t0 = time.perf_counter()
    world, robot, home = _build(prep.scene, prep.support_z, cfg, visual=visual)
    t_exec += time.perf_counter() - t0
    if on_world is not None:
        on_world(world, robot)
    try:
        replay_ok = all(np.allclose(world.object_pose(i), p, atol=1e-6) for i, p in prep.settled.items())
        for attempt in range(cfg.max_regrasps + 1):
            rec: dict[str, Any] = {"attempt": attempt}
            attempts.append(rec)
            t0 = time.perf_counter()
            if attempt == 0 and replay_ok:
                frame = prep.frame
            else:
                frame = render_view(world, prep.camera, prep.sensor, prep.rng(1000 + attempt))
                t_render += time.perf_counter() - t0
            gt = frame.instances == prep.target
            if gt.sum() < 20:
                rec["outcome"] = "target_lost"
                break
            point = interior_point(gt)
            t0 = time.perf_counter()
            mask = np.asarray(segmenter(frame, point), bool)
            t_seg += time.perf_counter() - t0
            if mask.shape != gt.shape:
                raise ValueError(f"segmenter {model!r} returned a mask of shape {mask.shape} for a "
                                 f"{gt.shape[1]}x{gt.shape[0]} image")
            iou = mask_iou(mask, gt)
            rec.update(point=[point[0], point[1]], iou=round(iou, 6), mask_pixels=int(mask.sum()))
            if attempt == 0:
                first_iou = iou
            t0 = time.perf_counter()
            obj, _ = world_points(frame, prep.camera.pose, mask)
            others, _ = world_points(frame, prep.camera.pose, ~mask)
            view_point = prep.camera.pose[:3, 3]
            if int(np.sum(obj[:, 2] > prep.support_z + 0.004)) < pcfg.min_points and mask.sum() >= 10:
                # Depth lost on the object (transparent): plan on the mask's silhouette instead.
                _, dirs = pixel_rays(prep.camera)
                proxy = silhouette_proxy(view_point, dirs[mask.reshape(-1)], support_z=prep.support_z)
                rec["silhouette"] = proxy is not None
                obj = proxy if proxy is not None else obj
            grasp = plan_grasp(obj, others, support_z=prep.support_z, view_point=view_point,
                               rng=prep.rng(3000 + attempt), config=pcfg)
            t_plan += time.perf_counter() - t0
            if grasp is None:
                rec["outcome"] = "no_grasp"
                continue
            rec["grasp"] = grasp.to_dict()
            offset = float(np.linalg.norm(np.asarray(grasp.position) - world.object_position(prep.target)))
            rec["grasp_offset_m"] = round(offset, 5)
            if attempt == 0:
                first_offset = offset
            t0 = time.perf_counter()
            world.set_budget(cfg.max_steps)
            try:
                ex = execute_grasp(world, robot, grasp, prep.target, cfg)
                rec.update(ex.to_dict())
                if attempt == 0:
                    first_share = ex.finger_on_target
                collision |= ex.collision
                slip |= ex.slip
                if ex.outcome == "success":
                    success = True
                    break
                if attempt < cfg.max_regrasps:
                    retreat(world, robot, home)
            except StepLimitReached:
                rec["outcome"] = "step_limit"
                break
            finally:
                world.set_budget(None)
                t_exec += time.perf_counter() - t0
    finally:
        steps = world.steps
        world.close()
    failure = "" if success else attempts[-1].get("outcome", "unknown")
    return TrialResult(model, prep.scenario, prep.seed, prep.trial, success, collision, slip, len(attempts) - 1,
                       failure, first_iou, t_plan, t_exec, t_render, t_seg, steps, dict(prep.target_info), attempts,
                       first_offset, first_share)


