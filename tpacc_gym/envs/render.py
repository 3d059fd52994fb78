"""rgb_array frames of the ego's neighbourhood drawn with highway-env's road and vehicle graphics
(headless: pygame with SDL's dummy video driver). Imports highway-env and pygame lazily.

The main road is highway-env lane y = 0, the on-ramp lane y = 4 m, drawn from x_on − L_r to the
end of the merging region, which is shaded and labelled "merge zone"; vehicles are coloured by
type: human grey-blue, ACC red, TPACC yellow, ego green. Our x is a vehicle's front;
highway-env draws around its centre. A band above the road reads out the time, the ego's speed,
gap and position relative to the merge, and the safety layer's caps (`Readout`).

Between two 1-s steps, `Renderer.frames` draws `n` frames with every vehicle's position, lane
and speed interpolated linearly (vehicles matched by id; one entering or leaving the road is
drawn only at the step where it is on it), which `envs.video.RecordSmoothVideo` saves at n fps.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

import numpy as np

from tpacc_gym.core.state import MAIN, RAMP, VTYPE_ACC, VTYPE_EXTERNAL, VTYPE_HUMAN, VTYPE_TPACC
from tpacc_gym.extras import require

FEATURE = 'render_mode="rgb_array"'     # what MissingExtra names when pygame/highway-env is missing

LANE_WIDTH_M = 4.0
RENDER_MODES = (None, "rgb_array")
COLORS = {VTYPE_HUMAN: (100, 160, 230), VTYPE_ACC: (220, 50, 50), VTYPE_TPACC: (230, 200, 30),
          VTYPE_EXTERNAL: (50, 200, 0)}
MERGE_ZONE_RGBA = (255, 150, 0, 70)    # the merging region's shade
READOUT_BAND_PX = 44                   # height of the text band above the road
TEXT_RGB = (20, 20, 20)
BAND_RGB = (235, 235, 235)


def check_render_mode(render_mode) -> str | None:
    """`render_mode` if it is one of RENDER_MODES, else ValueError naming the allowed ones."""
    if render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode = {render_mode!r} is not one of {list(RENDER_MODES)}")
    return render_mode


@dataclass(frozen=True)
class Readout:
    """What the frame's text band shows. t: s since the episode's reset; v: m/s; gap: m (None:
    no leader); x_rel: m, the ego's front relative to the merge point x_on; caps: safe-speed
    caps at this step (0 or 1) and in the episode so far; cut: m/s the cap took off the request
    at this step."""

    t: float
    v: float
    gap: float | None
    x_rel: float
    caps: int = 0
    caps_total: int = 0
    cut: float = 0.0

    def lines(self) -> tuple[str, str]:
        """The band's two lines of text."""
        gap = "no leader" if self.gap is None else f"{self.gap:6.1f} m"
        first = (f"t = {self.t:6.1f} s    ego v = {self.v:5.1f} m/s ({self.v * 3.6:5.1f} km/h)"
                 f"    gap = {gap}    x - x_on = {self.x_rel:+8.1f} m")
        cap = f"capped, -{self.cut:.2f} m/s" if self.caps else "not capped"
        second = f"safe-speed cap: {cap} this step, {self.caps_total} in the episode"
        return first, second


def interpolate_readout(a: Readout, b: Readout, s: float) -> Readout:
    """The readout a fraction s ∈ [0, 1] of the way from step a to step b: time, speed, gap
    and position linear, the caps those of b (they happen at b's step)."""
    gap = None if a.gap is None or b.gap is None else a.gap + s * (b.gap - a.gap)
    return replace(b, t=a.t + s * (b.t - a.t), v=a.v + s * (b.v - a.v), gap=gap,
                   x_rel=a.x_rel + s * (b.x_rel - a.x_rel))


@dataclass(frozen=True)
class Snapshot:
    """Vehicles of one realisation at one step, as arrays: vid; x (m, centre of the vehicle);
    y (m, lane centre line: 0 main road, LANE_WIDTH_M ramp); v (m/s); vtype."""

    vid: np.ndarray
    x: np.ndarray
    y: np.ndarray
    v: np.ndarray
    vtype: np.ndarray


def snapshot(sim, b: int, d: float) -> Snapshot:
    """The vehicles of realisation b of `sim` (a core BatchSimulator); d: vehicle length, m."""
    st = sim.state
    parts = []
    for lane in (MAIN, RAMP):
        lo, n = int(st.head[b, lane]), int(st.count[b, lane])
        sl = slice(lo, lo + n)
        y = 0.0 if lane == MAIN else LANE_WIDTH_M
        parts.append((st.vid[b, lane, sl].astype(np.int64), st.x[b, lane, sl] / 100.0 - d / 2.0,
                      np.full(n, y), st.v[b, lane, sl] / 100.0, st.vtype[b, lane, sl]))
    return Snapshot(*(np.concatenate(col) for col in zip(*parts, strict=True)))


def interpolate(a: Snapshot, b: Snapshot, s: float) -> Snapshot:
    """The vehicles a fraction s ∈ [0, 1] of the way from step a to step b: those on the road
    at both steps (matched by vid) at linearly interpolated x, y and v, with b's type; those
    only in b (entered) are drawn where b has them; those only in a (they left the road's end
    in the step) drive on at their speed of step a until s = 1, where they are gone."""
    common, ia, ib = np.intersect1d(a.vid, b.vid, assume_unique=True, return_indices=True)
    new = np.setdiff1d(np.arange(b.vid.size), ib, assume_unique=True)
    gone = (np.setdiff1d(np.arange(a.vid.size), ia, assume_unique=True) if s < 1
            else np.zeros(0, np.int64))

    def mix(pa, pb):
        return np.concatenate([pa[ia] + s * (pb[ib] - pa[ia]), pb[new], pa[gone]])

    x = mix(a.x, b.x)
    x[ia.size + new.size:] += s * a.v[gone]                 # 1 s per step
    return Snapshot(np.concatenate([common, b.vid[new], a.vid[gone]]), x, mix(a.y, b.y),
                    mix(a.v, b.v), np.concatenate([b.vtype[ib], b.vtype[new], a.vtype[gone]]))


class Renderer:
    """Draws realisation b of a simulator around one vehicle, `width` x `height` pixels."""

    def __init__(self, scenario, width: int = 960, height: int = 200, scaling: float = 3.0):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        pygame = require("pygame", "highway", FEATURE)
        require("highway_env", "highway", FEATURE)
        from highway_env.road.lane import LineType, StraightLane
        from highway_env.road.road import Road, RoadNetwork

        pygame.display.init()                 # no audio: headless machines have none
        pygame.font.init()
        self.pygame = pygame
        self.font = pygame.font.Font(None, 20)
        road = scenario.road
        net = RoadNetwork()
        c, s, n = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
        net.add_lane("a", "b", StraightLane([0.0, 0.0], [road.length, 0.0],
                                            line_types=(c, c), width=LANE_WIDTH_M))
        start = road.x_on - road.ramp_length
        net.add_lane("r", "m", StraightLane([start, LANE_WIDTH_M], [road.x_on, LANE_WIDTH_M],
                                            line_types=(n, c), width=LANE_WIDTH_M))
        net.add_lane("m", "e", StraightLane([road.x_on, LANE_WIDTH_M],
                                            [road.x_on + road.merge_length, LANE_WIDTH_M],
                                            line_types=(s, c), width=LANE_WIDTH_M))
        self.road = Road(network=net)
        self.merge_zone = (road.x_on, road.x_on + road.merge_length)
        self.size = (int(width), int(height))
        self.scaling = scaling
        self.d = scenario.kk.d
        self._last: tuple[int, Snapshot, Readout | None] | None = None   # (step, vehicles, text)
        self._centre = np.zeros(2)                      # where the last frame was centred, m

    def forget(self) -> None:
        """Start afresh (at a reset): the next frames are not interpolated from the last ones."""
        self._last = None

    def frame(self, sim, b: int, centre_vid: int, readout: Readout | None = None) -> np.ndarray:
        """(height, width, 3) uint8 picture centred on vehicle `centre_vid` of realisation b,
        with `readout` in the band above the road (None: no band text)."""
        return self.draw(snapshot(sim, b, self.d), centre_vid, readout)

    def frames(self, sim, b: int, centre_vid: int, step: int, readout: Readout | None = None,
               n: int = 10) -> list[np.ndarray]:
        """The frames from the previous call's step to `step` (s of traffic): n frames
        interpolated at fractions 1/n, ..., 1 when the previous call was at step − 1, else one
        frame of the current state (the first call of an episode, or a jump)."""
        now = snapshot(sim, b, self.d)
        last, self._last = self._last, (step, now, readout)
        if last is None or last[0] != step - 1:
            return [self.draw(now, centre_vid, readout)]
        _, before, text = last
        out = []
        for k in range(1, n + 1):
            s = k / n
            mid = interpolate(before, now, s)
            mid_text = (readout if text is None or readout is None
                        else interpolate_readout(text, readout, s))
            out.append(self.draw(mid, centre_vid, mid_text))
        return out

    def draw(self, cars: Snapshot, centre_vid: int, readout: Readout | None) -> np.ndarray:
        """One picture of `cars` centred on vehicle `centre_vid` (where the last picture was
        centred if it is absent: it has left the road)."""
        from highway_env.vehicle.kinematics import Vehicle

        vehicles, centre = [], self._centre
        for vid, x, y, v, vt in zip(cars.vid, cars.x, cars.y, cars.v, cars.vtype,
                                       strict=True):
            car = Vehicle(self.road, [float(x), float(y)], heading=0.0, speed=float(v))
            car.color = COLORS.get(int(vt), COLORS[VTYPE_HUMAN])
            vehicles.append(car)
            if int(vid) == centre_vid:
                centre = np.array([float(x), LANE_WIDTH_M / 2.0])
        self._centre = centre
        return draw_road(self.road, vehicles, centre, self.size, self.scaling,
                         merge_zone=self.merge_zone, font=self.font,
                         lines=readout.lines() if readout is not None else ())


def draw_road(road, vehicles, centre, size=(900, 150), scaling: float = 3.0,
              merge_zone: tuple[float, float] | None = None, font=None,
              lines: tuple[str, ...] = ()) -> np.ndarray:
    """(height, width, 3) uint8 picture of a highway-env road and vehicles (each with .color)
    centred on `centre` (m), headless; `merge_zone` (x from, x to, m): the ramp lane's stretch
    shaded; `lines`: text in a band of READOUT_BAND_PX at the top (with `font`)."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    pg = require("pygame", "highway", FEATURE)
    require("highway_env", "highway", FEATURE)
    from highway_env.road.graphics import RoadGraphics, WorldSurface
    from highway_env.vehicle.graphics import VehicleGraphics

    pg.display.init()
    surface = WorldSurface(size, 0, pg.Surface(size))
    surface.scaling = scaling
    band = READOUT_BAND_PX if lines else 0
    surface.centering_position = [0.5, 0.5 + band / 2.0 / size[1]]
    surface.move_display_window_to(centre)
    RoadGraphics.display(road, surface)
    if merge_zone is not None:
        _shade_merge_zone(pg, surface, merge_zone, font)
    for v in vehicles:
        VehicleGraphics.display(v, surface, offscreen=True)
    if lines:
        pg.draw.rect(surface, BAND_RGB, (0, 0, size[0], band))
        for i, text in enumerate(lines):
            surface.blit(font.render(text, True, TEXT_RGB), (8, 6 + 18 * i))
    return np.transpose(pg.surfarray.array3d(surface), (1, 0, 2)).copy()


def _shade_merge_zone(pg, surface, zone: tuple[float, float], font) -> None:
    """Shade the ramp lane between zone[0] and zone[1] (m) and label it."""
    x0, y0 = surface.pos2pix(zone[0], LANE_WIDTH_M / 2.0)
    x1, y1 = surface.pos2pix(zone[1], 1.5 * LANE_WIDTH_M)
    if x1 < 0 or x0 > surface.get_width():
        return
    shade = pg.Surface((max(x1 - x0, 1), max(y1 - y0, 1)), pg.SRCALPHA)
    shade.fill(MERGE_ZONE_RGBA)
    surface.blit(shade, (x0, y0))
    if font is not None:
        label = font.render("merge zone", True, (255, 205, 120))
        surface.blit(label, (max(x0, 0) + 4, y1 + 2))
