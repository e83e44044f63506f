"""The one grasp planner every model shares: antipodal parallel-jaw candidates on the masked point cloud,
scored for width and approach, with a top-down PCA fallback.

Pure maths (numpy + scipy's KD-tree); no simulator, no IO. World frame: metres, z up. A grasp is a frame
whose columns are (x: along the finger pads' width, y: the closing axis, z: the approach direction, pointing
from the hand into the object) placed at the point midway between the finger pads.

What the planner sees: `object_points`, the back-projected pixels inside the model's mask (so a bad mask gives
a bad object), and `scene_points`, every pixel with depth, the ones outside the mask standing for obstacles the
fingers must not hit. The support surface height is workspace knowledge, the same for every model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from backend.config_json import JsonConfig, require, require_int, require_number

__all__ = ["GripperGeometry", "Grasp", "PlannerConfig", "estimate_normals", "plan_grasp", "silhouette_proxy"]


@dataclass(frozen=True)
class GripperGeometry:
    """The Franka hand's parallel jaw, as the planner models it (metres, hand frame: z = approach)."""

    max_width: float = 0.08  # full opening between the pads
    pad_width: float = 0.021  # pad extent along the grasp x axis
    finger_thickness: float = 0.02  # finger extent along the closing axis, outside the pads
    pad_half_length: float = 0.009  # from the pad centre to the fingertip along the approach
    finger_length: float = 0.045  # fingertip to the palm along the approach
    palm_half_width: float = 0.105  # palm half-extent along the closing axis
    palm_half_depth: float = 0.032  # palm half-extent along the grasp x axis
    hand_to_grasp: float = 0.103  # from the hand frame origin to the pad centre along the approach

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            if not getattr(self, name) > 0:
                raise ValueError(f"GripperGeometry.{name} must be > 0 metres, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class PlannerConfig(JsonConfig):
    """Scoring and sampling of the planner."""

    n_candidates: int = 400  # (centre, approach, closing axis) candidates evaluated
    n_angles: int = 8  # uniform closing-axis angles tried besides the ones from surface normals
    clearance: float = 0.008  # free space wanted between pad and object on each side when open (m)
    max_depth: float = 0.03  # deepest the pad centre goes below the object's top along the approach (m)
    table_clearance: float = 0.006  # lowest the fingertips may go above the support surface (m)
    min_points: int = 25  # fewer valid masked points than this: no grasp found
    max_tilt_deg: float = 35.0  # approaches tilted from vertical by more than this are not tried
    w_antipodal: float = 1.0  # weight of how square the contact faces are to the closing axis
    w_width: float = 0.6  # weight of the opening margin left around the object (full at >= 2.5 cm)
    w_approach: float = 0.6  # weight of how vertical the approach is
    w_center: float = 0.5  # weight of how close the grasp is to the object's centroid
    max_points: int = 2500  # masked points kept (random subsample) for speed
    max_off_center: float = 0.6  # pads further from the object's middle than this fraction of its half-length: no

    def __post_init__(self) -> None:
        c = "PlannerConfig"
        for name in ("n_candidates", "n_angles", "min_points", "max_points"):
            require_int(getattr(self, name), c, name, lo=1, hi=10**7)
        for name in ("clearance", "max_depth", "table_clearance", "max_tilt_deg", "max_off_center"):
            v = getattr(self, name)
            require(isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v < float("inf"), c, name,
                    f"must be a number > 0, got {v!r}")
        for name in ("w_antipodal", "w_width", "w_approach", "w_center"):
            require_number(getattr(self, name), c, name, lo=0.0, hi=1e6)


@dataclass(frozen=True)
class Grasp:
    """A planned parallel-jaw grasp.

    Args:
        position: float64[3] world point midway between the pads (m).
        rotation: float64[3, 3] world-from-grasp rotation, columns (pad x, closing axis y, approach z).
        width: float object width between the pads along the closing axis (m).
        score: higher is better (comparable within one plan only).
        method: "antipodal" or "pca" (the fallback).
        obstacle_points: scene points (outside the mask) that the open fingers or palm would touch.
    """

    position: np.ndarray
    rotation: np.ndarray
    width: float
    score: float
    method: str
    obstacle_points: int = 0
    info: dict = field(default_factory=dict)

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, 2]

    @property
    def closing_axis(self) -> np.ndarray:
        return self.rotation[:, 1]

    def to_dict(self) -> dict:
        return {"position": np.round(self.position, 5).tolist(), "rotation": np.round(self.rotation, 5).tolist(),
                "width": round(float(self.width), 5), "score": round(float(self.score), 5), "method": self.method,
                "obstacle_points": int(self.obstacle_points)}


def estimate_normals(points: np.ndarray, view_point: np.ndarray, *, k: int = 10) -> np.ndarray:
    """Unit surface normals float64[N, 3] of points float[N, 3] (PCA of the k nearest neighbours), oriented
    towards `view_point` float[3] (the camera centre, same frame)."""
    n = len(points)
    if n < 3:
        return np.tile([0.0, 0.0, 1.0], (n, 1))
    k = min(k, n)
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    normals = vecs[:, :, 0]
    flip = np.einsum("ij,ij->i", normals, np.asarray(view_point)[None] - points) < 0
    normals[flip] *= -1
    return normals


def _frame(approach: np.ndarray, closing: np.ndarray) -> np.ndarray | None:
    """Right-handed rotation with z = approach and y = closing made orthogonal to it; None if parallel."""
    a = approach / np.linalg.norm(approach)
    c = closing - np.dot(closing, a) * a
    nc = np.linalg.norm(c)
    if nc < 1e-6:
        return None
    c /= nc
    return np.stack([np.cross(c, a), c, a], axis=1)


def _evaluate(center, rot, obj, obj_n, obstacles, support_z, centroid, extent, g: GripperGeometry,
              cfg: PlannerConfig):
    """Score one candidate frame; returns (score, Grasp) or None when it is infeasible or collides."""
    q = (obj - center) @ rot  # object points in the grasp frame
    slab = np.abs(q[:, 0]) < g.pad_width / 2
    if slab.sum() < 5:
        return None
    qs = q[slab]
    top = float(qs[:, 2].min())  # nearest object surface along the approach
    s_lo, s_hi = np.percentile(qs[:, 1], [1.0, 99.0])
    width = float(s_hi - s_lo)
    if width + 2 * cfg.clearance > g.max_width or width < 0.004:
        return None
    a = rot[:, 2]
    # How deep the object reaches along the approach: its lowest seen point, or the support plane if nearer.
    bottom = float(np.percentile(qs[:, 2], 98))
    if a[2] < -1e-3:
        bottom = max(bottom, (support_z - center[2]) / a[2])
    depth = float(np.clip(0.5 * (bottom - top), 0.004, cfg.max_depth))
    mid = 0.5 * (s_lo + s_hi)
    grasp_q = np.array([0.0, mid, top + depth])
    position = center + rot @ grasp_q
    # The fingertips must stay above the support surface.
    tip = position + a * g.pad_half_length
    half_open = min(width / 2 + cfg.clearance, g.max_width / 2)
    for side in (-1.0, 1.0):
        corner = tip + rot[:, 1] * side * (half_open + g.finger_thickness)
        if min(tip[2], corner[2]) < support_z + cfg.table_clearance:
            return None
    # Obstacles inside the open fingers or the palm.
    n_hit = 0
    if len(obstacles):
        o = (obstacles - position) @ rot
        in_x = np.abs(o[:, 0]) < g.pad_width / 2 + 0.003
        along = (o[:, 2] < g.pad_half_length) & (o[:, 2] > -(g.finger_length + g.pad_half_length))
        in_finger = (np.abs(o[:, 1]) > half_open - 0.002) & (np.abs(o[:, 1]) < half_open + g.finger_thickness)
        palm = (o[:, 2] <= -(g.finger_length - g.pad_half_length)) & (o[:, 2] > -(g.finger_length + 0.06)) \
            & (np.abs(o[:, 1]) < g.palm_half_width) & (np.abs(o[:, 0]) < g.palm_half_depth)
        n_hit = int(np.sum((in_x & along & in_finger) | palm))
        if n_hit > 3:
            return None
    # Antipodal quality: contact faces near both jaw ends should face along the closing axis.
    near = slab & (np.abs(q[:, 2] - grasp_q[2]) < max(depth, 0.01) + 0.01)
    sn = obj_n[near] @ rot[:, 1]
    sq = q[near, 1]
    faces = []
    for end in (s_lo, s_hi):
        sel = np.abs(sq - end) < 0.006
        if sel.any():
            faces.append(float(np.mean(np.abs(sn[sel]))))
    antipodal = float(np.mean(faces)) if faces else 0.0
    if len(faces) == 2:
        antipodal = min(1.0, antipodal + 0.1)
    cos_max = np.cos(np.radians(cfg.max_tilt_deg))
    approach = float(np.clip((-a[2] - cos_max) / (1.0 - cos_max), 0.0, 1.0))  # 1 straight down, 0 at max tilt
    # Off-centre along the pads: a jaw across a corner holds a sliver of the object.
    x_lo, x_hi = np.percentile(q[:, 0], [2.0, 98.0])
    off_x = abs(0.5 * (x_lo + x_hi)) / max(0.5 * (x_hi - x_lo), 0.01)
    if off_x > cfg.max_off_center:
        return None
    offc = float(np.linalg.norm((position - centroid)[:2]) / max(extent, 0.02))
    margin = float(np.clip((g.max_width - width - 2 * cfg.clearance) / 0.025, 0.0, 1.0))  # saturates at 2.5 cm
    score = (cfg.w_antipodal * antipodal + cfg.w_width * margin + cfg.w_approach * approach
             - cfg.w_center * (min(offc, 2.0) + min(off_x, 2.0)))
    return score, Grasp(position, rot, width, score, "antipodal", n_hit,
                        {"antipodal": round(antipodal, 4), "approach": round(approach, 4)})


def _pca_fallback(obj, obstacles, support_z, g: GripperGeometry, cfg: PlannerConfig) -> Grasp | None:
    """Top-down grasp at the centroid, closing along the minor axis of the points' horizontal spread."""
    xy = obj[:, :2] - obj[:, :2].mean(axis=0)
    _, vecs = np.linalg.eigh(xy.T @ xy)
    minor = np.array([vecs[0, 0], vecs[1, 0], 0.0])
    rot = _frame(np.array([0.0, 0.0, -1.0]), minor)
    s = xy @ vecs[:, 0]
    lo, hi = np.percentile(s, [2.0, 98.0])
    width = float(hi - lo)
    if width + 2 * cfg.clearance > g.max_width:
        return None
    top = float(np.percentile(obj[:, 2], 98))
    z = max(top - min(cfg.max_depth, 0.5 * (top - support_z)), support_z + cfg.table_clearance + g.pad_half_length)
    center = np.array([*(obj[:, :2].mean(axis=0) + vecs[:, 0] * 0.5 * (lo + hi)), z])
    n_hit = 0
    if len(obstacles):
        o = (obstacles - center) @ rot
        n_hit = int(np.sum((np.abs(o[:, 0]) < g.pad_width / 2) & (o[:, 2] < g.pad_half_length)
                           & (np.abs(o[:, 1]) > width / 2) & (np.abs(o[:, 1]) < width / 2 + cfg.clearance + g.finger_thickness)))
    return Grasp(center, rot, width, 0.0, "pca", n_hit, {})


def plan_grasp(object_points: np.ndarray, scene_points: np.ndarray, *, support_z: float, view_point: np.ndarray,
               rng: np.random.Generator, gripper: GripperGeometry | None = None,
               config: PlannerConfig | None = None) -> Grasp | None:
    """Plan one parallel-jaw grasp of the masked object.

    Args:
        object_points: float[N, 3] world points inside the mask (metres); support points are dropped here.
        scene_points: float[M, 3] every world point of the view; those not in `object_points` are obstacles.
            Pass them already without the object's points (see `trial.split_points`).
        support_z: height of the support surface (table top, bin floor) in metres.
        view_point: float[3] camera centre (orients normals).
        rng: subsampling and candidate sampling (seed it per trial: same view and mask -> same grasp).
        gripper, config: the hand's geometry and the planner's scoring.

    Returns:
        The best feasible antipodal grasp; else the PCA fallback if its width fits; else None ("no grasp found").
    """
    g = gripper or GripperGeometry()
    cfg = config or PlannerConfig()
    obj = np.asarray(object_points, np.float64).reshape(-1, 3)
    obj = obj[np.isfinite(obj).all(axis=1) & (obj[:, 2] > support_z + 0.004)]
    if len(obj) < cfg.min_points:
        return None
    if len(obj) > cfg.max_points:
        obj = obj[np.sort(rng.choice(len(obj), cfg.max_points, replace=False))]
    obstacles = np.asarray(scene_points, np.float64).reshape(-1, 3)
    obstacles = obstacles[np.isfinite(obstacles).all(axis=1) & (obstacles[:, 2] > support_z + 0.008)]
    normals = estimate_normals(obj, view_point)
    centroid = obj.mean(axis=0)
    extent = float(np.linalg.norm(obj[:, :2].max(axis=0) - obj[:, :2].min(axis=0))) / 2
    down = np.array([0.0, 0.0, -1.0])
    max_tilt = np.cos(np.radians(cfg.max_tilt_deg))
    n_seeds = max(1, cfg.n_candidates // (cfg.n_angles // 2 + 1))  # each seed tries ~n_angles/2 + 1 frames
    seeds = rng.choice(len(obj), n_seeds, replace=len(obj) < n_seeds)
    seeds[0] = int(np.argmin(np.linalg.norm(obj[:, :2] - centroid[:2], axis=1)))  # always try the middle
    angles = np.arange(cfg.n_angles) * np.pi / cfg.n_angles
    best: tuple[float, Grasp] | None = None
    for k, i in enumerate(seeds):
        p, n = obj[i], normals[i]
        # Approach: straight down, or against an upward-facing normal if it is not too tilted.
        approaches = [down]
        if max_tilt < n[2] < np.cos(np.radians(10.0)):  # a face tilted 10..max_tilt degrees
            approaches.append(-n)
        closings = [np.array([np.cos(t), np.sin(t), 0.0]) for t in angles[(k % 2)::2]]
        horiz = np.array([n[0], n[1], 0.0])
        if np.linalg.norm(horiz) > 0.3:
            closings.insert(0, horiz)
        for a in approaches:
            for c in closings:
                rot = _frame(a, c)
                if rot is None:
                    continue
                r = _evaluate(p, rot, obj, normals, obstacles, support_z, centroid, extent, g, cfg)
                if r is not None and (best is None or r[0] > best[0]):
                    best = r
    if best is not None:
        return best[1]
    return _pca_fallback(obj, obstacles, support_z, g, cfg)


def silhouette_proxy(origin: np.ndarray, dirs: np.ndarray, *, support_z: float, n: int = 600,
                     min_height: float = 0.02, max_height: float = 0.3) -> np.ndarray | None:
    """Stand-in points for an object whose depth the sensor lost (glass, clear plastic): an upright cylinder
    fitted to the mask's silhouette cast onto the support plane.

    The rays of the masked pixels hit the support plane in a footprint stretched away from the camera by the
    object's height: its width across the view is the object's width, its near edge the object's front, and the
    extra length gives the height. So the quality of the mask directly shapes the grasp.

    Args:
        origin: float[3] camera centre (world, m). dirs: float[N, 3] world directions of the masked pixels' rays.
        support_z: support height (m). n: points generated.

    Returns:
        float64[n, 3] points on the cylinder's top and side (world), or None when the rays miss the plane.
    """
    o = np.asarray(origin, np.float64)
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    d = d[d[:, 2] < -1e-6]
    if len(d) < 10 or o[2] <= support_z:
        return None
    t = (support_z - o[2]) / d[:, 2]
    foot = o[:2] + d[:, :2] * t[:, None]
    view = foot.mean(axis=0) - o[:2]
    dist = float(np.linalg.norm(view))
    if dist < 1e-6:
        view, dist = np.array([1.0, 0.0]), 1e-6
    view /= np.linalg.norm(view)
    side = np.array([-view[1], view[0]])
    s, u = (foot - o[:2]) @ view, (foot - o[:2]) @ side
    u_lo, u_hi = np.percentile(u, [2.0, 98.0])
    s_lo, s_hi = np.percentile(s, [2.0, 98.0])
    width = float(u_hi - u_lo)
    if width <= 0:
        return None
    radius = width / 2
    centre_s = s_lo + radius
    tan_el = (o[2] - support_z) / max(centre_s, 1e-3)
    height = float(np.clip((s_hi - s_lo - width) * tan_el, min_height, max_height))
    centre = o[:2] + view * centre_s + side * 0.5 * (u_lo + u_hi)
    k = np.arange(n)
    ang = k * 2.399963  # golden-angle spiral: even coverage, no randomness
    top = k % 3 == 0
    r = np.where(top, radius * np.sqrt((k % 97) / 97.0), radius)
    z = np.where(top, support_z + height, support_z + height * ((k * 0.618034) % 1.0))
    return np.c_[centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang), z]
