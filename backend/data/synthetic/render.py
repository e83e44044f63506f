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
from backend.data.synthetic import vec3 as v3
from backend.data.synthetic.normals import corner_normals
from backend.data.synthetic.raycast import Raycaster
from backend.data.synthetic.scene_raycaster import SceneRaycaster
from backend.data.synthetic.scene import Scene
from backend.data.synthetic.shading import (environment, fresnel_schlick, refract, shade_columns,
                                            to_srgb8)

__all__ = ["SceneRaycaster", "render", "pixel_rays", "corner_normals"]


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of float32[N, 3] scaled to unit length (zero rows stay ~zero)."""
    n2 = np.einsum("ij,ij->i", v, v)
    v *= (1.0 / np.sqrt(np.maximum(n2, np.float32(1e-18))))[:, None]
    return v


def _xform(p: np.ndarray, r: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """p @ r.T + t for float32[N, 3] points (`vec3.transform` on its columns)."""
    return v3.stack(v3.transform(v3.columns(p), r, t))


def _offset_rays(points: v3.Cols, normals: v3.Cols, target: np.ndarray, *, to: v3.Cols | None = None) -> np.ndarray:
    """Packed rays (float32[N, 6]) from points lifted 2 mm along their normals, with directions target - start
    (or target - `to` if given), so that t in (0, 1) spans the way to the target."""
    start = [normals[k] * np.float32(2e-3) for k in range(3)]
    for k in range(3):
        start[k] += points[k]
    dirs = [np.subtract(target[k], start[k] if to is None else to[k]) for k in range(3)]
    return v3.pack(start + dirs)


def _scatter(n: int, idx: np.ndarray, rows: np.ndarray, fill) -> np.ndarray:
    """float32[n, 3] holding `rows` at `idx` (from np.flatnonzero of a length-n mask) and `fill` elsewhere;
    `rows` itself when `idx` covers everything."""
    if len(idx) == n:
        return rows
    out = np.empty((n, 3), np.float32)
    out[:] = fill
    out[idx] = rows
    return out


def _flip(v: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """v[mask] *= -1 in place for float32[N, 3] rows (a multiply by +-1: exact, and faster than masked rows)."""
    v *= np.where(mask, np.float32(-1.0), np.float32(1.0))[:, None]
    return v


@lru_cache(maxsize=8)
def _camera_rays(k: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray, v3.Cols]:
    """Camera-frame ray directions (z = 1) of every pixel, float32[H*W, 3], 1 / their lengths, and the
    directions as columns."""
    u, v = np.meshgrid(np.arange(k.width, dtype=np.float32), np.arange(k.height, dtype=np.float32))
    d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    inv = (1.0 / np.sqrt(np.einsum("ij,ij->i", d, d))).astype(np.float32)
    cols = v3.columns(d)
    for a in (d, inv, *cols):
        a.setflags(write=False)
    return d, inv, cols


def pixel_rays(camera: sn.Camera) -> tuple[np.ndarray, np.ndarray]:
    """World ray origin float32[3] and directions float32[H*W, 3] of every pixel (row-major), scaled so that
    the ray parameter t equals planar depth z. (Read-only arrays, cached for the last camera: a fixed camera
    renders several frames.)"""
    origin, _, rays = _pixel_rays(camera)
    return origin, rays[:, 3:]


def _pixel_rays(camera: sn.Camera) -> tuple[np.ndarray, v3.Cols, np.ndarray]:
    """(origin float32[3], direction columns, the rays packed as float32[H*W, 6] for the raycaster)."""
    key = (camera.intrinsics, camera.pose.tobytes())
    if _LAST_RAYS and _LAST_RAYS[0] == key:
        return _LAST_RAYS[1]
    origin = camera.pose[:3, 3].astype(np.float32)
    dirs = v3.transform(_camera_rays(camera.intrinsics)[2], camera.pose[:3, :3])
    rays = np.empty((len(dirs[0]), 6), np.float32)
    rays[:, :3] = origin
    v3.stack(dirs, out=rays[:, 3:])
    out = (origin, dirs, rays)
    for a in (origin, *dirs, rays):
        a.setflags(write=False)
    _LAST_RAYS[:] = [key, out]
    return out


_LAST_RAYS: list = []


def _shade_hits(rc: SceneRaycaster, points: v3.Cols, normals: v3.Cols, view: v3.Cols, geom,
                shadows_on: bool) -> np.ndarray:
    """Linear RGB float32[N, 3] of opaque hits (with shadow rays towards the key light); vectors as columns."""
    scene = rc.scene
    n = len(geom)
    alb, spec, shin = rc.albedo(geom, points)
    vis = np.ones((n, len(scene.lights)), np.float32)
    if shadows_on and n:
        for li, light in enumerate(scene.lights[:1]):  # the key light casts shadows; fill lights do not
            pos = np.asarray(light.position, np.float32)
            # Points facing away from the light get nothing from it whatever the shadow: no ray needed.
            lit = np.flatnonzero(v3.dot(normals, tuple(pos[k] - points[k] for k in range(3))) > 0)
            rays = _offset_rays(v3.take(points, lit), v3.take(normals, lit), pos)
            occ = rc.opaque.occluded_rays(rays)
            vis[lit[occ], li] = 0.0
            if rc.glass is not None:  # glass casts a faint shadow
                free = np.flatnonzero(~occ)
                vis[lit[free][rc.glass.occluded_rays(v3.rows(rays, free))], li] = 0.7
    return shade_columns(points, normals, view, alb, spec, shin, scene.lights, vis, ambient=scene.ambient)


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
    origin, dirs, rays = _pixel_rays(camera)
    t, geom, tri, uv = rc.cast_rays(rays)
    hit = geom >= 0
    # Per-hit work runs on the compacted hit pixels only (index `hi` into the image), vectors as columns.
    hi = np.flatnonzero(hit)
    g = v3.pick_rows(geom, hi)
    th = v3.pick_rows(t, hi)
    depth_gt = np.zeros(h * w, np.float32)
    depth_gt[hi] = th
    inst = rc.instance[geom]
    d_hit = v3.pick(dirs, hi)
    points = tuple(np.add(d * th, origin[i]) for i, d in enumerate(d_hit))
    inv_len = v3.pick_rows(_camera_rays(k)[1], hi)
    unit = tuple(d * inv_len for d in d_hit)
    normals = rc.normal_columns(g, v3.pick_rows(tri, hi), v3.pick_rows(uv, hi))
    cos_signed = v3.dot(normals, unit)
    sign = np.where(cos_signed > 0, np.float32(-1.0), np.float32(1.0))
    normals = tuple(c * sign for c in normals)  # thin shells and back faces: shade the side the camera sees
    cos_inc = np.abs(cos_signed)
    glass_h = rc.transparent[g]
    glass = np.zeros(h * w, bool)
    glass[hi] = glass_h

    # -- colour ---------------------------------------------------------------------------------------------
    oi = np.flatnonzero(~glass_h)  # opaque hits, index into the hit arrays
    p_o, n_o = v3.pick(points, oi), v3.pick(normals, oi)
    view_o = tuple(-c for c in v3.pick(unit, oi))
    shaded = _shade_hits(rc, p_o, n_o, view_o, v3.pick_rows(g, oi), sensor_cfg.shadows)
    rgb = _scatter(h * w, v3.pick_rows(hi, oi), shaded, np.asarray(scene.background, np.float32))
    behind_t = np.zeros(h * w, np.float32)
    if len(oi) < len(hi):
        gl = np.flatnonzero(glass_h)
        gi = hi[gl]
        d, n = v3.stack(v3.take(unit, gl)), v3.stack(v3.take(normals, gl))
        gg = g[gl]
        ior = rc.ior[gg]
        strength = rc.refraction[gg, None] if sensor_cfg.refraction else np.float32(0.0)
        bent = d + strength * (refract(d, n, 1.0 / ior) - d)
        bent = _unit(bent)
        pg = v3.stack(v3.take(points, gl))
        start = pg - n * np.float32(2e-3)
        tb, gb, trb, uvb = rc.cast(start, bent, opaque_only=True)
        bg = np.empty((len(gi), 3), np.float32)
        bg[:] = np.asarray(scene.background, np.float32)
        hb = np.flatnonzero(gb >= 0)
        if len(hb):
            bent_b = v3.pick_rows(bent, hb)
            pb = v3.pick_rows(start, hb) + bent_b * v3.pick_rows(tb, hb)[:, None]
            nb = rc.normals(v3.pick_rows(gb, hb), v3.pick_rows(trb, hb), v3.pick_rows(uvb, hb))
            _flip(nb, np.einsum("ij,ij->i", nb, bent_b) > 0)
            bg[hb] = _shade_hits(rc, v3.columns(pb), v3.columns(nb), v3.columns(-bent_b), v3.pick_rows(gb, hb),
                                 sensor_cfg.shadows)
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
        ts, gs, _, _ = rc.cast_rays(v3.rows(rays, gi), opaque_only=True)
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
    if sensor_cfg.speckle_prob > 0:
        drop |= sn.speckle_mask((h, w), rng, prob=sensor_cfg.speckle_prob)
    if sensor_cfg.range_limits:
        drop |= (depth < model.min_depth) | (depth > model.max_depth)
    if sensor_cfg.stereo_shadow and model.baseline > 0:
        # Rays only from the opaque hits whose reading survives everything else (no randomness is drawn here).
        emitter = (origin + camera.pose[:3, 0] * model.baseline).astype(np.float32)
        pix = v3.pick_rows(hi, oi)
        keep = np.flatnonzero(~drop.ravel()[pix])
        p_s = v3.pick(p_o, keep)
        shadow_rays = _offset_rays(p_s, v3.pick(n_o, keep), emitter, to=p_s)
        drop.ravel()[v3.pick_rows(pix, keep)[rc.opaque.occluded_rays(shadow_rays, tfar=1.0)]] = True
    depth = np.where(drop, np.float32(0.0), depth)

    srgb = to_srgb8(rgb.reshape(h, w, 3))
    if sensor_cfg.rgb_noise > 0:  # srgb + noise * sigma + 0.5, in float32
        img = rng.standard_normal(srgb.shape, dtype=np.float32)
        img *= np.float32(sensor_cfg.rgb_noise)
        img += srgb
    else:
        img = srgb.astype(np.float32)
    img += np.float32(0.5)
    img8 = np.clip(img, 0, 255, out=img).astype(np.uint8)

    cam_normals = _scatter(h * w, hi, v3.stack(v3.transform(normals, camera.pose[:3, :3].T)), np.float32(0.0))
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
        meta["full_masks"] = _full_masks(rc, camera, origin, rays, (h, w))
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


def _full_masks(rc: SceneRaycaster, camera: sn.Camera, origin, rays, shape) -> dict[int, np.ndarray]:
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
                hits = Raycaster([(verts, faces)]).cast_rays(v3.rows(rays, idx)).hit
                mask.ravel()[idx[hits]] = True
        out[o.instance_id] = mask
    return out
