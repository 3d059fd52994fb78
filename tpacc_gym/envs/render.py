"""rgb_array frames of the ego's neighbourhood drawn with highway-env's road and vehicle graphics
(headless: pygame with SDL's dummy video driver). Imports highway-env and pygame lazily.

The main road is highway-env lane y = 0, the on-ramp lane y = 4 m, drawn from x_on − L_r to the
end of the merging region; vehicles are coloured by type: human grey-blue, ACC red, TPACC
yellow, ego green. Our x is a vehicle's front; highway-env draws around its centre.
"""

from __future__ import annotations

import os

import numpy as np

from tpacc_gym.core.state import MAIN, RAMP, VTYPE_ACC, VTYPE_EXTERNAL, VTYPE_HUMAN, VTYPE_TPACC
from tpacc_gym.extras import require

FEATURE = 'render_mode="rgb_array"'     # what MissingExtra names when pygame/highway-env is missing

LANE_WIDTH_M = 4.0
RENDER_MODES = (None, "rgb_array")
COLORS = {VTYPE_HUMAN: (100, 160, 230), VTYPE_ACC: (220, 50, 50), VTYPE_TPACC: (230, 200, 30),
          VTYPE_EXTERNAL: (50, 200, 0)}


def check_render_mode(render_mode) -> str | None:
    """`render_mode` if it is one of RENDER_MODES, else ValueError naming the allowed ones."""
    if render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode = {render_mode!r} is not one of {list(RENDER_MODES)}")
    return render_mode


class Renderer:
    """Draws realisation b of a simulator around one vehicle, `width` x `height` pixels."""

    def __init__(self, scenario, width: int = 900, height: int = 150, scaling: float = 3.0):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        pygame = require("pygame", "highway", FEATURE)
        require("highway_env", "highway", FEATURE)
        from highway_env.road.lane import LineType, StraightLane
        from highway_env.road.road import Road, RoadNetwork

        pygame.display.init()                 # no audio: headless machines have none
        self.pygame = pygame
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
        self.size = (int(width), int(height))
        self.scaling = scaling
        self.d = scenario.kk.d

    def frame(self, sim, b: int, centre_vid: int) -> np.ndarray:
        """(height, width, 3) uint8 picture centred on vehicle `centre_vid` of realisation b."""
        from highway_env.vehicle.kinematics import Vehicle

        st = sim.state
        centre = None
        vehicles = []
        for lane in (MAIN, RAMP):
            lo, n = int(st.head[b, lane]), int(st.count[b, lane])
            for k in range(lo, lo + n):
                x = st.x[b, lane, k] / 100.0 - self.d / 2.0
                y = 0.0 if lane == MAIN else LANE_WIDTH_M
                v = Vehicle(self.road, [x, y], heading=0.0, speed=st.v[b, lane, k] / 100.0)
                v.color = COLORS.get(int(st.vtype[b, lane, k]), COLORS[VTYPE_HUMAN])
                vehicles.append(v)
                if int(st.vid[b, lane, k]) == centre_vid:
                    centre = np.array([x, LANE_WIDTH_M / 2.0])
        return draw_road(self.road, vehicles, centre if centre is not None else np.zeros(2),
                         self.size, self.scaling)


def draw_road(road, vehicles, centre, size=(900, 150), scaling: float = 3.0) -> np.ndarray:
    """(height, width, 3) uint8 picture of a highway-env road and vehicles (each with .color)
    centred on `centre` (m), headless."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    pg = require("pygame", "highway", FEATURE)
    require("highway_env", "highway", FEATURE)
    from highway_env.road.graphics import RoadGraphics, WorldSurface
    from highway_env.vehicle.graphics import VehicleGraphics

    pg.display.init()
    surface = WorldSurface(size, 0, pg.Surface(size))
    surface.scaling = scaling
    surface.move_display_window_to(centre)
    RoadGraphics.display(road, surface)
    for v in vehicles:
        VehicleGraphics.display(v, surface, offscreen=True)
    return np.transpose(pg.surfarray.array3d(surface), (1, 0, 2)).copy()
