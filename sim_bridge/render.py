"""First-person and top-down rendering of a `sim_bridge.world.Scene` with numpy + OpenCV (CPU only).

First-person frames are made in three layers:
1. sky and ground per pixel: each ground pixel's ray is intersected with z=0 analytically and the
   ground texture (roads with lane marks, grass, water, parking stalls), baked once per scene, is
   sampled with cv2.remap from a small mip pyramid (no shimmering far away);
2. boxes by the painter's algorithm: visible faces are filled far-to-near with cv2.fillConvexPoly
   into a face-id buffer, in an exact occlusion order (pairwise separating planes + topological sort)
   and clipped against the near plane;
3. shading per pixel from the id buffer: per-face light, window rows on buildings, and distance fog
   from the exact ray-plane depth (which `render_layers` also returns).
Boxes always cover the ground behind them: a box face is above z=0, so a ray that already hit the
ground can't reach one.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from sim_bridge.world import Landmark, Patch, Scene

SKY_ZENITH = np.array([84, 136, 206], np.float32)
SKY_HORIZON = np.array([202, 216, 230], np.float32)
FOG_COLOR = SKY_HORIZON
GROUND_COLORS: dict[str, tuple[int, int, int]] = {
    "pavement": (168, 164, 152),
    "field": (120, 146, 92),
    "road": (72, 74, 78),
    "grass": (96, 150, 72),
    "park": (76, 140, 60),
    "water": (52, 98, 156),
    "parking": (112, 112, 116),
    "mark": (236, 236, 226),
    "center_mark": (232, 196, 64),
}
# Sun high in the south-east: each axis-aligned face orientation gets its own brightness so that
# the edges between faces stay visible. Order: -x, +x, -y, +y, bottom, top.
FACE_SHADE = np.array([0.62, 0.86, 0.76, 0.54, 0.45, 1.0], np.float32)
# Corner k of a box is (x, y, z) = (lo or hi per bit 0, 1, 2 of k); each face lists 4 corners in order.
_FACE_CORNERS = np.array([[0, 2, 6, 4], [1, 3, 7, 5], [0, 1, 5, 4], [2, 3, 7, 6], [0, 1, 3, 2], [4, 5, 7, 6]])
_CORNER_BITS = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], bool)
_WINDOW_KINDS = ("building", "tower")
_SHIFT = 4  # fillConvexPoly sub-pixel bits
_REMAP_COLS = 1024
_WINDOW_FADE_M = 140.0  # windows fade out by this distance, before they would alias


@dataclass(frozen=True)
class _Rays:
    """Per-pixel ray components (flattened) in the yaw frame for one pitch; the ray length; the sky."""

    fwd: np.ndarray
    left: np.ndarray
    up: np.ndarray
    norm: np.ndarray
    ground: np.ndarray  # ray points below the horizon
    sky: np.ndarray  # uint8 (H*W, 3)


class RenderError(ValueError):
    """Bad camera or pose."""


@dataclass(frozen=True)
class Camera:
    width: int = 224
    height: int = 224
    hfov_deg: float = 90.0

    def __post_init__(self) -> None:
        if not (8 <= self.width <= 4096 and 8 <= self.height <= 4096):
            raise RenderError(f"camera size {self.width}x{self.height} out of range 8..4096")
        if not 10.0 <= self.hfov_deg <= 160.0:
            raise RenderError(f"hfov_deg {self.hfov_deg} out of range 10..160")

    @property
    def focal(self) -> float:
        """Focal length in pixels (square pixels)."""
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)


@dataclass(frozen=True)
class RenderLayers:
    rgb: np.ndarray  # H x W x 3 uint8
    depth: np.ndarray  # H x W float32 metres along the ray; inf for sky
    box_index: np.ndarray  # H x W int32 index into scene.boxes; -1 ground, -2 sky


@dataclass(frozen=True)
class MapTransform:
    """World (ENU) <-> pixel mapping of a north-up top-down image."""

    extent: tuple[float, float, float, float]
    m_per_px: float

    @property
    def shape(self) -> tuple[int, int]:
        x0, y0, x1, y1 = self.extent
        return (int(round((y1 - y0) / self.m_per_px)), int(round((x1 - x0) / self.m_per_px)))

    def world_to_px(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Continuous (column, row); pixel (c, r) covers [c, c+1) x [r, r+1)."""
        return (np.asarray(x) - self.extent[0]) / self.m_per_px, (self.extent[3] - np.asarray(y)) / self.m_per_px


def map_transform(scene: Scene, size_px: int) -> MapTransform:
    x0, y0, x1, y1 = scene.extent
    return MapTransform(scene.extent, max(x1 - x0, y1 - y0) / size_px)


def _fill_rect(img: np.ndarray, tf: MapTransform, x0: float, y0: float, x1: float, y1: float, color: Sequence[int]) -> None:
    (c0, c1), (r1, r0) = tf.world_to_px(np.array([x0, x1]), np.array([y0, y1]))
    pts = np.array([[c0, r0], [c1, r0], [c1, r1], [c0, r1]]) * (1 << _SHIFT)
    cv2.fillConvexPoly(img, np.round(pts).astype(np.int32), tuple(int(v) for v in color), cv2.LINE_8, _SHIFT)


def _road_marks(img: np.ndarray, tf: MapTransform, p: Patch) -> None:
    """Dashed yellow centre line along a road's long axis."""
    along_x = (p.xmax - p.xmin) >= (p.ymax - p.ymin)
    lo, hi = (p.xmin, p.xmax) if along_x else (p.ymin, p.ymax)
    mid = (p.ymin + p.ymax) / 2 if along_x else (p.xmin + p.xmax) / 2
    for s in np.arange(lo + 1.0, hi - 3.0, 7.0):
        if along_x:
            _fill_rect(img, tf, s, mid - 0.15, s + 3.0, mid + 0.15, GROUND_COLORS["center_mark"])
        else:
            _fill_rect(img, tf, mid - 0.15, s, mid + 0.15, s + 3.0, GROUND_COLORS["center_mark"])


def _parking_marks(img: np.ndarray, tf: MapTransform, p: Patch) -> None:
    """Rows of stalls (2.6 m wide, 5 m deep) facing 6 m aisles."""
    for y in np.arange(p.ymin + 2.0, p.ymax - 5.0, 16.0):
        for yy in (y, y + 5.0 + 6.0):
            for x in np.arange(p.xmin + 2.0, p.xmax - 2.0, 2.6):
                _fill_rect(img, tf, x, yy, x + 0.15, yy + 5.0, GROUND_COLORS["mark"])


def ground_texture(scene: Scene, m_per_px: float = 0.25) -> tuple[np.ndarray, MapTransform]:
    """North-up RGB image of the ground (no boxes), with its transform. Deterministic per scene."""
    x0, y0, x1, y1 = scene.extent
    tf = map_transform(scene, int(round(max(x1 - x0, y1 - y0) / m_per_px)))
    h, w = tf.shape
    img = np.empty((h, w, 3), np.uint8)
    img[:] = GROUND_COLORS["pavement"]
    order = {"grass": 0, "park": 1, "parking": 2, "road": 3, "water": 4}
    for p in sorted(scene.patches, key=lambda p: order[p.kind]):
        _fill_rect(img, tf, p.xmin, p.ymin, p.xmax, p.ymax, GROUND_COLORS[p.kind])
    for p in scene.patches:
        if p.kind == "road":
            _road_marks(img, tf, p)
        elif p.kind == "parking":
            _parking_marks(img, tf, p)
    # Water goes on top again: roads crossing the river run under the bridge deck, not on the water.
    for p in scene.patches:
        if p.kind == "water":
            _fill_rect(img, tf, p.xmin, p.ymin, p.xmax, p.ymax, GROUND_COLORS["water"])
    # Low-frequency brightness noise so that flat areas still give motion cues.
    rng = np.random.default_rng(scene.seed)
    noise = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 2.0 / m_per_px ** 0.5)
    noise *= 0.5 / max(float(noise.std()), 1e-6)
    img = np.clip(img.astype(np.float32) * (1.0 + 0.06 * noise[..., None]), 0, 255).astype(np.uint8)
    return img, tf


def _sun_shade_table(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per face (6 per box, index box*6+face): shaded RGB, plane axis, window flag."""
    rgb = np.array([b.rgb for b in scene.boxes], np.float32).reshape(-1, 3)
    face_rgb = (rgb[:, None, :] * FACE_SHADE[None, :, None]).reshape(-1, 3)
    axis = np.tile(np.repeat(np.arange(3), 2), len(scene.boxes))
    windows = np.array([[b.kind in _WINDOW_KINDS] * 4 + [False, False] for b in scene.boxes], bool).reshape(-1)
    return face_rgb, axis, windows


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon (rows: forward, left, up) to forward >= near."""
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        a_in, b_in = a[0] >= near, b[0] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            out.append(a + (b - a) * ((near - a[0]) / (b[0] - a[0])))
    return np.array(out).reshape(-1, 3)


class Renderer:
    """Renders egocentric RGB frames of one scene. Deterministic: same pose, same pixels."""

    def __init__(self, scene: Scene, camera: Camera = Camera(), fog_distance: float = 320.0, near: float = 0.1) -> None:
        if fog_distance <= 0 or near <= 0:
            raise RenderError("fog_distance and near must be > 0")
        self.scene, self.camera, self.fog_distance, self.near = scene, camera, fog_distance, near
        self._lo = scene.box_lo.astype(np.float64)
        self._hi = scene.box_hi.astype(np.float64)
        self._face_rgb, self._face_axis, self._face_windows = _sun_shade_table(scene)
        self._plane = np.stack([self._lo, self._hi], axis=2).reshape(-1)  # box*6 + axis*2 + side
        base, self._tf = ground_texture(scene, 0.25)
        # Mip levels 4x apart; level k is sampled where one screen pixel covers ~4^k texels.
        self._mips = [base.astype(np.float32)]
        for _ in range(2):
            prev = self._mips[-1]
            self._mips.append(cv2.resize(prev, (prev.shape[1] // 4, prev.shape[0] // 4), interpolation=cv2.INTER_AREA))
        self._rays: dict[float, _Rays] = {}

    def _pitch_rays(self, pitch: float) -> _Rays:
        if pitch not in self._rays:
            cam = self.camera
            f = cam.focal
            v, u = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float32) + 0.5
            left, up = cam.width / 2 - u, cam.height / 2 - v
            cp, sp = math.cos(pitch), math.sin(pitch)  # REP-103: positive pitch = nose down
            fwd = f * cp + up * sp
            upc = -f * sp + up * cp
            norm = np.sqrt(f * f + left * left + up * up)
            elev = np.clip(upc / norm, 0.0, 1.0)[..., None] ** 0.6
            sky = SKY_HORIZON * (1 - elev) + SKY_ZENITH * elev
            self._rays[pitch] = _Rays(fwd.ravel(), left.ravel(), upc.ravel(), norm.ravel(), upc.ravel() < 0,
                                      np.clip(sky + 0.5, 0, 255).astype(np.uint8).reshape(-1, 3))
        return self._rays[pitch]

    def render(self, position: Sequence[float], yaw: float, pitch: float = 0.0) -> np.ndarray:
        return self.render_layers(position, yaw, pitch).rgb

    def ray_directions(self, yaw: float, pitch: float = 0.0) -> np.ndarray:
        """(H*W, 3) ENU unit vectors of the pixel rays, row-major like `RenderLayers`: position +
        depth * direction is the point each pixel shows."""
        rays = self._pitch_rays(float(pitch))
        cy, sy = math.cos(yaw), math.sin(yaw)
        d = np.stack([cy * rays.fwd - sy * rays.left, sy * rays.fwd + cy * rays.left, rays.up], axis=1)
        return d / rays.norm[:, None]

    def render_layers(self, position: Sequence[float], yaw: float, pitch: float = 0.0) -> RenderLayers:
        """Frame at ENU `position` looking along `yaw` (rad, 0 = east, CCW positive), `pitch` (rad, + = down)."""
        pos = np.asarray(position, dtype=np.float64).reshape(-1)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)) or not math.isfinite(yaw) or not math.isfinite(pitch):
            raise RenderError(f"bad pose position={position!r} yaw={yaw!r} pitch={pitch!r}")
        if abs(pitch) > math.radians(89):
            raise RenderError(f"|pitch| must be < 89 degrees, got {math.degrees(pitch):.1f}")
        rays = self._pitch_rays(float(pitch))
        cy, sy = math.cos(yaw), math.sin(yaw)
        ids = self._draw_boxes(pos, cy, sy, float(pitch)).ravel()
        rgb = rays.sky.copy()
        depth = np.full(ids.shape, np.inf, np.float32)
        box_index = np.full(ids.shape, -2, np.int32)
        # Work on flat index lists so each layer only touches its own pixels.
        g = np.flatnonzero(rays.ground & (ids == 0))
        if g.size:
            dx, dy = cy * rays.fwd[g] - sy * rays.left[g], sy * rays.fwd[g] + cy * rays.left[g]
            t = np.float32(max(pos[2], 1e-3)) / -rays.up[g]
            dist = t * rays.norm[g]
            rgb[g] = self._fogged(self._ground(pos[0] + t * dx, pos[1] + t * dy, dist, rays.norm[g], rays.up[g]), dist)
            depth[g], box_index[g] = dist, -1
        h = np.flatnonzero(ids)
        if h.size:
            face = ids[h].astype(np.int64) - 1
            axis = self._face_axis[face]
            fwd, left = rays.fwd[h], rays.left[h]
            d = np.stack([cy * fwd - sy * left, sy * fwd + cy * left, rays.up[h]])
            t = ((self._plane[face] - pos[axis]) / d[axis, np.arange(h.size)]).astype(np.float32)
            dist = np.maximum(t * rays.norm[h], 0.0)
            color = self._face_rgb[face]
            lit = self._face_windows[face] & (dist < _WINDOW_FADE_M)
            if lit.any():
                color[lit] *= self._window_factor(pos, d[:, lit], t[lit], dist[lit], axis[lit])[:, None]
            rgb[h] = self._fogged(color, dist)
            depth[h], box_index[h] = dist, face // 6
        shape = (self.camera.height, self.camera.width)
        return RenderLayers(rgb.reshape(*shape, 3), depth.reshape(shape), box_index.reshape(shape))

    def _fogged(self, color: np.ndarray, dist: np.ndarray) -> np.ndarray:
        keep = np.exp(-dist / self.fog_distance)[:, None]
        return np.clip(color * keep + FOG_COLOR * (1 - keep) + 0.5, 0, 255).astype(np.uint8)

    def _ground(self, gx: np.ndarray, gy: np.ndarray, dist: np.ndarray, norm: np.ndarray, up: np.ndarray) -> np.ndarray:
        """Texture colour at ground points, from the mip level matching each pixel's ground footprint."""
        col, row = self._tf.world_to_px(gx, gy)
        # remap wants 2-D maps under 32767 wide: fold the pixel list into rows of _REMAP_COLS.
        pad = -gx.size % _REMAP_COLS
        col = np.pad(col - 0.5, (0, pad), constant_values=-10).astype(np.float32).reshape(-1, _REMAP_COLS)
        row = np.pad(row - 0.5, (0, pad), constant_values=-10).astype(np.float32).reshape(-1, _REMAP_COLS)
        footprint = dist * norm / (self.camera.focal * -up)  # metres of ground per screen pixel
        level = np.log2(np.maximum(footprint / self._tf.m_per_px, 1.0)) / 2
        last = len(self._mips) - 1
        out = np.zeros((gx.size, 3), np.float32)
        for k, mip in enumerate(self._mips):
            w = np.clip(1.0 - np.abs(level - k), 0.0, 1.0) if k < last else np.clip(level - k + 1, 0.0, 1.0)
            if not w.any():
                continue
            s = np.float32(0.25 ** k)
            sample = cv2.remap(mip, col * s, row * s, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                               borderValue=GROUND_COLORS["field"])
            out += sample.reshape(-1, 3)[: gx.size] * w[:, None]
        return out

    @staticmethod
    def _window_factor(pos: np.ndarray, d: np.ndarray, t: np.ndarray, dist: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """Darker window panes (3.5 m floors, 3 m bays) on walls, fading out with distance (no aliasing)."""
        floor = ((pos[2] + t * d[2]) / 3.5) % 1.0
        along = np.where(axis == 0, pos[1] + t * d[1], pos[0] + t * d[0])
        bay = (along / 3.0) % 1.0
        pane = (floor > 0.35) & (floor < 0.85) & (bay > 0.2) & (bay < 0.8)
        return 1.0 - 0.42 * (1.0 - dist / _WINDOW_FADE_M) * pane

    def _draw_boxes(self, pos: np.ndarray, cy: float, sy: float, pitch: float) -> np.ndarray:
        """uint16 face-id buffer (0 = none, else box*6 + face + 1) filled far-to-near."""
        cam = self.camera
        f, cu, cv = cam.focal, cam.width / 2, cam.height / 2
        corners = np.where(_CORNER_BITS[None], self._hi[:, None, :], self._lo[:, None, :]) - pos  # N x 8 x 3
        h = cy * corners[..., 0] + sy * corners[..., 1]
        left = -sy * corners[..., 0] + cy * corners[..., 1]
        cp, sp = math.cos(pitch), math.sin(pitch)
        cam_pts = np.stack([h * cp - corners[..., 2] * sp, left, h * sp + corners[..., 2] * cp], axis=-1)  # fwd, left, up
        xf = cam_pts[..., 0]
        front = xf >= self.near
        with np.errstate(divide="ignore", invalid="ignore"):
            u = cu - f * cam_pts[..., 1] / xf
            v = cv - f * cam_pts[..., 2] / xf
        all_front = front.all(axis=1)
        umin, umax = np.where(all_front, u.min(axis=1), -np.inf), np.where(all_front, u.max(axis=1), np.inf)
        vmin, vmax = np.where(all_front, v.min(axis=1), -np.inf), np.where(all_front, v.max(axis=1), np.inf)
        visible = front.any(axis=1) & (umax >= 0) & (umin <= cam.width) & (vmax >= 0) & (vmin <= cam.height)
        idx = np.flatnonzero(visible)
        ids = np.zeros((cam.height, cam.width), np.uint16)
        if idx.size == 0:
            return ids
        order = self._occlusion_order(pos, idx, np.stack([umin, vmin, umax, vmax], 1)[idx])
        # Back-face culling for axis-aligned boxes: a face is visible iff the camera is outside its plane.
        face_vis = np.stack([pos[0] < self._lo[:, 0], pos[0] > self._hi[:, 0], pos[1] < self._lo[:, 1],
                             pos[1] > self._hi[:, 1], pos[2] < self._lo[:, 2], pos[2] > self._hi[:, 2]], axis=1)
        scale = float(1 << _SHIFT)
        with np.errstate(invalid="ignore"):
            pix = np.round(np.clip(np.stack([u - 0.5, v - 0.5], axis=-1) * scale, -1e8, 1e8)).astype(np.int32)
        whole = front[:, _FACE_CORNERS].all(axis=2)  # N x 6: face entirely in front of the near plane
        for b, faces in zip(order, face_vis[order].tolist()):
            for k in (k for k in range(6) if faces[k]):
                quad = _FACE_CORNERS[k]
                if whole[b, k]:
                    pts = pix[b, quad]
                else:
                    poly = _clip_near(cam_pts[b, quad], self.near)
                    if len(poly) < 3:
                        continue
                    uv = np.stack([cu - f * poly[:, 1] / poly[:, 0] - 0.5, cv - f * poly[:, 2] / poly[:, 0] - 0.5], 1)
                    pts = np.round(np.clip(uv * scale, -1e8, 1e8)).astype(np.int32)
                cv2.fillConvexPoly(ids, pts, b * 6 + k + 1, cv2.LINE_8, _SHIFT)
        return ids

    def _occlusion_order(self, pos: np.ndarray, idx: np.ndarray, screen: np.ndarray) -> list[int]:
        """Box indices far-to-near such that no box is drawn before one it occludes.

        Two disjoint axis-aligned boxes are separated by a plane on some axis; the one on the camera's
        side of every separating plane can occlude the other (if the camera sits between the planes
        on some axis, neither can). Ties and the rare cycles fall back to distance order.
        """
        lo, hi = self._lo[idx], self._hi[idx]
        gap = np.maximum(np.maximum(lo - pos, pos - hi), 0.0)
        dist = np.sqrt((gap * gap).sum(1))
        below = hi[:, None, :] <= lo[None, :, :]  # [i, j, a]: i entirely below j on axis a
        above = below.transpose(1, 0, 2)
        i_front = (below & (pos <= hi[:, None, :])) | (above & (pos >= lo[:, None, :]))
        separated = below | above
        occludes = separated.any(2) & (i_front | ~separated).all(2)
        overlap = ((screen[:, None, 0] <= screen[None, :, 2]) & (screen[None, :, 0] <= screen[:, None, 2])
                   & (screen[:, None, 1] <= screen[None, :, 3]) & (screen[None, :, 1] <= screen[:, None, 3]))
        occludes &= overlap
        np.fill_diagonal(occludes, False)
        pending = occludes.sum(1)  # boxes each box hides that are not drawn yet
        heap = [(-dist[i], i) for i in np.flatnonzero(pending == 0)]
        heapq.heapify(heap)
        drawn = np.zeros(len(idx), bool)
        order: list[int] = []
        while len(order) < len(idx):
            if not heap:  # a cycle: draw the farthest remaining box
                rest = np.flatnonzero(~drawn)
                i = int(rest[np.argmax(dist[rest])])
            else:
                i = heapq.heappop(heap)[1]
                if drawn[i]:
                    continue
            drawn[i] = True
            order.append(int(idx[i]))
            for j in np.flatnonzero(occludes[:, i] & ~drawn):
                pending[j] -= 1
                if pending[j] == 0:
                    heapq.heappush(heap, (-dist[j], j))
        return order


def render_topdown(scene: Scene, size_px: int = 800, labels: bool = True) -> np.ndarray:
    """North-up map: ground, boxes by colour (taller drawn later, darker outline), landmark labels."""
    if not 64 <= size_px <= 8192:
        raise RenderError(f"size_px {size_px} out of range 64..8192")
    x0, y0, x1, y1 = scene.extent
    img, tf = ground_texture(scene, max(x1 - x0, y1 - y0) / size_px)
    img = np.ascontiguousarray(img)
    for b in sorted(scene.boxes, key=lambda b: b.z_max):
        bx0, by0, _, bx1, by1, _ = b.bounds
        shade = 0.7 + 0.3 * min(b.z_max / 80.0, 1.0)  # taller = brighter roof
        _fill_rect(img, tf, bx0, by0, bx1, by1, tuple(int(c * shade) for c in b.rgb))
        (c0, c1), (r1, r0) = tf.world_to_px(np.array([bx0, bx1]), np.array([by0, by1]))
        cv2.rectangle(img, (int(c0), int(r0)), (int(c1), int(r1)), (30, 30, 30), 1)
    if labels:
        scale = size_px / 1000
        for lm in scene.landmarks:
            text = lm.name.removeprefix("the ")
            top = max((scene.boxes[i].bounds[4] for i in lm.box_ids), default=lm.center[1])
            c, r = tf.world_to_px(lm.center[0], top)
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, 1)
            # Boxed landmarks get their label just north of them; patch landmarks in their middle,
            # or off-centre along the patch where the middle is under a boxed landmark (the bridge).
            if lm.box_ids:
                r = r - 6 * scale
            else:
                c, r = tf.world_to_px(*_free_label_point(scene, lm))
                r = r + th / 2
            org = (int(np.clip(c - tw / 2, 2, size_px - tw - 2)), int(np.clip(r, th + 4, size_px - 4)))
            cv2.rectangle(img, (org[0] - 2, org[1] - th - 3), (org[0] + tw + 2, org[1] + 4), (255, 255, 255), -1)
            cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, (0, 0, 0), max(1, int(scale)), cv2.LINE_AA)
    return img


def _free_label_point(scene: Scene, lm: Landmark) -> tuple[float, float]:
    boxed = [scene.boxes[i].center for other in scene.landmarks if other.box_ids for i in other.box_ids[:1]]
    p = scene.patches[lm.patch_ids[0]]
    cx, cy = p.center
    wide = (p.xmax - p.xmin) >= (p.ymax - p.ymin)
    span = (p.xmax - p.xmin if wide else p.ymax - p.ymin) / 4
    for off in (0.0, -span, span):
        cand = (cx + off, cy) if wide else (cx, cy + off)
        if all(math.dist(cand, b) > 25.0 for b in boxed):
            return cand
    return lm.center
