"""Disturbance metrics (Figs. 1-2) on hand-made inputs."""

import numpy as np
import pytest

from tpacc_gym.metrics.disturbances import (
    count_dips,
    merge_neighbourhood,
    merge_speed_drops,
    minimum_speed,
    moving_jams,
)


def test_count_dips_counts_separate_episodes():
    assert count_dips([30, 10, 12, 30, 30, 5, 30, 14], 15.0) == 3
    assert count_dips([30, np.nan, 30], 15.0) == 0
    assert count_dips([], 15.0) == 0


def test_minimum_speed_and_moving_jams_on_a_map():
    speed = np.full((4, 5), 30.0)
    speed[1, 2] = 8.0
    speed[3, 2] = 9.0
    speed[0, 4] = 1.0                          # outside the stretch asked for
    x = np.arange(5) * 100.0
    assert minimum_speed(speed, x, 100.0, 400.0) == 8.0
    assert moving_jams(speed, x, 250.0, 15.0) == 2
    with pytest.raises(ValueError, match="no map bin"):
        minimum_speed(speed, x, 1000.0, 2000.0)


def trajectories(rows):
    cols = np.array(rows, float)
    return {"t": cols[:, 0], "vid": cols[:, 1].astype(int), "lane": cols[:, 2].astype(int),
            "x": cols[:, 3], "v": cols[:, 4], "vtype": np.zeros(len(rows), int)}


def test_merge_speed_drops_per_vehicle():
    # vehicle 1 drives the main road through [100, 300] m: enters at 30, dips to 24
    # vehicle 2 merges at t = 2 (lane 1 -> 0) at 20 m/s, dips to 18
    tr = trajectories([
        (1, 1, 0, 80, 30), (2, 1, 0, 110, 30), (3, 1, 0, 136, 26), (4, 1, 0, 160, 24),
        (5, 1, 0, 190, 30), (1, 2, 1, 120, 22), (2, 2, 0, 140, 20), (3, 2, 0, 158, 18),
        (4, 2, 0, 180, 22),
    ])
    md = merge_speed_drops(tr, 100.0, 300.0)
    assert md.vid.tolist() == [1, 2]
    assert md.merged.tolist() == [False, True]
    assert md.drop.tolist() == [6.0, 4.0]          # vehicle 2: 22 on the ramp -> 18
    assert md.largest_drop == 6.0


def test_merge_neighbourhood_orders_leader_merger_followers():
    rows = []
    for t in (1, 2, 3):
        for vid, x in ((10, 500), (11, 450), (12, 400), (13, 350), (14, 300)):
            rows.append((t, vid, 0, x + 30 * t, 30))
        rows.append((t, 99, 1 if t < 2 else 0, 470 + 30 * t, 25))
    tr = trajectories(rows)
    assert merge_neighbourhood(tr, 0.0, n_followers=2) == [10, 99, 11, 12]
    with pytest.raises(ValueError, match="no merge"):
        merge_neighbourhood(tr, 5.0)
