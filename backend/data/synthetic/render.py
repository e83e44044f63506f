"""Render a `Scene` from a `Camera` into an `RGBDFrame` with open3d's CPU raycaster.

Per pixel: one primary ray (depth, instance, class, normal), one shadow ray per light, one ray from the
stereo emitter for the stereo shadow, and for transparent surfaces a refracted ray (RGB) and a straight ray
through them (the depth a real sensor reads behind glass), both cast against the opaque geometry only.

Ground truth in `frame.meta`: `depth_gt` (float32[H, W] metres, the true surface of every object, transparent
ones included: ClearGrasp's "opaque depth"), `normals` (float32[H, W, 3], camera frame), `transparent_mask`
(bool[H, W]), `camera_pose` (4x4 camera-to-world), `objects` (id, family, class, pose, material), and with
`full_masks=True` also `full_masks` ({instance_id: bool[H, W]}, the unoccluded silhouette, BOP's `mask/`).
"""

from __future__ import annotations

import weakref
from functools import lru_cache

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from backend.data.frame import CameraIntrinsics, RGBDFrame
from backend.data.synthetic import sensor as sn
from backend.data.synthetic.raycast import Raycaster
from backend.data.synthetic.scene import Scene
from backend.data.synthetic.shading import albedo_at, environment, fresnel_schlick, refract, shade, to_srgb8

__all__ = ["SceneRaycaster", "render", "pixel_rays", "corner_normals"]

_EPS = 1e-4
_SMOOTH_ANGLE = np.radians(20)  # trimesh's smooth_shade crease angle
_CORNER_CACHE: dict[int, tuple[weakref.ref, int, np.ndarray]] = {}


def _smooth_corner_normals(mesh) -> np.ndarray:
    """Per-corner unit normals float32[F, 3, 3] of `mesh` as `mesh.smooth_shaded.vertex_normals` would give them
    (faces split into smooth patches at creases > 20 degrees, big flat facets kept flat, angle-weighted vertex
    normals per patch), in the original face order, without building the split mesh."""
    faces = np.asarray(mesh.faces, np.int64)
    nf, nv = len(faces), len(mesh.vertices)
    fn = np.asarray(mesh.face_normals, np.float64)
    label = np.arange(nf)
    adj = mesh.face_adjacency
    if len(adj):
        adj = adj[mesh.face_adjacency_angles < _SMOOTH_ANGLE]
        areas = np.asarray(mesh.area_faces)
        min_area = float(areas.sum()) / 10.0
        facets = [f for f in mesh.facets if float(areas[f].sum()) > min_area]
        if facets:
            free = np.ones(nf, bool)
            free[np.concatenate(facets)] = False
            adj = adj[free[adj].all(axis=1)]
        graph = coo_matrix((np.ones(len(adj), np.int8), (adj[:, 0], adj[:, 1])), shape=(nf, nf))
        _, label = connected_components(graph, directed=False)
        for k, f in enumerate(facets):
            label[f] = nf + k
    key = (label[:, None] * nv + faces).ravel()  # one smooth vertex per (patch, vertex)
    uniq, inv = np.unique(key, return_inverse=True)
    ang = np.asarray(mesh.face_angles, np.float64)
    ok = np.einsum("ij,ij->i", fn, fn) > 0.5
    w = np.where(ok[:, None], ang, 0.0)
    if not ang[ok].all():  # thin faces with all-zero angles: equal weights where nothing else counts
        tot = np.bincount(inv, weights=w.ravel(), minlength=len(uniq))
        w = np.where(ok[:, None] & (tot[inv].reshape(-1, 3) <= 0), 1.0, w)
    acc = np.empty((len(uniq), 3))
    for c in range(3):
        acc[:, c] = np.bincount(inv, weights=(w * fn[:, None, c]).ravel(), minlength=len(uniq))
    acc /= np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-12)
    return acc[inv].reshape(nf, 3, 3).astype(np.float32)


def corner_normals(mesh) -> np.ndarray:
    """`_smooth_corner_normals(mesh)`, cached per mesh object (and its content hash): objects shown in several
    frames, scene subsets and library models are computed once."""
    key, h = id(mesh), hash(mesh)
    hit = _CORNER_CACHE.get(key)
    if hit is not None and hit[0]() is mesh and hit[1] == h:
        return hit[2]
    cn = _smooth_corner_normals(mesh)
    cn.setflags(write=False)
    if len(_CORNER_CACHE) > 512:
        for k in [k for k, v in _CORNER_CACHE.items() if v[0]() is None] or list(_CORNER_CACHE)[:256]:
            _CORNER_CACHE.pop(k, None)
    _CORNER_CACHE[key] = (weakref.ref(mesh), h, cn)
    return cn


class SceneRaycaster:
    """The acceleration structures of one scene, built once and reused for every camera that views it."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.n_supports = len(scene.supports)
        geometry, corners = [], []
        for s in scene.supports:  # supports are boxes: flat faces, no interpolation
            fn = np.asarray(s.mesh.face_normals, np.float32)
            geometry.append((np.asarray(s.mesh.vertices, np.float32), np.asarray(s.mesh.faces)))
            corners.append(np.repeat(fn[:, None, :], 3, axis=1))
        for o in scene.objects:
            r, t = np.asarray(o.pose[:3, :3], np.float64), np.asarray(o.pose[:3, 3], np.float64)
            geometry.append(((np.asarray(o.mesh.vertices) @ r.T + t).astype(np.float32), np.asarray(o.mesh.faces)))
            cn = corner_normals(o.mesh)
            corners.append(_xform(cn.reshape(-1, 3), r).reshape(-1, 3, 3))
        self.geometry = geometry  # world (vertices float32[V, 3], faces[F, 3]) per support, then per object
        self.materials = [s.material for s in scene.supports] + [o.material for o in scene.objects]
        self.instance = np.array([0] * self.n_supports + [o.instance_id for o in scene.objects] + [0], np.int32)  # -1 -> bg
        self.cls = np.array([0] * self.n_supports + [o.class_id for o in scene.objects] + [0], np.int32)
        self.world_to_local = [None] * self.n_supports + [np.linalg.inv(o.pose).astype(np.float32) for o in scene.objects]
        self.transparent = np.array([mat.transparent for mat in self.materials] + [False], bool)
        self.ior = np.array([mat.ior for mat in self.materials] + [1.0], np.float32)
        self.refraction = np.array([mat.refraction_strength for mat in self.materials] + [0.0], np.float32)
        self.tint = np.array([mat.tint for mat in self.materials] + [(1.0, 1.0, 1.0)], np.float32)
        self._offsets = np.cumsum([0] + [len(f) for _, f in geometry])[:-1].astype(np.int64)
        self._corners = np.concatenate(corners) if corners else np.zeros((0, 3, 3), np.float32)
        self.all = Raycaster(geometry)
        opaque = [i for i, t in enumerate(self.transparent[:-1]) if not t]
        self._opaque_index = np.array(opaque + [-1], np.int64)
        self.opaque = Raycaster([geometry[i] for i in opaque]) if len(opaque) < len(geometry) else self.all
        glass = [i for i, t in enumerate(self.transparent[:-1]) if t]
        self.glass = Raycaster([geometry[i] for i in glass]) if glass else None

    def cast(self, origins: np.ndarray, dirs: np.ndarray, *, opaque_only: bool = False):
        """Cast rays; returns (t, geometry index into `self.geometry` (-1 = miss), triangle, uv)."""
        if opaque_only and self.opaque is not self.all:
            h = self.opaque.cast(origins, dirs)
            return h.t, self._opaque_index[h.geometry], h.triangle, h.uv  # index -1 -> -1
        h = self.all.cast(origins, dirs)
        return h.t, h.geometry, h.triangle, h.uv

    def normals(self, geom: np.ndarray, tri: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Interpolated (smooth-shaded, creases kept) unit world normals at hits (geom >= 0), float32[N, 3]."""
        c = self._corners[self._offsets[geom] + tri]
        u, v = uv[:, 0:1], uv[:, 1:2]
        c0 = c[:, 0]
        out = c0 + u * (c[:, 1] - c0) + v * (c[:, 2] - c0)
        return _unit(out)

    def albedo(self, geom: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(albedo float32[N, 3], specular float32[N], shininess float32[N]) at world points on `geom` (>= 0)."""
        alb = np.empty((len(geom), 3), np.float32)
        spec = np.empty(len(geom), np.float32)
        shin = np.empty(len(geom), np.float32)
        for g, sel in _groups(geom):
            w2l = self.world_to_local[g]
            p = points[sel]
            local = p if w2l is None else _xform(p, w2l[:3, :3], w2l[:3, 3])
            mat = self.materials[g]
            alb[sel] = albedo_at(mat, local)
            spec[sel], shin[sel] = mat.specular, mat.shininess
        return alb, spec, shin


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of float32[N, 3] scaled to unit length (zero rows stay ~zero)."""
    n2 = np.einsum("ij,ij->i", v, v)
    v *= (1.0 / np.sqrt(np.maximum(n2, np.float32(1e-18))))[:, None]
    return v


def _xform(p: np.ndarray, r: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """p @ r.T + t for float32[N, 3] points (column-wise: (N, 3) @ (3, 3) BLAS calls are slow here)."""
    r = np.asarray(r, np.float32)
    out = p[:, 0:1] * r[:, 0]
    out += p[:, 1:2] * r[:, 1]
    out += p[:, 2:3] * r[:, 2]
    if t is not None:
        out += np.asarray(t, np.float32)
    return out


def _groups(geom: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(geometry index, indices of the rays that hit it) for every geometry hit (misses, -1, left out)."""
    if len(geom) == 0:
        return []
    small = geom.astype(np.int16) if len(geom) and geom.max() < 32767 else geom
    order = np.argsort(small, kind="stable")  # radix sort for int16
    counts = np.bincount(geom + 1)
    ends = np.cumsum(counts)
    return [(g - 1, order[ends[g] - counts[g]:ends[g]]) for g in np.flatnonzero(counts) if g >= 1]


@lru_cache(maxsize=8)
def _camera_rays(k: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame ray directions (z = 1) of every pixel, float32[H*W, 3], and 1 / their lengths."""
    u, v = np.meshgrid(np.arange(k.width, dtype=np.float32), np.arange(k.height, dtype=np.float32))
    d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    inv = (1.0 / np.sqrt(np.einsum("ij,ij->i", d, d))).astype(np.float32)
    d.setflags(write=False)
    inv.setflags(write=False)
    return d, inv


def pixel_rays(camera: sn.Camera) -> tuple[np.ndarray, np.ndarray]:
    """World ray origin float32[3] and directions float32[H*W, 3] of every pixel (row-major), scaled so that
    the ray parameter t equals planar depth z. (Read-only arrays, cached for the last camera: a fixed camera
    renders several frames.)"""
    key = (camera.intrinsics, camera.pose.tobytes())
    if _LAST_RAYS and _LAST_RAYS[0] == key:
        return _LAST_RAYS[1]
    d_cam, _ = _camera_rays(camera.intrinsics)
    out = (camera.pose[:3, 3].astype(np.float32), _xform(d_cam, camera.pose[:3, :3]))
    for a in out:
        a.setflags(write=False)
    _LAST_RAYS[:] = [key, out]
    return out


_LAST_RAYS: list = []


def _shade_hits(rc: SceneRaycaster, points, normals, view, geom, shadows_on: bool) -> np.ndarray:
    """Linear RGB of opaque hits (with shadow rays towards the key light)."""
    scene = rc.scene
    alb, spec, shin = rc.albedo(geom, points)
    vis = np.ones((len(points), len(scene.lights)), np.float32)
    if shadows_on and len(points):
        for li, light in enumerate(scene.lights[:1]):  # the key light casts shadows; fill lights do not
            pos = np.asarray(light.position, np.float32)
            # Points facing away from the light get nothing from it whatever the shadow: no ray needed.
            lit = np.flatnonzero(np.einsum("ij,ij->i", normals, pos - points) > 0)
            start = points[lit] + normals[lit] * np.float32(2e-3)
            to_l = pos - start
            occ = rc.opaque.occluded(start, to_l)
            vis[lit[occ], li] = 0.0
            if rc.glass is not None:  # glass casts a faint shadow
                free = ~occ
                vis[lit[free][rc.glass.occluded(start[free], to_l[free])], li] = 0.7
    return shade(points, normals, view, alb, spec, shin, scene.lights, vis, ambient=scene.ambient)

def render(
    scene: Scene,
    camera: sn.Camera,
    sensor_cfg: sn.SensorConfig,
    rng: np.random.Generator,
    *,
    raycaster: SceneRaycaster | None = None,
    full_masks: bool = False,
) -> RGBDFrame:
    """Render one RGB-D frame as the camera's sensor would capture it.

    Args:
        scene: geometry, materials and lights (world frame, metres).
        camera: intrinsics + camera-to-world pose (OpenCV axes) + the sensor model (noise coefficients).
        sensor_cfg: which sensor effects to simulate.
        rng: randomness of the sensor (noise, dropout, transparent-depth mode).
        raycaster: a `SceneRaycaster(scene)` to reuse across cameras of the same scene.
        full_masks: also compute every object's unoccluded silhouette (`meta["full_masks"]`).

    Returns:
        RGBDFrame with sensor depth (metres, 0 = missing), instance ids (0 = support / background), class ids,
        and the ground truth listed in the module docstring.
    """
    rc = raycaster or SceneRaycaster(scene)
    k, model = camera.intrinsics, camera.model
    h, w = k.height, k.width
    origin, dirs = pixel_rays(camera)
    t, geom, tri, uv = rc.cast(origin, dirs)
    hit = geom >= 0
    # Per-hit work runs on the compacted hit pixels only (index `hi` into the image).
    hi = np.flatnonzero(hit)
    g = geom[hi]
    th = t[hi]
    depth_gt = np.zeros(h * w, np.float32)
    depth_gt[hi] = th
    inst = rc.instance[geom]
    d_hit = dirs[hi]
    points = d_hit * th[:, None]
    points += origin
    unit = d_hit * _camera_rays(k)[1][hi, None]
    normals = rc.normals(g, tri[hi], uv[hi])
    cos_signed = np.einsum("ij,ij->i", normals, unit)
    back = cos_signed > 0
    normals[back] *= -1  # thin shells and back faces: shade the side the camera sees
    cos_inc = np.abs(cos_signed)
    glass_h = rc.transparent[g]
    glass = np.zeros(h * w, bool)
    glass[hi] = glass_h

    # -- colour ---------------------------------------------------------------------------------------------
    rgb = np.empty((h * w, 3), np.float32)
    rgb[:] = np.asarray(scene.background, np.float32)
    oi = np.flatnonzero(~glass_h)  # opaque hits, index into the hit arrays
    p_o, n_o = points[oi], normals[oi]
    rgb[hi[oi]] = _shade_hits(rc, p_o, n_o, -unit[oi], g[oi], sensor_cfg.shadows)
    behind_t = np.zeros(h * w, np.float32)
    if len(oi) < len(hi):
        gl = np.flatnonzero(glass_h)
        gi = hi[gl]
        d, n = unit[gl], normals[gl]
        gg = g[gl]
        ior = rc.ior[gg]
        strength = rc.refraction[gg, None] if sensor_cfg.refraction else np.float32(0.0)
        bent = d + strength * (refract(d, n, 1.0 / ior) - d)
        bent = _unit(bent)
        pg = points[gl]
        start = pg - n * np.float32(2e-3)
        tb, gb, trb, uvb = rc.cast(start, bent, opaque_only=True)
        bg = np.empty((len(gi), 3), np.float32)
        bg[:] = np.asarray(scene.background, np.float32)
        hb = np.flatnonzero(gb >= 0)
        if len(hb):
            pb = start[hb] + bent[hb] * tb[hb, None]
            nb = rc.normals(gb[hb], trb[hb], uvb[hb])
            nb[np.einsum("ij,ij->i", nb, bent[hb]) > 0] *= -1
            bg[hb] = _shade_hits(rc, pb, nb, -bent[hb], gb[hb], sensor_cfg.shadows)
        tint = rc.tint[gg]
        fres = fresnel_schlick(cos_inc[gl], ior)[:, None]
        refl = environment(d - 2 * np.einsum("ij,ij->i", d, n)[:, None] * n)
        spec = np.zeros((len(gi), 3), np.float32)
        for light in scene.lights:
            l_dir = _unit(np.asarray(light.position, np.float32) - pg)
            hv = _unit(l_dir - d)
            spec += (np.float32(3.0 * light.intensity) * np.clip(np.einsum("ij,ij->i", n, hv), 0, 1) ** 300)[:, None]
        # Thick-glass look: absorption grows towards the silhouette (longer path), the rim reflects the room.
        rim = np.clip(1.0 - cos_inc[gl], 0.0, 1.0)[:, None]
        fres = np.clip(fres + 0.35 * rim**3, 0.0, 1.0)
        transmit = tint * (0.88 - 0.35 * rim**2)
        rgb[gi] = (1 - fres) * transmit * bg + fres * refl + spec
        # The straight ray through the glass: what a depth sensor reads behind it (planar z).
        ts, gs, _, _ = rc.cast(origin, dirs[gi], opaque_only=True)
        behind_t[gi] = np.where(gs >= 0, ts, 0.0)

    # -- sensor depth ---------------------------------------------------------------------------------------
    depth = depth_gt
    if sensor_cfg.transparent_depth and glass.any():
        depth = _transparent_depth(depth, glass, behind_t, geom, rc, sensor_cfg, rng, (h, w))
    depth = depth.reshape(h, w)
    s0, s2 = sensor_cfg.sigmas(model)
    if sensor_cfg.axial_noise:
        depth = sn.add_axial_noise(depth, rng, s0, s2)
    if sensor_cfg.disparity_quantization and model.subpixel > 0:
        depth = sn.quantize_disparity(depth, k.fx, model.baseline, model.subpixel)
    drop = np.zeros((h, w), bool)
    if sensor_cfg.edge_dropout:
        drop |= sn.edge_dropout_mask(depth_gt.reshape(h, w), rng, threshold=sensor_cfg.edge_threshold,
                                     width=sensor_cfg.edge_width, prob=sensor_cfg.edge_dropout_prob)
    if sensor_cfg.grazing_dropout:
        cos_full = np.zeros(h * w, np.float32)
        cos_full[hi] = cos_inc
        drop |= sn.grazing_dropout_mask(cos_full.reshape(h, w), rng, angle_deg=sensor_cfg.grazing_angle_deg) & hit.reshape(h, w)
    if sensor_cfg.stereo_shadow and model.baseline > 0:
        emitter = (origin + camera.pose[:3, 0] * model.baseline).astype(np.float32)
        shadowed = np.zeros(h * w, bool)
        shadowed[hi[oi]] = rc.opaque.occluded(p_o + n_o * np.float32(2e-3), emitter - p_o, tfar=1.0)
        drop |= shadowed.reshape(h, w)
    if sensor_cfg.speckle_prob > 0:
        drop |= sn.speckle_mask((h, w), rng, prob=sensor_cfg.speckle_prob)
    depth = np.where(drop, np.float32(0.0), depth)
    if sensor_cfg.range_limits:
        depth[(depth < model.min_depth) | (depth > model.max_depth)] = 0.0

    img = to_srgb8(rgb.reshape(h, w, 3)).astype(np.float32)
    if sensor_cfg.rgb_noise > 0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(sensor_cfg.rgb_noise)
    img += np.float32(0.5)
    img8 = np.clip(img, 0, 255).astype(np.uint8)

    cam_normals = np.zeros((h * w, 3), np.float32)
    cam_normals[hi] = _xform(normals, camera.pose[:3, :3].T)
    meta = {
        "depth_gt": depth_gt.reshape(h, w),
        "normals": cam_normals.reshape(h, w, 3),
        "transparent_mask": glass.reshape(h, w),
        "camera_pose": camera.pose.copy(),
        "camera_model": model.name,
        "objects": [o.describe() for o in scene.objects],
        "background_labels": np.where(hit & (inst == 0), _support_labels(rc)[geom], 0).reshape(h, w).astype(np.uint8),
    }
    if full_masks:
        meta["full_masks"] = _full_masks(rc, camera, origin, dirs, (h, w))
    return RGBDFrame(rgb=img8, depth=depth.astype(np.float32, copy=False), intrinsics=k, instances=inst.reshape(h, w),
                     semantic=rc.cls[geom].reshape(h, w), meta=meta)


def _support_labels(rc: SceneRaycaster) -> np.ndarray:
    labels = [s.label for s in rc.scene.supports] + [0] * len(rc.scene.objects) + [0]
    return np.asarray(labels, np.int32)


def _transparent_depth(depth, glass, behind_t, geom, rc, cfg, rng, shape) -> np.ndarray:
    """What real sensors read on transparent objects: nothing, the surface behind, or a patchy mix of both,
    chosen per object (Material.depth_mode, else drawn with `cfg.transparent_modes`)."""
    h, w = shape
    out = depth.copy()
    weights = np.asarray(cfg.transparent_modes) / np.sum(cfg.transparent_modes)
    patch = None
    for g in np.unique(geom[glass]):
        sel = glass & (geom == g)
        mode = rc.materials[g].depth_mode or ("missing", "background", "mixed")[rng.choice(3, p=weights)]
        if mode == "missing":
            out[sel] = 0.0
        elif mode == "background":
            out[sel] = behind_t[sel]
        else:
            if patch is None:  # low-frequency random field: blobs of holes among background readings
                coarse = rng.random((h // 16 + 2, w // 16 + 2))
                patch = np.kron(coarse, np.ones((16, 16)))[:h, :w].ravel()
            out[sel] = np.where(patch[sel] < 0.5, 0.0, behind_t[sel])
    return out


def _full_masks(rc: SceneRaycaster, camera: sn.Camera, origin, dirs, shape) -> dict[int, np.ndarray]:
    """Unoccluded silhouette of every object, casting only the rays inside its projected bounding box."""
    h, w = shape
    k = camera.intrinsics
    w2c = np.linalg.inv(camera.pose)
    out: dict[int, np.ndarray] = {}
    for o, (verts, faces) in zip(rc.scene.objects, rc.geometry[rc.n_supports:]):
        pc = _xform(verts, w2c[:3, :3], w2c[:3, 3])
        mask = np.zeros((h, w), bool)
        front = pc[:, 2] > 1e-3
        if front.any():
            u = k.fx * pc[front, 0] / pc[front, 2] + k.cx
            v = k.fy * pc[front, 1] / pc[front, 2] + k.cy
            u0, u1 = int(max(np.floor(u.min()), 0)), int(min(np.ceil(u.max()) + 1, w))
            v0, v1 = int(max(np.floor(v.min()), 0)), int(min(np.ceil(v.max()) + 1, h))
            if u1 > u0 and v1 > v0:
                idx = (np.arange(v0, v1)[:, None] * w + np.arange(u0, u1)[None, :]).ravel()
                hits = Raycaster([(verts, faces)]).cast(origin, dirs[idx]).hit
                mask.ravel()[idx[hits]] = True
        out[o.instance_id] = mask
    return out
