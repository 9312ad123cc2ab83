"""A small numpy/OpenCV rasteriser: textured ground and backdrop, shaded textured capsules.

The background is a textured ground plane (``z = 0``) inside a textured cylindrical backdrop,
ray-cast per pixel and sampled with ``cv2.remap``, so it moves correctly with the camera and
gives optical flow texture everywhere. The body is a set of tapered capsules, one per bone,
rasterised with a z-buffer (so limbs occlude each other where they really are nearer) and a
per-pixel bone-id buffer. Each capsule is lit by a sun (Lambert plus ambient) and textured
with a coat image attached to the bone's surface (coordinates along the bone and around it),
so the texture moves with the limb. Joint visibility uses exactly the same capsule test as the
rasteriser, evaluated at the joint's pixel. Pixel centres are at integer coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_NEAR = 0.05  # metres; capsules with an end nearer than this are not drawn
_TEXEL = 0.006  # metres per coat texel
_GROUND_EXTENT = 16.0  # metres covered by the ground texture (centred on the origin)
_DETAIL_EXTENT = 1.5  # metres per tile of the ground detail texture
_WALL_RADIUS = 8.0  # metres, radius of the cylindrical backdrop
_WALL_HEIGHT = 6.0  # metres of backdrop texture above the ground
_SUN = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])


def spectral_noise(rng: np.random.Generator, shape: tuple[int, int], beta: float,
                   cutoff: float) -> np.ndarray:
    """Periodic (tileable) noise (H, W) float32 with zero mean and unit std: white noise
    filtered by ``1 / f**beta`` and a Gaussian low-pass at ``cutoff`` cycles per pixel."""
    white = rng.standard_normal(shape)
    spec = np.fft.rfft2(white)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.rfftfreq(shape[1])[None, :]
    fr = np.sqrt(fx ** 2 + fy ** 2)
    filt = np.exp(-((fr / cutoff) ** 2)) / np.maximum(fr, 1.0 / max(shape)) ** beta
    filt[0, 0] = 0.0
    out = np.fft.irfft2(spec * filt, s=shape)
    return ((out - out.mean()) / (out.std() + 1e-12)).astype(np.float32)


def _mix(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Blend colours ``a`` and ``b`` (3,) by weights ``w`` (H, W) in [0, 1] -> (H, W, 3)."""
    return a[None, None] * (1.0 - w[..., None]) + b[None, None] * w[..., None]


@dataclass
class Textures:
    """The scene's fixed images (uint8 RGB): ground, ground detail, backdrop panorama, coat."""

    ground: np.ndarray  # (G, G, 3), covers _GROUND_EXTENT metres
    detail: np.ndarray  # (D, D) float32 brightness factor ~1, tiles every _DETAIL_EXTENT metres
    wall: np.ndarray  # (Hw, Ww, 3), Ww spans 360 degrees, Hw spans _WALL_HEIGHT metres
    coat: np.ndarray  # (T, T, 3) float32, tileable, _TEXEL metres per texel


def _u8(x: np.ndarray) -> np.ndarray:
    return np.clip(x + 0.5, 0, 255).astype(np.uint8)


def make_textures(rng: np.random.Generator) -> Textures:
    """Procedural textures: grassy/dirt ground with stones and fine detail, a hedge-and-trees
    backdrop with sky at the top, and a spotted coat."""
    g = 512
    low = spectral_noise(rng, (g, g), 1.0, 0.02)
    mid = spectral_noise(rng, (g, g), 0.8, 0.15)
    grass, dirt = np.array([92.0, 128.0, 58.0]), np.array([150.0, 126.0, 92.0])
    ground = _mix(grass, dirt, np.clip(0.5 + 0.35 * low + 0.15 * mid, 0.0, 1.0))
    ground *= (1.0 + 0.12 * mid)[..., None]
    stones = spectral_noise(rng, (g, g), 0.0, 0.12)
    ground = np.where((stones > 2.3)[..., None], np.array([178.0, 172.0, 162.0]), ground)
    dsz = 256
    detail = 1.0 + 0.09 * spectral_noise(rng, (dsz, dsz), 0.2, 0.3) \
        + 0.06 * spectral_noise(rng, (dsz, dsz), 0.8, 0.08)
    hw, ww = 256, 1024
    wall_noise = spectral_noise(rng, (hw, ww), 1.0, 0.15)
    trunks = spectral_noise(rng, (8, ww), 0.0, 0.12)[0]
    rows = np.linspace(_WALL_HEIGHT, 0.0, hw)[:, None]  # metres above ground per row
    skyline = 2.2 + 1.2 * spectral_noise(rng, (4, ww), 1.5, 0.03)[0][None, :]
    hedge = _mix(np.array([40.0, 78.0, 36.0]), np.array([78.0, 118.0, 52.0]),
                 np.clip(0.5 + 0.3 * wall_noise, 0.0, 1.0))
    hedge = np.where((trunks > 1.9)[None, :, None] & (rows < skyline + 0.6)[..., None],
                     np.array([88.0, 64.0, 44.0]) * (1.0 + 0.1 * wall_noise[..., None]), hedge)
    sky = _mix(np.array([200.0, 220.0, 240.0]), np.array([120.0, 160.0, 215.0]),
               np.clip(rows / _WALL_HEIGHT + 0.05 * wall_noise, 0.0, 1.0) * np.ones((1, ww)))
    wall = np.where((rows < skyline)[..., None], hedge, sky)
    t = 256
    spots = spectral_noise(rng, (t, t), 0.0, 0.07)
    tone = spectral_noise(rng, (t, t), 1.5, 0.03)
    hair = spectral_noise(rng, (t, t), 0.0, 0.4)
    base = _mix(np.array([205.0, 160.0, 95.0]), np.array([235.0, 205.0, 150.0]),
                np.clip(0.5 + 0.3 * tone, 0.0, 1.0))
    spot_w = np.clip((spots - 0.75) * 2.5, 0.0, 1.0)
    coat = base * (1.0 - spot_w[..., None]) + np.array([55.0, 38.0, 25.0]) * spot_w[..., None]
    coat *= (1.0 + 0.07 * hair)[..., None]
    return Textures(ground=_u8(ground), detail=detail.astype(np.float32), wall=_u8(wall),
                    coat=np.clip(coat, 0, 255).astype(np.float32))


def project(X: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (..., P, 2) and camera-frame points (..., P, 3) of world points X (..., P, 3)
    with K (..., 3, 3), R (..., 3, 3), t (..., 3): ``x = K (R X + t) / z``."""
    xc = np.einsum("...ij,...pj->...pi", R, X) + t[..., None, :]
    uvw = np.einsum("...ij,...pj->...pi", K, xc)
    return uvw[..., :2] / uvw[..., 2:3], xc


@dataclass
class CapsuleSample:
    """The capsule test at query pixels (broadcast shape ``S``)."""

    inside: np.ndarray  # S bool: the pixel is covered by the capsule
    depth: np.ndarray  # S: camera depth of the capsule's front surface (inf where outside)
    u: np.ndarray  # S: position along the bone, 0 at the parent, 1 at the child (unclamped)
    s: np.ndarray  # S: distance from the axis over the radius, 0..1 inside
    dx: np.ndarray  # S: unit image direction from the axis, x
    dy: np.ndarray  # S: unit image direction from the axis, y


def capsule_at(qx: np.ndarray, qy: np.ndarray, a: np.ndarray, b: np.ndarray, za: np.ndarray,
               zb: np.ndarray, ra_px: np.ndarray, rb_px: np.ndarray, ra_m: np.ndarray,
               rb_m: np.ndarray) -> CapsuleSample:
    """Evaluate tapered capsules at pixels ``(qx, qy)``; every argument broadcasts (``a``/``b``
    carry a trailing axis of 2: projected endpoints). Radii are in pixels (``*_px``) and metres."""
    abx, aby = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    len2 = np.maximum(abx * abx + aby * aby, 1e-9)
    u = ((qx - a[..., 0]) * abx + (qy - a[..., 1]) * aby) / len2
    uc = np.clip(u, 0.0, 1.0)
    ex = qx - (a[..., 0] + uc * abx)
    ey = qy - (a[..., 1] + uc * aby)
    d = np.sqrt(ex * ex + ey * ey)
    r_px = ra_px + (rb_px - ra_px) * uc
    inside = d < r_px
    s = np.minimum(d / np.maximum(r_px, 1e-9), 1.0)
    r_m = ra_m + (rb_m - ra_m) * uc
    depth = np.where(inside, za + (zb - za) * uc - r_m * np.sqrt(1.0 - s * s), np.inf)
    dsafe = np.maximum(d, 1e-9)
    return CapsuleSample(inside=inside, depth=depth, u=u, s=s, dx=ex / dsafe, dy=ey / dsafe)


@dataclass
class _Projected:
    """Per-bone projected quantities for one (frame, view)."""

    a: np.ndarray  # (..., B, 2)
    b: np.ndarray  # (..., B, 2)
    za: np.ndarray  # (..., B)
    zb: np.ndarray
    ra_px: np.ndarray
    rb_px: np.ndarray
    ra_m: np.ndarray
    rb_m: np.ndarray
    valid: np.ndarray  # (..., B) both ends in front of the near plane


def _project_bones(uv: np.ndarray, xc: np.ndarray, K: np.ndarray, bones: np.ndarray,
                   radii: np.ndarray) -> _Projected:
    """Project capsule endpoints and radii; ``uv`` (..., P, 2), ``xc`` (..., P, 3)."""
    f = 0.5 * (K[..., 0, 0] + K[..., 1, 1])[..., None]
    za, zb = xc[..., bones[:, 0], 2], xc[..., bones[:, 1], 2]
    valid = (za > _NEAR) & (zb > _NEAR)
    zas, zbs = np.maximum(za, _NEAR), np.maximum(zb, _NEAR)
    return _Projected(a=uv[..., bones[:, 0], :], b=uv[..., bones[:, 1], :], za=za, zb=zb,
                      ra_px=f * radii[:, 0] / zas, rb_px=f * radii[:, 1] / zbs,
                      ra_m=np.broadcast_to(radii[:, 0], za.shape),
                      rb_m=np.broadcast_to(radii[:, 1], za.shape), valid=valid)


def joint_tolerance(num_joints: int, bones: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(P,) metres a surface may lie in front of a joint without hiding it: the largest radius
    of the joint's own capsules (their surface is that far in front) plus 1 cm."""
    tol = np.zeros(num_joints)
    for k, (i, j) in enumerate(bones):
        tol[i] = max(tol[i], radii[k, 0])
        tol[j] = max(tol[j], radii[k, 1])
    return tol + 0.01


def joint_visibility(X: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                     size: tuple[int, int], bones: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(..., P) bool: the joint's pixel is inside the image and no capsule covers it nearer
    than the joint's tolerance. X (..., P, 3) world joints; K, R, t broadcast to (..., 3, 3),
    (..., 3, 3), (..., 3). Uses the rasteriser's capsule test at the rounded joint pixel, so it
    agrees with the z-buffer of :func:`render_capsules`."""
    width, height = size
    uv, xc = project(X, K, R, t)
    pr = _project_bones(uv, xc, K, bones, radii)
    q = np.round(uv)
    inside_img = (q[..., 0] >= 0) & (q[..., 0] <= width - 1) & (q[..., 1] >= 0) \
        & (q[..., 1] <= height - 1) & (xc[..., 2] > _NEAR)
    e = (..., None, slice(None))  # joints on axis -2, bones on axis -1
    cs = capsule_at(q[..., 0][..., :, None], q[..., 1][..., :, None], pr.a[e + (slice(None),)],
                    pr.b[e + (slice(None),)], pr.za[e], pr.zb[e], pr.ra_px[e], pr.rb_px[e],
                    pr.ra_m[e], pr.rb_m[e])
    tol = joint_tolerance(X.shape[-2], bones, radii)
    hidden = (cs.inside & pr.valid[e] & (cs.depth < (xc[..., 2] - tol)[..., None])).any(-1)
    return inside_img & ~hidden


def bone_frames(X: np.ndarray, bones: np.ndarray, vertical: np.ndarray, forward: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Surface frames (e1, e2), each (B, 3) world, perpendicular to each bone: referenced to
    ``forward`` (3,) for ``vertical`` bones and to the world up axis for the others."""
    axis = X[bones[:, 1]] - X[bones[:, 0]]
    axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-9)
    ref = np.where(vertical[:, None], forward[None], np.array([[0.0, 0.0, 1.0]]))
    e1 = ref - (ref * axis).sum(-1, keepdims=True) * axis
    e1 /= np.maximum(np.linalg.norm(e1, axis=-1, keepdims=True), 1e-9)
    return e1, np.cross(axis, e1)


@dataclass
class Body:
    """What the rasteriser needs to know about the body: bones, radii, look."""

    bones: np.ndarray  # (B, 2) int joint indices
    radii: np.ndarray  # (B, 2) metres at the parent and child end
    vertical: np.ndarray  # (B,) bool, see bone_frames
    tint: np.ndarray  # (B, 3) colour multipliers
    tex_offset: np.ndarray  # (B, 2) texel offsets so bones use different parts of the coat
    forward_joints: tuple[int, int] = (0, 0)  # (back, front): body forward = X[front] - X[back]

    def __post_init__(self) -> None:
        self.bones = np.asarray(self.bones, np.int64)
        self.radii = np.asarray(self.radii, np.float64)


def twin_textures(tex_offset: np.ndarray, bones: np.ndarray, permutation: list[int] | np.ndarray) -> np.ndarray:
    """``tex_offset`` (B, 2) with every bone's left/right twin (the bone between the twins of its
    joints, under the skeleton's flip ``permutation``) given the same part of the coat, so the two
    sides of a limb look alike, as a real animal's left and right legs do, and a detector cannot
    tell them apart by their texture alone."""
    out = np.array(tex_offset, np.float64, copy=True)
    index = {(int(a), int(b)): k for k, (a, b) in enumerate(np.asarray(bones))}
    perm = np.asarray(permutation)
    for k, (a, b) in enumerate(np.asarray(bones)):
        twin = index.get((int(perm[a]), int(perm[b])))
        if twin is not None and twin < k:
            out[k] = out[twin]
    return out


def render_capsules(image: np.ndarray, X: np.ndarray, K: np.ndarray, R: np.ndarray,
                    t: np.ndarray, body: Body, coat: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw the body's capsules over ``image`` (H, W, 3) float32 with a z-buffer.

    X (P, 3) world joints; K, R (3, 3); t (3,). Returns (image (H, W, 3) float32, zbuf (H, W)
    with inf on background, ids (H, W) int16 bone index or -1)."""
    height, width = image.shape[:2]
    uv, xc = project(X, K, R, t)
    pr = _project_bones(uv, xc, K, body.bones, body.radii)
    back, front = body.forward_joints
    fwd = X[front] - X[back]
    fwd /= max(float(np.linalg.norm(fwd)), 1e-9)
    e1, e2 = bone_frames(X, body.bones, body.vertical, fwd)
    e1c, e2c = e1 @ R.T, e2 @ R.T  # (B, 3) camera frame
    light = R @ _SUN
    lengths = np.linalg.norm(X[body.bones[:, 1]] - X[body.bones[:, 0]], axis=-1)
    zbuf = np.full((height, width), np.inf)
    ids = np.full((height, width), -1, np.int16)
    for k in range(len(body.bones)):
        if not pr.valid[k]:
            continue
        rmax = max(pr.ra_px[k], pr.rb_px[k])
        x0 = int(np.floor(min(pr.a[k, 0], pr.b[k, 0]) - rmax))
        x1 = int(np.ceil(max(pr.a[k, 0], pr.b[k, 0]) + rmax)) + 1
        y0 = int(np.floor(min(pr.a[k, 1], pr.b[k, 1]) - rmax))
        y1 = int(np.ceil(max(pr.a[k, 1], pr.b[k, 1]) + rmax)) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
        if x0 >= x1 or y0 >= y1:
            continue
        qx = np.arange(x0, x1, dtype=np.float64)[None, :]
        qy = np.arange(y0, y1, dtype=np.float64)[:, None]
        cs = capsule_at(qx, qy, pr.a[k], pr.b[k], pr.za[k], pr.zb[k], pr.ra_px[k],
                        pr.rb_px[k], pr.ra_m[k], pr.rb_m[k])
        zwin = zbuf[y0:y1, x0:x1]
        draw = cs.inside & (cs.depth < zwin)
        if not draw.any():
            continue
        # Surface normal in the camera frame: towards the viewer, tilted away from the axis.
        cosp = np.sqrt(1.0 - cs.s * cs.s)
        nx, ny, nz = cs.s * cs.dx, cs.s * cs.dy, -cosp
        shade = 0.42 + 0.58 * np.clip(nx * light[0] + ny * light[1] + nz * light[2], 0.0, 1.0)
        around = np.arctan2(nx * e2c[k, 0] + ny * e2c[k, 1] + nz * e2c[k, 2],
                            nx * e1c[k, 0] + ny * e1c[k, 1] + nz * e1c[k, 2])
        rmean = 0.5 * (body.radii[k, 0] + body.radii[k, 1])
        mx = (cs.u * lengths[k] / _TEXEL + body.tex_offset[k, 0]).astype(np.float32)
        my = (around * rmean / _TEXEL + body.tex_offset[k, 1]).astype(np.float32)
        tex = cv2.remap(coat, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        color = tex * (shade[..., None] * body.tint[k]).astype(np.float32)
        win = image[y0:y1, x0:x1]
        win[draw] = color[draw]
        zwin[draw] = cs.depth[draw]
        ids[y0:y1, x0:x1][draw] = k
    return image, zbuf, ids


class BackgroundCaster:
    """Ray-casts the ground plane and the backdrop for one view's intrinsics and image size.

    Rays are cast on a coarse grid (every ~4 pixels, corners included) and the smooth hit
    coordinates are upsampled bilinearly to full resolution, then the textures are sampled
    with ``cv2.remap``; the ground/backdrop boundary is found per pixel from the upsampled
    height of the backdrop hit.
    """

    _STEP = 4

    def __init__(self, K: np.ndarray, size: tuple[int, int]) -> None:
        width, height = size
        sw, sh = max(2, -(-width // self._STEP) + 1), max(2, -(-height // self._STEP) + 1)
        xs, ys = np.meshgrid(np.linspace(0.0, width - 1, sw), np.linspace(0.0, height - 1, sh))
        pix = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3)
        self.rays = pix @ np.linalg.inv(K).T  # (sh*sw, 3) camera-frame rays of the coarse grid
        self.coarse = (sh, sw)
        ux, uy = np.meshgrid(np.arange(width) * (sw - 1) / max(width - 1, 1),
                             np.arange(height) * (sh - 1) / max(height - 1, 1))
        self.up_x, self.up_y = ux.astype(np.float32), uy.astype(np.float32)  # (H, W)
        self.size = size

    def render(self, textures: Textures, R: np.ndarray, t: np.ndarray,
               shadow: tuple[np.ndarray, float] | None = None) -> np.ndarray:
        """Background (H, W, 3) float32 for the camera R (3, 3), t (3,). ``shadow`` is (centre
        (2,) world xy, heading radians): a soft dark ellipse on the ground under the body."""
        c = -R.T @ t
        d = self.rays @ R  # world directions of the coarse rays
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        s_ground = np.where(dz < -1e-9, -c[2] / np.minimum(dz, -1e-9), np.inf)
        a = dx * dx + dy * dy
        b = c[0] * dx + c[1] * dy
        cc = c[0] ** 2 + c[1] ** 2 - _WALL_RADIUS ** 2
        s_wall = (-b + np.sqrt(np.maximum(b * b - a * cc, 0.0))) / np.maximum(a, 1e-12)
        s_hit = np.minimum(s_ground, s_wall)
        theta = np.arctan2(c[1] + s_wall * dy, c[0] + s_wall * dx)
        theta = theta[len(theta) // 2] + np.angle(np.exp(1j * (theta - theta[len(theta) // 2])))
        coarse = np.stack([c[0] + s_hit * dx, c[1] + s_hit * dy, theta, c[2] + s_wall * dz,
                           s_hit * np.sqrt(a + dz * dz)], -1).reshape(*self.coarse, 5)
        # cv2.remap takes at most 4 channels: upsample in two calls.
        fine4 = cv2.remap(coarse[..., :4].astype(np.float32), self.up_x, self.up_y, cv2.INTER_LINEAR)
        dist = cv2.remap(coarse[..., 4].astype(np.float32), self.up_x, self.up_y, cv2.INTER_LINEAR)
        gx, gy, th, wz = fine4[..., 0], fine4[..., 1], fine4[..., 2], fine4[..., 3]
        scale = textures.ground.shape[0] / _GROUND_EXTENT
        ground = cv2.remap(textures.ground, (gx + _GROUND_EXTENT / 2) * scale,
                           (gy + _GROUND_EXTENT / 2) * scale, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_WRAP).astype(np.float32)
        dsc = textures.detail.shape[0] / _DETAIL_EXTENT
        detail = cv2.remap(textures.detail, gx * dsc, gy * dsc, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_WRAP)
        fade = np.clip(2.5 / np.maximum(dist, 1e-3) - 0.3, 0.0, 1.0)
        factor = 1.0 + (detail - 1.0) * fade
        if shadow is not None:
            (sx, sy), heading = shadow
            ch, sh = np.float32(np.cos(heading)), np.float32(np.sin(heading))
            ex, ey = gx - np.float32(sx), gy - np.float32(sy)
            lx, ly = ex * ch + ey * sh, ey * ch - ex * sh
            factor *= 1.0 - 0.45 * np.exp(-(lx * lx) * 4.0 - (ly * ly) * (1 / 0.22 ** 2))
        ground *= factor[..., None]
        hw, ww = textures.wall.shape[:2]
        wall = cv2.remap(textures.wall, (th * (0.5 / np.pi) + 0.5) * ww,
                         ((1.0 - wz / _WALL_HEIGHT) * (hw - 1)).clip(0, hw - 1),
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return np.where((wz < 0)[..., None], ground, wall.astype(np.float32))


class LensWarp:
    """Draws through a distorted lens: the scene is rendered undistorted on a canvas enlarged
    to hold every pixel the lens sees, then resampled at each distorted pixel's undistorted
    position (``cv2.remap``).

    ``K`` and ``size`` are the canvas' intrinsics and size (the principal point shifted by the
    margin); :meth:`warp` maps a canvas-sized buffer to the distorted image.
    """

    def __init__(self, K: np.ndarray, dist: np.ndarray, size: tuple[int, int]) -> None:
        from mbw.synth.cameras import undistort

        width, height = size
        xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        und = undistort(np.stack([xs, ys], -1).reshape(1, -1, 2), K, dist).reshape(height, width, 2)
        left = max(0, int(np.ceil(-und[..., 0].min())) + 2)
        top = max(0, int(np.ceil(-und[..., 1].min())) + 2)
        right = max(0, int(np.ceil(und[..., 0].max() - (width - 1))) + 2)
        bottom = max(0, int(np.ceil(und[..., 1].max() - (height - 1))) + 2)
        self.K = K.copy()
        self.K[0, 2] += left
        self.K[1, 2] += top
        self.size = (width + left + right, height + top + bottom)
        self.map_x = (und[..., 0] + left).astype(np.float32)
        self.map_y = (und[..., 1] + top).astype(np.float32)

    def warp(self, buf: np.ndarray, nearest: bool = False) -> np.ndarray:
        """A canvas-sized buffer (Hc, Wc, ...) resampled to the distorted image (H, W, ...)."""
        mode = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(buf, self.map_x, self.map_y, mode, borderMode=cv2.BORDER_REPLICATE)
