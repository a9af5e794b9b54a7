"""The stand-in's cameras: five ray-cast pinhole views around the ego, stitched like CARLA's.

Part of the embedded driving stand-in (:mod:`sarl.envs.driving.highway`; docs/driving.md).
highway-env has no RGB observation. The stand-in keeps a top-down raster of the whole track
(:class:`TrackRaster`: asphalt, lane markings, shoulders; drawn once with pygame at 5 px/m, with
mip levels) and casts, for every pixel of five pinhole cameras (60 degree fov, yaw
-120/-60/0/60/120, 8 degrees down, 1.7 m up) a ray onto the ground plane
(:class:`PanoramaRenderer`). The rays are a lookup table in the car's frame computed once; per step
they are rotated/translated by the car's pose and gathered from the raster with numpy (no
per-pixel Python). Other cars are 5 x 2 x 1.5 m boxes hit by the same rays (slab test, only on the
columns that can see them). Above the horizon: sky, clouds and a skyline. The scenery
(:mod:`~.scenery`) shows where the raster has no road; the weather's light (:mod:`~.lighting`)
shades everything.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pygame
from highway_env.road.lane import AbstractLane, LineType
from highway_env.road.road import RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from .common import CAMERA_FOV_DEG, CAMERA_HEIGHT_M, CAMERA_PITCH_DEG, CAMERA_YAWS_DEG, tile_views
from .highway_sim import VEHICLE_HEIGHT, RingHighway
from .lighting import Light, lighting
from .scenery import MIP_LEVELS, SKYLINE_BINS, TEX_PX_PER_M, Scenery, mips, noise
from .weather import Weather

# --------------------------------------------------------------------------------------------
# The top-down raster of the track
# --------------------------------------------------------------------------------------------

RASTER_PX_PER_M = 5.0
SHOULDER_M = 1.5


class TrackRaster:
    """Top-down picture of the road (drawn once with pygame) and its mip levels.

    Level ``l`` has ``RASTER_PX_PER_M / 2**l`` px/m. ``rgba[l]`` is ``(H_l, W_l, 4)`` uint8: the road
    colour premultiplied by its coverage, and the coverage of road + shoulder (alpha, 0-255). Where
    the coverage is 0 (and off the raster) the scenery shows.
    """

    def __init__(self, network: RoadNetwork, margin: float = 20.0) -> None:
        lanes: list[AbstractLane] = [
            lane for tos in network.graph.values() for ls in tos.values() for lane in ls
        ]
        pts = np.array([lane.position(s, 0.0) for lane in lanes for s in np.linspace(0, lane.length, 16)])
        lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
        ppm = RASTER_PX_PER_M
        align = 2 ** (MIP_LEVELS - 1)
        w = int(math.ceil((hi[0] - lo[0]) * ppm / align) * align)
        h = int(math.ceil((hi[1] - lo[1]) * ppm / align) * align)
        self.origin, self.ppm, self.size = lo, ppm, (h, w)

        def px(p: np.ndarray) -> tuple[float, float]:
            return (float((p[0] - lo[0]) * ppm), float((p[1] - lo[1]) * ppm))

        def band(
            lane: AbstractLane, lat0: float, lat1: float, s0: float = -0.5, s1: float | None = None
        ) -> list[tuple[float, float]]:
            s1 = lane.length + 0.5 if s1 is None else s1
            s = np.linspace(s0, s1, max(2, int((s1 - s0) / 0.5) + 1))
            a = [px(lane.position(si, lat0)) for si in s]
            b = [px(lane.position(si, lat1)) for si in reversed(s)]
            return a + b

        color = pygame.Surface((w, h))
        mask = pygame.Surface((w, h))
        color.fill((74, 74, 77))
        mask.fill((0, 0, 0))
        for lane in lanes:
            half = lane.width_at(0) / 2
            pygame.draw.polygon(mask, (255, 255, 255), band(lane, -half, half))
            for side, lt in enumerate(lane.line_types):
                if lt != LineType.CONTINUOUS:
                    continue
                sgn = -1 if side == 0 else 1  # line_types[0] is the left (negative lateral) edge
                poly = band(lane, sgn * half, sgn * (half + SHOULDER_M))
                pygame.draw.polygon(mask, (255, 255, 255), poly)
                pygame.draw.polygon(color, (124, 116, 102), poly)
        for lane in lanes:
            half = lane.width_at(0) / 2
            for side, lt in enumerate(lane.line_types):
                sgn = -1 if side == 0 else 1
                if lt == LineType.CONTINUOUS:
                    # The inner edge line is yellow, the outer white (a cue for which side is which).
                    c = (214, 184, 60) if side == 0 else (236, 236, 230)
                    pygame.draw.polygon(color, c, band(lane, sgn * (half - 0.45), sgn * (half - 0.2), 0.0))
                elif lt == LineType.STRIPED:
                    for s0 in np.arange(0.0, lane.length - 1.0, 12.0):  # 4 m dashes every 12 m
                        s1 = min(s0 + 4.0, lane.length)
                        poly = band(lane, sgn * half - 0.1, sgn * half + 0.1, s0, s1)
                        pygame.draw.polygon(color, (236, 236, 230), poly)
        rgb = pygame.surfarray.array3d(color).transpose(1, 0, 2).astype(np.float32)
        cov = pygame.surfarray.array3d(mask)[:, :, 0].T.astype(np.float32) / 255.0
        grain = noise(np.random.default_rng(7), 256, 64, 2)
        reps = (h // 256 + 1, w // 256 + 1)
        rgb *= (0.94 + 0.12 * np.tile(grain, reps)[:h, :w])[..., None]  # asphalt grain
        # Level l: RGB premultiplied by coverage, and coverage, as one uint8 RGBA image (and flat).
        self.rgba: list[np.ndarray] = []
        for p, cov_l in zip(mips(rgb * cov[..., None], MIP_LEVELS), mips(cov, MIP_LEVELS), strict=True):
            self.rgba.append(
                np.clip(np.concatenate([p, 255 * cov_l[..., None]], axis=-1), 0, 255).astype(np.uint8)
            )
        self.rgba_flat = [a.reshape(-1, 4) for a in self.rgba]


@functools.lru_cache(maxsize=4)
def track_raster(ring: RingHighway) -> TrackRaster:
    """The (cached, read-only) raster of ``ring``: drawing it takes a few hundred ms."""
    return TrackRaster(ring.network())


# --------------------------------------------------------------------------------------------
# The five pseudo-cameras
# --------------------------------------------------------------------------------------------

CLOUD_HEIGHT_M = 1200.0
CLOUD_TILE_M = 5000.0
GUST_TILE_M = 160.0
VIEW_RANGE_M = 150.0
CAR_COLORS = np.array(
    [
        (200, 30, 30),
        (30, 60, 160),
        (230, 230, 230),
        (40, 40, 44),
        (150, 150, 156),
        (220, 180, 40),
        (20, 110, 60),
        (110, 20, 40),
        (240, 120, 20),
        (80, 140, 200),
    ],
    dtype=np.float32,
)


class PanoramaRenderer:
    """Five ground-plane pinhole cameras around the ego, rendered from a :class:`TrackRaster`.

    All per-pixel geometry is a lookup table in the car's frame (x forward, y right, z up), laid
    out like the stitched observation, ``(S, 5S)``; :meth:`render` returns ``(S, 5S, 3)`` uint8.
    Ground rays are kept sorted by mip level so each level is one contiguous slice, and every
    texture lookup is a flat ``np.take`` (the per-step cost is a few ms for 35k pixels).
    """

    def __init__(self, size: int, raster: TrackRaster, rng: np.random.Generator) -> None:
        self.size, self.raster = size, raster
        S, h = size, CAMERA_HEIGHT_M
        t = math.tan(math.radians(CAMERA_FOV_DEG) / 2)
        xs = ((np.arange(S) + 0.5) / S * 2 - 1) * t  # to the right
        ys = (1 - (np.arange(S) + 0.5) / S * 2) * t  # up
        p = math.radians(CAMERA_PITCH_DEG)
        views = []
        for yaw in np.radians(CAMERA_YAWS_DEG):
            f = np.array([math.cos(p) * math.cos(yaw), math.cos(p) * math.sin(yaw), math.sin(p)])
            r = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
            u = np.array([-math.sin(p) * math.cos(yaw), -math.sin(p) * math.sin(yaw), math.cos(p)])
            d = f[None, None] + xs[None, :, None] * r[None, None] + ys[:, None, None] * u[None, None]
            views.append(d / np.linalg.norm(d, axis=-1, keepdims=True))
        dirs = tile_views(np.stack(views))  # (S, 5S, 3), the observation's layout
        self.shape = dirs.shape[:2]
        d = dirs.reshape(-1, 3)
        ground = np.nonzero(d[:, 2] < -1e-4)[0]
        g_t = h / -d[ground, 2]  # ray length to the ground
        g_off = d[ground, :2] * g_t[:, None]  # ground point in the car frame
        # Ground footprint of one pixel (m) picks the mip level: ~ dist^2 * pixel angle / height.
        dist = np.linalg.norm(g_off, axis=1)
        foot = dist**2 * (math.radians(CAMERA_FOV_DEG) / S) / h
        level = np.clip(np.floor(np.log2(np.maximum(foot * raster.ppm, 1.0))), 0, MIP_LEVELS - 1)
        order = np.argsort(level, kind="stable")
        self.ground = ground[order]
        self.level_slices = [
            slice(int(np.searchsorted(level[order], lv)), int(np.searchsorted(level[order], lv + 1)))
            for lv in range(MIP_LEVELS)
        ]
        self.g_dir = d[self.ground].astype(np.float32)
        self.g_t = g_t[order].astype(np.float32)
        self.g_off = g_off[order].astype(np.float32)
        self.g_tz_near = ((VEHICLE_HEIGHT - h) / self.g_dir[:, 2]).astype(np.float32)  # box top slab
        g_col = self.ground % self.shape[1]
        self.col_order = np.argsort(g_col, kind="stable")  # ground rays grouped by image column
        self.col_start = np.searchsorted(g_col[self.col_order], np.arange(self.shape[1] + 1))
        self.sky = np.nonzero(d[:, 2] >= -1e-4)[0]
        sd = d[self.sky]
        self.s_dir = sd.astype(np.float32)
        self.s_elev = np.arcsin(np.clip(sd[:, 2], -1, 1)).astype(np.float32)
        self.s_grad = (np.clip(self.s_elev / (np.pi / 2), 0, 1) ** 0.5).astype(np.float32)
        self.s_bins = (np.arctan2(sd[:, 1], sd[:, 0]) / (2 * np.pi) * SKYLINE_BINS).astype(np.float32)
        zc = np.maximum(sd[:, 2], 0.02)
        self.s_cloud = (sd[:, :2] / zc[:, None] * CLOUD_HEIGHT_M).astype(np.float32)  # on the cloud layer
        self.s_cloud_fade = np.clip(self.s_elev / 0.12, 0, 1).astype(np.float32)  # far clouds alias
        self.s_haze = np.exp(-np.maximum(self.s_elev, 0) / 0.35).astype(np.float32)
        az = np.arctan2(dirs[..., 1], dirs[..., 0])
        self.col_az_min, self.col_az_max = az.min(axis=0), az.max(axis=0)
        # Noise shared by all sceneries: clouds (and their shadows on the ground) and gusts.
        self.cloud_tex = noise(rng, 256, 3, 4).ravel()
        self.gust_tex = noise(rng, 64, 4, 3).ravel()
        self.rain_layer = self._rain_layer(rng)

    def _rain_layer(self, rng: np.random.Generator) -> np.ndarray:
        """Streaks (alpha in [0, 1]) on a ``(2S, 5S)`` sheet, scrolled a random amount each frame."""
        H, W = 2 * self.size, self.shape[1]
        layer = np.zeros((H, W), dtype=np.float32)
        n = int(0.015 * H * W)
        r0, c0 = rng.integers(0, H, n), rng.integers(0, W, n)
        length = rng.integers(max(2, self.size // 20), max(4, self.size // 9), n)
        for k in range(int(length.max())):  # loop over streak length, vectorised over streaks
            on = k < length
            rows, cols = (r0 + k) % H, (c0 + k // 4) % W  # slight slant, as if blown by wind
            layer[rows[on], cols[on]] = 0.55 + 0.45 * rng.random(int(on.sum()))
        return layer

    @staticmethod
    def _tile_lookup(tex: np.ndarray, side: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Nearest lookup in a flat periodic ``side x side`` texture at texel coords (u, v)."""
        m = side - 1  # sides are powers of two: & is the periodic wrap
        return np.take(tex, (v.astype(np.int64) & m) * side + (u.astype(np.int64) & m), axis=0)

    def render(
        self,
        pose: tuple[float, float, float],
        others: list[tuple[float, float, float, int]],
        weather: Weather,
        scenery: Scenery,
        time_s: float,
        cloud_offset: np.ndarray,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """One stitched frame.

        Args:
            pose: ego ``(x, y, heading)`` in highway-env world coordinates (m, rad).
            others: ``(x, y, heading, colour index)`` of the other cars.
            weather: current weather (sets light, sky, fog, rain).
            scenery: ground texture and skyline around the road.
            time_s: episode time, s (animates the gusts).
            cloud_offset: ``(2,)`` m, how far the wind has carried the clouds.
            rng: draws the rain streak phase.

        Returns:
            ``(S, 5S, 3)`` uint8, views left to right at yaw -120, -60, 0, 60, 120.
        """
        ex, ey, th = pose
        c, s = math.cos(th), math.sin(th)
        L = lighting(weather)
        off = self.g_off  # ground points of the rays in the car frame -> world
        wx = np.float32(ex) + np.float32(c) * off[:, 0] - np.float32(s) * off[:, 1]
        wy = np.float32(ey) + np.float32(s) * off[:, 0] + np.float32(c) * off[:, 1]
        g, cov = self._ground(wx, wy, scenery)
        self._light_ground(g, cov, wx, wy, L, scenery, time_s, cloud_offset)
        depth = self.g_t.copy()
        sun_e = np.array(  # the sun's direction in the ego frame
            [c * L.sun_dir[0] + s * L.sun_dir[1], -s * L.sun_dir[0] + c * L.sun_dir[1], L.sun_dir[2]]
        )
        self._cars(pose, others, L, sun_e, g, depth)
        # ---- fog over the ground and the cars, by distance --------------------------------------
        f = 1.0 - np.exp(-np.maximum(depth - L.fog_start, 0.0) / np.float32(L.visibility))
        g = g * (1 - f)[:, None] + f[:, None] * L.fog_color[None, :]
        sky = self._sky(pose, L, sun_e, scenery, cloud_offset)
        out = np.empty((self.shape[0] * self.shape[1], 3), dtype=np.float32)
        out[self.ground] = g
        out[self.sky] = sky
        out = out.reshape(*self.shape, 3)
        # ---- rain: streaks in front of everything ------------------------------------------------
        if L.rain > 0.01:
            o = int(rng.integers(0, self.size))
            a = self.rain_layer[o : o + self.size, :, None] * np.float32(0.6 * min(1.0, 1.3 * L.rain))
            streak = (0.6 * L.horizon + 70.0).astype(np.float32)[None, None, :]
            out += a * (streak - out)
        return np.clip(out, 0, 255).astype(np.uint8)

    def _ground(self, wx: np.ndarray, wy: np.ndarray, scenery: Scenery) -> tuple[np.ndarray, np.ndarray]:
        """Unlit colour of the ground rays at world points ``(wx, wy)``: the road raster over the
        scenery texture, one contiguous slice of rays per mip level. Returns ``(rgb, road coverage)``,
        float32 ``(n, 3)`` and ``(n,)``."""
        R = self.raster
        g = np.empty((len(wx), 3), dtype=np.float32)
        cov = np.empty(len(wx), dtype=np.float32)
        for lv, sl in enumerate(self.level_slices):
            if sl.stop <= sl.start:
                continue
            h_l, w_l = R.rgba[lv].shape[:2]
            scale = np.float32(R.ppm / 2**lv)
            # The raster's border is all scenery (coverage 0), so clamping is the right "outside".
            rr = np.clip(((wy[sl] - R.origin[1]) * scale).astype(np.int64), 0, h_l - 1)
            cc = np.clip(((wx[sl] - R.origin[0]) * scale).astype(np.int64), 0, w_l - 1)
            px = np.take(R.rgba_flat[lv], rr * w_l + cc, axis=0).astype(np.float32)
            side = scenery.ground_side[lv]
            ts = np.float32(TEX_PX_PER_M / 2**lv)
            nature = self._tile_lookup(scenery.ground_flat[lv], side, wx[sl] * ts, wy[sl] * ts)
            cv = px[:, 3] * np.float32(1 / 255)
            cov[sl] = cv
            g[sl] = px[:, :3] + (1.0 - cv)[:, None] * nature
        return g, cov

    def _light_ground(
        self,
        g: np.ndarray,
        cov: np.ndarray,
        wx: np.ndarray,
        wy: np.ndarray,
        L: Light,
        scenery: Scenery,
        time_s: float,
        cloud_offset: np.ndarray,
    ) -> None:
        """Gust ripples, a wet road, cloud shadows and the light, applied to ``g`` in place."""
        if scenery.gust > 0:  # wind gusts sweep over grass and leaves: a moving brightness ripple
            gs = np.float32(64 / GUST_TILE_M)
            gust = self._tile_lookup(self.gust_tex, 64, (wx - 9.0 * time_s) * gs, (wy + 4.0 * time_s) * gs)
            amp = 0.28 * scenery.gust * (0.25 + L.wind)
            g *= (1.0 + amp * (gust - 0.5) * (1.0 - cov))[:, None]
        if L.wet > 0:  # a wet road is darker
            g *= (1.0 - 0.38 * L.wet * cov)[:, None]
        # Cloud shadows drift over everything on the ground.
        cs = np.float32(256 / CLOUD_TILE_M)
        shade = self._cloud_density(
            self._tile_lookup(self.cloud_tex, 256, (wx + cloud_offset[0]) * cs, (wy + cloud_offset[1]) * cs),
            L.cloud_cover,
        )
        sun_ground = (L.sun * max(L.sun_dir[2], 0.0) ** 0.5) * (1.0 - 0.85 * shade)
        g *= (L.ambient + 0.75 * sun_ground)[:, None] * L.tint[None, :]

    def _cars(
        self,
        pose: tuple[float, float, float],
        others: list[tuple[float, float, float, int]],
        L: Light,
        sun_e: np.ndarray,
        g: np.ndarray,
        depth: np.ndarray,
    ) -> None:
        """The other cars: boxes hit by the ground rays of the image columns that can see them,
        painted into ``g`` and ``depth`` in place."""
        ex, ey, th = pose
        c, s = math.cos(th), math.sin(th)
        for ox_, oy_, oh, color_idx in others:
            dxw, dyw = ox_ - ex, oy_ - ey
            qx, qy = c * dxw + s * dyw, -s * dxw + c * dyw  # the car's position in the ego frame
            dist = math.hypot(qx, qy)
            if dist > VIEW_RANGE_M:
                continue
            bearing = math.atan2(qy, qx)
            half = math.asin(min(1.0, 3.0 / max(dist, 1e-6))) + 0.02
            cols = np.zeros(self.shape[1], dtype=bool)
            for b in (bearing - 2 * np.pi, bearing, bearing + 2 * np.pi):
                cols |= (self.col_az_max >= b - half) & (self.col_az_min <= b + half)
            idx = np.flatnonzero(cols)
            if idx.size == 0:
                continue
            # Runs of consecutive columns -> slices of the column-grouped ray order.
            breaks = np.flatnonzero(np.diff(idx) > 1)
            starts, ends = np.r_[idx[0], idx[breaks + 1]], np.r_[idx[breaks], idx[-1]] + 1
            sel = np.concatenate(
                [
                    self.col_order[self.col_start[a] : self.col_start[b]]
                    for a, b in zip(starts, ends, strict=True)
                ]
            )
            color = CAR_COLORS[color_idx % len(CAR_COLORS)]
            self._hit_box(sel, qx, qy, oh - th, color, L, sun_e, g, depth)

    def _sky(
        self,
        pose: tuple[float, float, float],
        L: Light,
        sun_e: np.ndarray,
        scenery: Scenery,
        cloud_offset: np.ndarray,
    ) -> np.ndarray:
        """The sky rays' colour, float32 ``(n_sky, 3)``: gradient, clouds, skyline, sun, haze."""
        ex, ey, th = pose
        c, s = math.cos(th), math.sin(th)
        k = self.s_grad
        sky = L.horizon[None, :] * (1 - k)[:, None] + L.zenith[None, :] * k[:, None]
        sc = self.s_cloud
        cs = np.float32(256 / CLOUD_TILE_M)
        cu = (sc[:, 0] * np.float32(c) - sc[:, 1] * np.float32(s) + np.float32(ex + cloud_offset[0])) * cs
        cw = (sc[:, 0] * np.float32(s) + sc[:, 1] * np.float32(c) + np.float32(ey + cloud_offset[1])) * cs
        dens = self._cloud_density(self._tile_lookup(self.cloud_tex, 256, cu, cw), L.cloud_cover)
        dens *= self.s_cloud_fade
        cloud_col = (235.0 - 110.0 * L.cloud_cover) * (L.ambient + 0.5 * L.sun) * L.tint
        sky += dens[:, None] * (cloud_col[None, :] - sky)
        bins = (self.s_bins + np.float32(th / (2 * np.pi) * SKYLINE_BINS)).astype(np.int64) % SKYLINE_BINS
        hill = self.s_elev < np.take(scenery.skyline, bins)
        hill_col = 0.55 * scenery.skyline_color * (L.ambient + 0.6 * L.sun) * L.tint + 0.45 * L.horizon
        sky[hill] = hill_col
        if L.sun_dir[2] > -0.05:  # sun disc and glow, behind the skyline and dimmed by clouds
            cosg = np.maximum(self.s_dir @ sun_e.astype(np.float32), 0.0)
            c2 = cosg * cosg
            c8 = c2 * c2
            c8 *= c8
            glow = (c8 * c8 * c8 * c8 * 0.6 + (cosg > 0.9993) * 1.5) * (1 - 0.9 * L.cloud_cover)  # ~cos^64
            glow[hill] = 0.0
            sky += glow[:, None] * np.array([255.0, 236.0, 200.0], dtype=np.float32)[None, :]
        # Fog and rain haze over the sky, strongest at the horizon.
        fs = min(1.0, 1.2 * (1.0 - min(L.visibility / 1400.0, 1.0))) * self.s_haze
        sky += fs[:, None] * (L.fog_color[None, :] - sky)
        return sky

    @staticmethod
    def _cloud_density(values: np.ndarray, cover: float) -> np.ndarray:
        """Cloud density in [0, 1] from cloud noise ``values`` at cloud ``cover`` (0-1)."""
        lo = np.float32(1.0 - 1.05 * cover)
        return np.clip((values - lo) * np.float32(4.0), 0.0, 1.0) * np.float32(min(1.0, 4.0 * cover))

    def _hit_box(
        self,
        sel: np.ndarray,
        qx: float,
        qy: float,
        rel_heading: float,
        color: np.ndarray,
        L: Light,
        sun_e: np.ndarray,
        g: np.ndarray,
        depth: np.ndarray,
    ) -> None:
        """Slab test of the selected ground rays against one car box; paints hits into ``g``/``depth``."""
        ca, sa = math.cos(rel_heading), math.sin(rel_heading)
        d = self.g_dir[sel]
        dx = ca * d[:, 0] + sa * d[:, 1]  # ray direction in the car's frame
        dy = -sa * d[:, 0] + ca * d[:, 1]
        ox, oy = -(ca * qx + sa * qy), -(-sa * qx + ca * qy)  # the camera in the car's frame
        hl, hw = Vehicle.LENGTH / 2, Vehicle.WIDTH / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            tx1, tx2 = (-hl - ox) / dx, (hl - ox) / dx
            ty1, ty2 = (-hw - oy) / dy, (hw - oy) / dy
        txn, txf = np.minimum(tx1, tx2), np.maximum(tx1, tx2)
        tyn, tyf = np.minimum(ty1, ty2), np.maximum(ty1, ty2)
        tzn, tzf = self.g_tz_near[sel], self.g_t[sel]
        tn = np.maximum(np.maximum(txn, tyn), tzn)
        tf = np.minimum(np.minimum(txf, tyf), tzf)
        hit = (tn <= tf) & (tn > 0) & (tn < depth[sel])
        if not hit.any():
            return
        j = sel[hit]
        tn, txn, tyn, tzn = tn[hit], txn[hit], tyn[hit], tzn[hit]
        # Face normal in the car frame -> ego frame, for sun shading.
        nx = np.where(tn == txn, -np.sign(dx[hit]), 0.0)
        ny = np.where((tn == tyn) & (tn != txn), -np.sign(dy[hit]), 0.0)
        nz = np.where((tn == tzn) & (tn != txn) & (tn != tyn), 1.0, 0.0)
        ne = np.stack([ca * nx - sa * ny, sa * nx + ca * ny, nz], axis=1)
        shade = L.ambient + 0.8 * L.sun * np.maximum(ne @ sun_e, 0.0)
        z = CAMERA_HEIGHT_M + tn * self.g_dir[j, 2]
        glass = (nz == 0) & (z > 0.95)
        base = np.where(glass[:, None], np.array([38.0, 46.0, 58.0])[None, :], color[None, :])
        g[j] = base * shade[:, None] * L.tint[None, :]
        depth[j] = tn
