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

from functools import lru_cache

import numpy as np

from backend.data.frame import CameraIntrinsics, RGBDFrame
from backend.data.synthetic import sensor as sn
from backend.data.synthetic.raycast import Raycaster
from backend.data.synthetic.scene import Scene
from backend.data.synthetic.shading import albedo_at, environment, fresnel_schlick, refract, shade, to_srgb8

__all__ = ["SceneRaycaster", "render", "pixel_rays"]

_EPS = 1e-4


class SceneRaycaster:
    """The acceleration structures of one scene, built once and reused for every camera that views it."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.n_supports = len(scene.supports)
        items = [(s.mesh, s.material, 0, 0, np.eye(4, dtype=np.float32), s) for s in scene.supports]
        items += [(o.world_mesh(), o.material, o.instance_id, o.class_id, np.linalg.inv(o.pose).astype(np.float32), o) for o in scene.objects]
        # Smooth-shaded copies split vertices at creases; their face order is what the rays report.
        self.meshes = [m.smooth_shaded for m, *_ in items]
        self.materials = [mat for _, mat, *_ in items]
        self.instance = np.array([i for _, _, i, *_ in items] + [0], np.int32)  # index -1 -> background
        self.cls = np.array([c for _, _, _, c, *_ in items] + [0], np.int32)
        self.world_to_local = [w for *_, w, _ in items]
        self.transparent = np.array([mat.transparent for mat in self.materials] + [False], bool)
        self.ior = np.array([mat.ior for mat in self.materials] + [1.0], np.float32)
        self.refraction = np.array([mat.refraction_strength for mat in self.materials] + [0.0], np.float32)
        self.tint = np.array([mat.tint for mat in self.materials] + [(1.0, 1.0, 1.0)], np.float32)
        self._smooth_faces = [m.faces for m in self.meshes]
        self._smooth_normals = [np.asarray(m.vertex_normals, np.float32) for m in self.meshes]
        self._face_normals = [np.asarray(m.face_normals, np.float32) for m in self.meshes[: self.n_supports]]
        self.all = Raycaster(self.meshes)
        opaque = [i for i, t in enumerate(self.transparent[:-1]) if not t]
        self._opaque_index = np.array(opaque, np.int64)
        self.opaque = Raycaster([self.meshes[i] for i in opaque]) if len(opaque) < len(self.meshes) else self.all
        glass = [i for i, t in enumerate(self.transparent[:-1]) if t]
        self.glass = Raycaster([self.meshes[i] for i in glass]) if glass else None

    def cast(self, origins: np.ndarray, dirs: np.ndarray, *, opaque_only: bool = False):
        """Cast rays; returns (t, geometry index into `self.meshes` (-1 = miss), triangle, uv)."""
        if opaque_only and self.opaque is not self.all:
            h = self.opaque.cast(origins, dirs)
            geom = np.where(h.geometry >= 0, self._opaque_index[np.maximum(h.geometry, 0)], -1)
            return h.t, geom, h.triangle, h.uv
        h = self.all.cast(origins, dirs)
        return h.t, h.geometry, h.triangle, h.uv

    def normals(self, geom: np.ndarray, tri: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Interpolated (smooth-shaded, creases kept) unit world normals at hits, float32[N, 3]."""
        out = np.zeros((len(geom), 3), np.float32)
        for g, sel in _groups(geom):
            if g < self.n_supports:  # supports are boxes: flat faces, no interpolation needed
                out[sel] = self._face_normals[g][tri[sel]]
                continue
            f = self._smooth_faces[g][tri[sel]]
            vn = self._smooth_normals[g]
            u, v = uv[sel, 0:1], uv[sel, 1:2]
            out[sel] = (1 - u - v) * vn[f[:, 0]] + u * vn[f[:, 1]] + v * vn[f[:, 2]]
        return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)

    def albedo(self, geom: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(albedo float32[N, 3], specular float32[N], shininess float32[N]) at world points on `geom`."""
        alb = np.zeros((len(geom), 3), np.float32)
        spec = np.zeros(len(geom), np.float32)
        shin = np.ones(len(geom), np.float32)
        for g, sel in _groups(geom):
            w2l = self.world_to_local[g]
            local = points[sel] if g < self.n_supports else _xform(points[sel], w2l[:3, :3], w2l[:3, 3])
            mat = self.materials[g]
            alb[sel] = albedo_at(mat, local)
            spec[sel], shin[sel] = mat.specular, mat.shininess
        return alb, spec, shin


def _xform(p: np.ndarray, r: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """p @ r.T + t for float32[N, 3] points (column-wise: (N, 3) @ (3, 3) BLAS calls are slow here)."""
    r = np.asarray(r, np.float32)
    out = p[:, 0:1] * r[:, 0] + p[:, 1:2] * r[:, 1] + p[:, 2:3] * r[:, 2]
    return out if t is None else out + np.asarray(t, np.float32)


def _groups(geom: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(geometry index, indices of the rays that hit it) for every geometry hit (misses, -1, left out)."""
    order = np.argsort(geom, kind="stable")
    ids, starts = np.unique(geom[order], return_index=True)
    ends = np.r_[starts[1:], len(order)]
    return [(int(g), order[a:b]) for g, a, b in zip(ids, starts, ends) if g >= 0]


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
    the ray parameter t equals planar depth z."""
    d_cam, _ = _camera_rays(camera.intrinsics)
    return camera.pose[:3, 3].astype(np.float32), _xform(d_cam, camera.pose[:3, :3])


def _shade_hits(rc: SceneRaycaster, points, normals, view, geom, shadows_on: bool) -> np.ndarray:
    """Linear RGB of opaque hits (with shadow rays towards every light)."""
    scene = rc.scene
    alb, spec, shin = rc.albedo(geom, points)
    vis = np.ones((len(points), len(scene.lights)), np.float32)
    if shadows_on and len(points):
        start = points + normals * 2e-3
        for li, light in enumerate(scene.lights[:1]):  # the key light casts shadows; fill lights do not
            to_l = np.asarray(light.position, np.float32) - start
            vis[rc.opaque.occluded(start, to_l), li] = 0.0
            if rc.glass is not None:  # glass casts a faint shadow
                vis[rc.glass.occluded(start, to_l) & (vis[:, li] > 0), li] = 0.7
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
    depth_gt = np.where(hit, t, 0.0).astype(np.float32)
    inst = rc.instance[geom]
    glass = rc.transparent[geom] & hit
    points = origin + dirs * depth_gt[:, None]
    unit = dirs * _camera_rays(k)[1][:, None]
    normals = rc.normals(geom, tri, uv)
    cos_signed = np.einsum("ij,ij->i", normals, unit)
    normals[cos_signed > 0] *= -1  # thin shells and back faces: shade the side the camera sees
    cos_inc = np.abs(cos_signed)

    # -- colour ---------------------------------------------------------------------------------------------
    rgb = np.tile(np.asarray(scene.background, np.float32), (h * w, 1))
    opq = hit & ~glass
    rgb[opq] = _shade_hits(rc, points[opq], normals[opq], -unit[opq], geom[opq], sensor_cfg.shadows)
    behind_t = np.zeros(h * w, np.float32)
    if glass.any():
        gi = np.flatnonzero(glass)
        d, n = unit[gi], normals[gi]
        ior = rc.ior[geom[gi]]
        strength = rc.refraction[geom[gi], None] if sensor_cfg.refraction else 0.0
        bent = d + strength * (refract(d, n, 1.0 / ior) - d)
        bent /= np.linalg.norm(bent, axis=1, keepdims=True)
        start = points[gi] - n * 2e-3
        tb, gb, trb, uvb = rc.cast(start, bent, opaque_only=True)
        bg = np.tile(np.asarray(scene.background, np.float32), (len(gi), 1))
        hb = gb >= 0
        if hb.any():
            pb = start[hb] + bent[hb] * tb[hb, None]
            nb = rc.normals(gb[hb], trb[hb], uvb[hb])
            nb[np.sum(nb * bent[hb], axis=1) > 0] *= -1
            bg[hb] = _shade_hits(rc, pb, nb, -bent[hb], gb[hb], sensor_cfg.shadows)
        tint = rc.tint[geom[gi]]
        fres = fresnel_schlick(cos_inc[gi], ior)[:, None]
        refl = environment(d - 2 * np.sum(d * n, axis=1, keepdims=True) * n)
        spec = np.zeros((len(gi), 3), np.float32)
        for light in scene.lights:
            l_dir = np.asarray(light.position) - points[gi]
            l_dir /= np.linalg.norm(l_dir, axis=1, keepdims=True)
            hv = l_dir - d
            hv /= np.linalg.norm(hv, axis=1, keepdims=True)
            spec += (3.0 * light.intensity * np.clip(np.sum(n * hv, axis=1), 0, 1) ** 300)[:, None]
        # Thick-glass look: absorption grows towards the silhouette (longer path), the rim reflects the room.
        rim = np.clip(1.0 - cos_inc[gi], 0.0, 1.0)[:, None]
        fres = np.clip(fres + 0.35 * rim**3, 0.0, 1.0)
        transmit = tint * (0.88 - 0.35 * rim**2)
        rgb[gi] = (1 - fres) * transmit * bg + fres * refl + spec
        # The straight ray through the glass: what a depth sensor reads behind it (planar z).
        ts, gs, _, _ = rc.cast(origin, dirs[gi], opaque_only=True)
        behind_t[gi] = np.where(gs >= 0, ts, 0.0)

    # -- sensor depth ---------------------------------------------------------------------------------------
    depth = depth_gt.copy()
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
        drop |= sn.grazing_dropout_mask(cos_inc.reshape(h, w), rng, angle_deg=sensor_cfg.grazing_angle_deg) & hit.reshape(h, w)
    if sensor_cfg.stereo_shadow and model.baseline > 0:
        emitter = origin + camera.pose[:3, 0] * model.baseline
        src = points[hit & ~glass]
        nrm = normals[hit & ~glass]
        shadowed = np.zeros(h * w, bool)
        shadowed[hit & ~glass] = rc.opaque.occluded(src + nrm * 2e-3, emitter - src, tfar=1.0)
        drop |= shadowed.reshape(h, w)
    if sensor_cfg.speckle_prob > 0:
        drop |= sn.speckle_mask((h, w), rng, prob=sensor_cfg.speckle_prob)
    depth = np.where(drop, 0.0, depth)
    if sensor_cfg.range_limits:
        depth = np.where((depth < model.min_depth) | (depth > model.max_depth), 0.0, depth)

    img = to_srgb8(rgb.reshape(h, w, 3)).astype(np.float32)
    if sensor_cfg.rgb_noise > 0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(sensor_cfg.rgb_noise)
    img8 = np.clip(img + 0.5, 0, 255).astype(np.uint8)

    cam_normals = _xform(normals, camera.pose[:3, :3].T).reshape(h, w, 3)
    cam_normals[~hit.reshape(h, w)] = 0.0
    meta = {
        "depth_gt": depth_gt.reshape(h, w),
        "normals": cam_normals,
        "transparent_mask": glass.reshape(h, w),
        "camera_pose": camera.pose.copy(),
        "camera_model": model.name,
        "objects": [o.describe() for o in scene.objects],
        "background_labels": np.where(hit & (inst == 0), _support_labels(rc)[geom], 0).reshape(h, w).astype(np.uint8),
    }
    if full_masks:
        meta["full_masks"] = _full_masks(scene, camera, origin, dirs, (h, w))
    return RGBDFrame(rgb=img8, depth=depth.astype(np.float32), intrinsics=k, instances=inst.reshape(h, w),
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


def _full_masks(scene: Scene, camera: sn.Camera, origin, dirs, shape) -> dict[int, np.ndarray]:
    """Unoccluded silhouette of every object, casting only the rays inside its projected bounding box."""
    h, w = shape
    k = camera.intrinsics
    w2c = np.linalg.inv(camera.pose)
    out: dict[int, np.ndarray] = {}
    for o in scene.objects:
        mesh = o.world_mesh()
        pc = _xform(np.asarray(mesh.vertices, np.float32), w2c[:3, :3], w2c[:3, 3])
        mask = np.zeros((h, w), bool)
        front = pc[:, 2] > 1e-3
        if front.any():
            u = k.fx * pc[front, 0] / pc[front, 2] + k.cx
            v = k.fy * pc[front, 1] / pc[front, 2] + k.cy
            u0, u1 = int(max(np.floor(u.min()), 0)), int(min(np.ceil(u.max()) + 1, w))
            v0, v1 = int(max(np.floor(v.min()), 0)), int(min(np.ceil(v.max()) + 1, h))
            if u1 > u0 and v1 > v0:
                idx = (np.arange(v0, v1)[:, None] * w + np.arange(u0, u1)[None, :]).ravel()
                hits = Raycaster([mesh]).cast(origin, dirs[idx]).hit
                mask.ravel()[idx[hits]] = True
        out[o.instance_id] = mask
    return out
