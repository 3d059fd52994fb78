"""Why the safe-speed law raises q_P where TPACC does not: both laws (and human-only traffic,
for reference) on the same realisations at 20 % share, q_in 2000 veh/h and an on-ramp flow
where TPACC breaks down (q_on 360 veh/h by default: q_sum 2360 veh/h, between TPACC's q_P 2342
and the safe-speed law's 2395).

1. The shown seed: the first seed s >= 0 whose realisation 0 breaks down with TPACC (preset
   `tpacc-kdv-0.6`, the core's native TPACC vehicles) and not with the safe-speed law (preset
   `safe-speed`). Their speed maps side by side on one colour scale, x_on ± 2 km:
   time_space.png.
2. Mechanism numbers over the seeds 0 .. --seeds − 1, every law on the same seeds, inside each
   seed's free-flow window: from 2 min after the on-ramp opens to 2 min before the first
   breakdown of TPACC or human-only traffic on that seed (the same window for every law).
   - the state at the merge: mean speed in the merging region and at the breakdown detector,
     the flow that leaves it (x_on + L_m + 300 m) against the demand q_in + q_on;
   - how the automated vehicles (AVs) brake in the region x_on − 300 m .. x_on + L_m + 300 m
     (main road): share of AV-steps braking, mean and p95 of the braking, braking "by choice"
     (new speed below the cap min(v_free, v_s) by more than CHOICE_TOL_MPS: the law asked for
     less than safety allowed) against "forced" (the cap set the new speed);
   - how they leave the merge: their lag v_ℓ − v behind an accelerating leader and their time
     headway at x_on + L_m + 300 m;
   - merges directly in front of an AV: its speed drop, the time gap it leaves behind the
     merger, the speed drops and lowest speeds of the human vehicles behind it.
   The AVs of both laws run here through the external-control path (TPACC as
   `tpacc_gym.agents.TPACCPolicy`, the same physics as the native vehicles: checked on the shown
   seed),
   so that the safe speed v_s each AV saw is read from its observation row.

    python results/safe_speed/make_time_space.py              # about 1.5 min on 2 cores
    python results/safe_speed/make_time_space.py --plot-only  # figure and table from the data

Writes time_space.npz (the two speed maps), time_space.json (seed search, windows, numbers),
time_space.md (the table), time_space.png and meta_time_space.json (make_safe_speed.py keeps
meta.json).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import tpacc_gym as tg
from tpacc_gym.control.external import (
    C_GAP,
    C_LAG1,
    C_LANE,
    C_V,
    C_V_LEADER,
    C_V_SAFE,
    C_X_REL,
)
from tpacc_gym.control.policy import as_controller
from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.experiments.artefacts import result_parser, run_script
from tpacc_gym.files import save_npz_atomic, write_json_atomic
from tpacc_gym.metrics.breakdown import DEFAULT_CRITERION, detect_breakdowns
from tpacc_gym.metrics.detectors import detector_layout, detector_series, speed_map
from tpacc_gym.plots import plot_speed_map, save_figure, speed_range
from tpacc_gym.training.eval_runs import make_agent

HERE = Path(__file__).resolve().parent
ROAD = tg.RoadParams()
KK = tg.KKParams()
LAWS = {"tpacc": "tpacc-kdv-0.6", "safe": "safe-speed", "human": None}   # None: no AVs
SHOWN = ("tpacc", "safe")
TITLES = {"tpacc": "TPACC, K_Δv = K2 = 0.6", "safe": "safe-speed law, m = 0.05 m/s",
          "human": "human only"}
SHORT = {"tpacc": "TPACC", "safe": "safe-speed law", "human": "human only"}
TPACC_BAND_S = tg.TPACCParams().tau_g       # TPACC adapts its speed where g <= v τ_G
REGION_M = (-300.0, ROAD.merge_length + 300.0)      # x − x_on: where AV braking is scored
MERGE_M = (0.0, ROAD.merge_length)                  # the merging region itself
EXIT_M = ROAD.merge_length + 300.0                  # x − x_on: flow and headways leaving it
DETECTOR_M = DEFAULT_CRITERION.detector_offset      # the breakdown detector, x − x_on
MAP_HALF_M = 2000.0                                 # the figure: x_on ± 2 km
CHOICE_TOL_MPS = 0.1            # new speed below the cap by more: braking by choice (> margin)
START_S = 120                   # the window starts 2 min after the on-ramp opens ...
BEFORE_BREAKDOWN_S = 120        # ... and ends 2 min before the first breakdown (T^(B))
AV_WINDOW_S, FOLLOWER_WINDOW_S = 30, 40   # s after a merge: the AV's and its followers' record
N_FOLLOWERS = 2                 # vehicles behind the AV that are scored
HARD_MPS2 = 1.0                 # "hard": braking harder than the KK drivers' b = 1 m/s²


def scenario(law: str, args, native: bool = True) -> tg.Scenario:
    if LAWS[law] is None:
        return tg.Scenario(q_in=args.q_in, q_on=args.q_on, av_share=0.0)
    kw = make_agent(LAWS[law]).scenario_kwargs() if native else {"av_model": "external"}
    return tg.Scenario(q_in=args.q_in, q_on=args.q_on, av_share=args.share, **kw)


def policy(law: str):
    return None if LAWS[law] is None else make_agent(LAWS[law]).policy


def simulate_native(law: str, args, seed: int) -> tg.SimResult:
    """Realisation 0 of `seed` as the evaluation harness runs the law: core vehicles for
    presets of the core's laws (TPACC), the external path for the others."""
    sc = scenario(law, args)
    external = sc.av_model == "external" and sc.av_share > 0
    return tg.simulate(sc, duration=args.duration, seed=seed,
                       controller=policy(law) if external else None, progress=False)


def run_logged(law: str, args, seed: int) -> dict:
    """Realisation 0 of `seed`, every AV driven through the external path: trajectories, speed
    map, breakdown time and, per observed AV-step, (t, vid, lane, x − x_on, v, gap, v_leader,
    v_safe, v_leader 1 s earlier) of the row the law saw (t: that step's trajectory time)."""
    sc = scenario(law, args, native=False)
    layout = detector_layout(sc, DEFAULT_CRITERION, owner="make_time_space")
    sim = ControlledSimulator(sc, [realisation_rng(seed, 0)], duration=args.duration,
                              detectors_m=layout.positions_m, map_dt=10, map_dx_m=50.0,
                              trajectories=True)
    pol = policy(law)
    ctrl = None if pol is None else as_controller(pol, sc.external.a_max, sc.external.b_max)
    n_warm = sim.kp.n_warm
    cols = [C_LANE, C_X_REL, C_V, C_GAP, C_V_LEADER, C_V_SAFE, C_LAG1]
    log = []
    for n in range(sim.total_steps):
        obs, where = sim.external_observations()
        if obs.shape[0]:
            accel = ctrl(obs)
            if n >= n_warm:
                log.append(np.column_stack([np.full(obs.shape[0], n - n_warm + 1.0),
                                            where[:, 3].astype(float), obs[:, cols]]))
            sim.set_external_accelerations(accel)
        sim.advance(1)
    rec = sim.recorders
    _, speed = detector_series(rec.det_count, rec.det_vsum)
    _, times = detect_breakdowns(speed[:, :, layout.breakdown], DEFAULT_CRITERION)
    rows = sim.trajectories()
    traj = {"t": rows[:, 0], "vid": rows[:, 1], "lane": rows[:, 2], "x": rows[:, 3] / 100.0,
            "v": rows[:, 4] / 100.0, "vtype": rows[:, 5]}
    return {"traj": traj, "log": np.concatenate(log) if log else np.zeros((0, 2 + len(cols))),
            "breakdown_time": None if np.isnan(times[0]) else float(times[0]),
            "speed_map": speed_map(rec.map_vsum[0], rec.map_count[0])}


class Lookup:
    """Trajectory values by (vid, t): NaN where the vehicle has no row."""

    def __init__(self, traj: dict):
        self.span = int(traj["t"].max()) + 2 if traj["t"].size else 1
        key = traj["vid"].astype(np.int64) * self.span + traj["t"].astype(np.int64)
        self.order = np.argsort(key)
        self.key = key[self.order]
        self.traj = traj

    def get(self, name: str, vid, t) -> np.ndarray:
        key = np.asarray(vid, np.int64) * self.span + np.asarray(t, np.int64)
        out = np.full(key.shape, np.nan)
        if self.key.size:
            i = np.clip(np.searchsorted(self.key, key), 0, self.key.size - 1)
            hit = self.key[i] == key
            out[hit] = self.traj[name][self.order[i[hit]]]
        return out


def in_window(t, window) -> np.ndarray:
    return (t >= window[0]) & (t <= window[1])


def av_steps(run: dict, window) -> dict:
    """Per AV-step on the main road in REGION_M: the speed change (m/s in 1 s), how far the new
    speed is below the cap min(v_free, v_s) (m/s), whether TPACC's band g <= v τ_G holds, and
    in the merging region and up to EXIT_M: v_ℓ − v where the leader accelerated."""
    log, look = run["log"], Lookup(run["traj"])
    t, vid, lane, x_rel, v, gap, v_l, v_s, v_l1 = log.T
    keep = (lane == 0) & (x_rel >= REGION_M[0]) & (x_rel <= REGION_M[1]) & in_window(t, window)
    v_new = look.get("v", vid[keep], t[keep])
    ok = np.isfinite(v_new)
    sel = np.flatnonzero(keep)[ok]
    cap = np.minimum(KK.v_free, v_s[sel])
    exit_zone = (x_rel[sel] >= MERGE_M[0]) & (v_l[sel] > v_l1[sel])
    return {"dv": v_new[ok] - v[sel], "below_cap": cap - v_new[ok],
            "band": gap[sel] <= v[sel] * TPACC_BAND_S,
            "lag": (v_l[sel] - v[sel])[exit_zone]}


def state(run: dict, window) -> dict:
    """Per run: mean main-road speed in the merging region and within 100 m of the breakdown
    detector, and the vehicles that cross x_on + EXIT_M (their time headways by type)."""
    tr = run["traj"]
    main = (tr["lane"] == 0) & in_window(tr["t"], window)
    x_rel = tr["x"] - ROAD.x_on
    merge = main & (x_rel >= MERGE_M[0]) & (x_rel <= MERGE_M[1])
    det = main & (np.abs(x_rel - DETECTOR_M) <= 100.0)
    o = np.lexsort((tr["t"], tr["vid"]))
    vid, t, x, lane, vtype = (tr[k][o] for k in ("vid", "t", "x", "lane", "vtype"))
    x_exit = ROAD.x_on + EXIT_M
    c = np.flatnonzero((vid[1:] == vid[:-1]) & (x[:-1] < x_exit) & (x[1:] >= x_exit)
                       & (lane[1:] == 0))
    t_cross = t[c] + (x_exit - x[c]) / (x[c + 1] - x[c])       # interpolated within the step
    k = np.argsort(t_cross)
    t_cross, kind = t_cross[k], vtype[c + 1][k]
    inside = in_window(t_cross, window)
    head = np.diff(t_cross)
    both = inside[1:] & inside[:-1]
    return {"v_merge": float(tr["v"][merge].mean()) if merge.any() else np.nan,
            "v_detector": float(tr["v"][det].mean()) if det.any() else np.nan,
            "flow": 3600.0 * inside.sum() / max(window[1] - window[0], 1),
            "head_av": head[both & (kind[1:] != 0)], "head_human": head[both & (kind[1:] == 0)]}


def merge_events(run: dict, window) -> dict:
    """Every merge in the window (and its follow-up record inside it): the type of the vehicle
    directly behind the merger on the main road right after it, that vehicle's speed drop
    (its speed before the merge minus its lowest in AV_WINDOW_S), its time gaps to the merger
    (s: right after the merge, lowest, after AV_WINDOW_S), and for the N_FOLLOWERS behind it
    their type, speed drop and lowest speed in FOLLOWER_WINDOW_S."""
    tr = run["traj"]
    look = Lookup(tr)
    t, vid, lane, x = tr["t"], tr["vid"], tr["lane"], tr["x"]
    o = np.lexsort((t, vid))
    m = np.flatnonzero((vid[o][1:] == vid[o][:-1]) & (lane[o][:-1] == 1) & (lane[o][1:] == 0))
    firsts = o[m + 1]                               # each merger's first main-road row
    s = np.lexsort((x, lane, t))                    # the order on the road at each time
    rank = np.empty_like(s)
    rank[s] = np.arange(s.size)
    names = ["behind_type", "drop", "gap_0", "gap_min", "gap_end",
             *(f"f{i}_{k}" for i in range(1, N_FOLLOWERS + 1) for k in ("type", "drop", "vmin"))]
    out = {k: [] for k in names}
    for r in firsts:
        t1 = int(t[r])
        if t1 - 1 < window[0] or t1 + FOLLOWER_WINDOW_S > window[1]:
            continue
        chain = []
        for k in range(1, N_FOLLOWERS + 2):         # the vehicle behind, then its followers
            j = rank[r] - k
            if j < 0 or t[s[j]] != t1 or lane[s[j]] != 0:
                break
            chain.append(s[j])
        if not chain:
            continue
        u = int(vid[chain[0]])
        win = np.arange(t1, t1 + AV_WINDOW_S + 1)
        v_u = look.get("v", u, win)
        out["behind_type"].append(int(tr["vtype"][chain[0]]))
        out["drop"].append(float(look.get("v", u, t1 - 1) - np.nanmin(v_u)))
        gap = look.get("x", int(vid[r]), win) - look.get("x", u, win) - KK.d
        time_gap = gap / np.maximum(v_u, 0.5)
        out["gap_0"].append(float(time_gap[0]))
        out["gap_min"].append(float(np.nanmin(time_gap)))
        out["gap_end"].append(float(time_gap[-1]))
        fwin = np.arange(t1, t1 + FOLLOWER_WINDOW_S + 1)
        for i in range(1, N_FOLLOWERS + 1):
            if i < len(chain):
                f = int(vid[chain[i]])
                v_f = look.get("v", f, fwin)
                out[f"f{i}_type"].append(int(tr["vtype"][chain[i]]))
                out[f"f{i}_drop"].append(float(look.get("v", f, t1 - 1) - np.nanmin(v_f)))
                out[f"f{i}_vmin"].append(float(np.nanmin(v_f)))
            else:
                for k, value in (("type", -1), ("drop", np.nan), ("vmin", np.nan)):
                    out[f"f{i}_{k}"].append(value)
    return {k: np.array(v, float) for k, v in out.items()}


def _mean_ci(values) -> dict:
    """Mean and half-width of its 95 % interval over realisations (normal, sd/√n)."""
    a = np.asarray([v for v in values if np.isfinite(v)], float)
    if a.size == 0:
        return {"mean": None, "ci": None, "n": 0}
    ci = 1.96 * a.std(ddof=1) / np.sqrt(a.size) if a.size > 1 else None
    return {"mean": float(a.mean()), "ci": None if ci is None else float(ci), "n": int(a.size)}


def _stats(a) -> dict:
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return {"n": int(a.size), "mean": float(a.mean()) if a.size else None,
            "p95": float(np.percentile(a, 95)) if a.size else None}


def _cat(parts: list[dict], key: str) -> np.ndarray:
    arrays = [p[key] for p in parts if key in p]
    return np.concatenate(arrays) if arrays else np.zeros(0)


def summarise(steps: list[dict], events: list[dict], states: list[dict]) -> dict:
    """One law's numbers: per-realisation means (with 95 % intervals) of the state, pooled
    AV-steps and merge events."""
    res = {"v_merge_mps": _mean_ci([s["v_merge"] for s in states]),
           "v_detector_mps": _mean_ci([s["v_detector"] for s in states]),
           "exit_flow_veh_h": _mean_ci([s["flow"] for s in states]),
           "exit_headway_human_s": _stats(_cat(states, "head_human")),
           "exit_headway_av_s": _stats(_cat(states, "head_av"))}
    dv, below = _cat(steps, "dv"), _cat(steps, "below_cap")
    if dv.size:
        brake = dv < -0.005
        choice = brake & (below > CHOICE_TOL_MPS)
        b = -dv[brake]
        res.update({
            "av_steps": int(dv.size),
            "braking_share": float(brake.mean()),
            "hard_braking_share": float((dv < -HARD_MPS2 + 1e-9).mean()),
            "braking_mean_mps2": float(b.mean()) if b.size else 0.0,
            "braking_p95_mps2": float(np.percentile(b, 95)) if b.size else 0.0,
            "choice_share_of_braking_steps": float(choice.sum() / max(brake.sum(), 1)),
            "choice_share_of_braked_speed": float(-dv[choice].sum() / max(b.sum(), 1e-9)),
            "choice_below_cap_mean_mps": float(below[choice].mean()) if choice.any() else 0.0,
            "in_tpacc_band_share": float(_cat(steps, "band").mean()),
            "lag_behind_accelerating_leader_mps": _stats(_cat(steps, "lag"))})
    ev = {k: _cat(events, k) for k in (events[0] if events else {})}
    if ev and ev["behind_type"].size:
        av = ev["behind_type"] == 3
        hum = ev["behind_type"] == 0
        f1h, f2h = av & (ev["f1_type"] == 0), av & (ev["f2_type"] == 0)
        res.update({
            "merges": int(av.size), "merges_in_front_of_av": int(av.sum()),
            "human_behind_merger_drop_mps": _stats(ev["drop"][hum]),
            "human_behind_merger_f1_drop_mps": _stats(ev["f1_drop"][hum & (ev["f1_type"] == 0)])})
        if av.any():
            res.update({
                "av_drop_mps": _stats(ev["drop"][av]),
                "av_time_gap_at_merge_s": _stats(ev["gap_0"][av]),
                "av_time_gap_min_s": _stats(ev["gap_min"][av]),
                "av_time_gap_after_window_s": _stats(ev["gap_end"][av]),
                "f1_human_drop_mps": _stats(ev["f1_drop"][f1h]),
                "f1_human_vmin_mps": _stats(ev["f1_vmin"][f1h]),
                "f1_human_vmin_below_25_share": float((ev["f1_vmin"][f1h] < 25.0).mean())
                if f1h.any() else None,
                "f2_human_drop_mps": _stats(ev["f2_drop"][f2h]),
                "f2_human_vmin_mps": _stats(ev["f2_vmin"][f2h])})
    return res


def measure(args, q_on: float, seeds: int, full: bool, shown: int | None = None,
            shown_map: np.ndarray | None = None) -> dict:
    """Every law on the seeds 0 .. seeds − 1 at q_on, the same windows for every law: the
    state numbers and, with `full`, the AV-steps and merge events. With `shown`, also whether
    the external TPACC run of that seed gives `shown_map`, the native TPACC speed map."""
    flows = argparse.Namespace(**{**vars(args), "q_on": q_on})
    parts = {law: {"steps": [], "events": [], "states": []} for law in LAWS}
    per_seed, same_physics = [], None
    for seed in range(seeds):
        runs = {law: run_logged(law, flows, seed) for law in LAWS}
        if seed == shown and shown_map is not None:
            same_physics = bool(np.array_equal(runs["tpacc"]["speed_map"], shown_map,
                                               equal_nan=True))
        ends = [runs[law]["breakdown_time"] for law in ("tpacc", "human")]
        ends = [int(e) - BEFORE_BREAKDOWN_S for e in ends if e is not None]
        window = (START_S, min([args.duration, *ends]))
        per_seed.append({"seed": seed, "window_s": list(window),
                         **{f"{law}_breakdown_time_s": runs[law]["breakdown_time"]
                            for law in LAWS}})
        if window[1] - window[0] < FOLLOWER_WINDOW_S:
            continue                                 # breaks down too early to score
        for law, run in runs.items():
            parts[law]["states"].append(state(run, window))
            if full:
                parts[law]["steps"].append(av_steps(run, window))
                parts[law]["events"].append(merge_events(run, window))
    return {"q_on": q_on, "seeds": seeds, "per_seed": per_seed,
            "native_equals_external_tpacc": same_physics,
            "laws": {law: summarise(**p) for law, p in parts.items()}}


def make(args) -> dict:
    # 1. the shown seed: the first one where TPACC breaks down and the safe-speed law does not
    search, shown = [], None
    for seed in range(args.max_seed):
        flags = {law: simulate_native(law, args, seed).breakdown for law in SHOWN}
        search.append({"seed": seed, **flags})
        if flags["tpacc"] and not flags["safe"]:
            shown = seed
            break
    seed_shown = 0 if shown is None else shown
    arrays = {}
    for law in SHOWN:
        r = simulate_native(law, args, seed_shown)
        arrays[f"{law}_speed_map"] = r.speed_map
        arrays["map_times"], arrays["map_positions"] = r.map_times, r.map_positions
        arrays[f"{law}_breakdown_time"] = np.array(
            np.nan if r.breakdown_time is None else r.breakdown_time)
    # 2. the mechanism numbers at q_on; 3. the state alone at the higher on-ramp flows
    main = measure(args, args.q_on, args.seeds, True, seed_shown, arrays["tpacc_speed_map"])
    extra = [measure(args, q, args.extra_seeds, False) for q in _flows(args.extra_q_on)]
    data = {"q_in": args.q_in, "q_on": args.q_on, "share": args.share,
            "duration_s": args.duration, "seeds": args.seeds, "seed_search": search,
            "shown_seed": shown, "region_m": list(REGION_M), "exit_m": EXIT_M,
            "choice_tol_mps": CHOICE_TOL_MPS, **main, "extra": extra}
    save_npz_atomic(args.out / "time_space.npz", **arrays)
    write_json_atomic(args.out / "time_space.json", data, indent=1)
    return {"shown_seed": shown}


def _flows(text: str) -> list[float]:
    return [float(q) for q in str(text).split(",") if q.strip()]


def _fmt(value, digits: int = 2, unit: str = "") -> str:
    if value is None:
        return "–"
    if isinstance(value, dict):
        if value.get("mean") is None:
            return "–"
        text = f"{value['mean']:.{digits}f}"
        if value.get("ci") is not None:
            text += f" ± {value['ci']:.{digits}f}"
        if value.get("p95") is not None:
            text += f" (p95 {value['p95']:.{digits}f})"
        return text + unit
    return f"{value:.{digits}f}{unit}"


def _pct(value) -> str:
    return "–" if value is None else f"{100.0 * value + 0.0:.1f} %"      # no "-0.0 %"


def table(data: dict) -> str:
    laws = data["laws"]
    q_sum = data["q_in"] + data["q_on"]
    windows = [w["window_s"] for w in data["per_seed"]]
    minutes = sum(max(0, b - a) for a, b in windows) / 60.0
    search = data["seed_search"]
    shown = data["shown_seed"]
    seed_text = (f"seed {shown}, the first seed >= 0 whose realisation 0 breaks down with TPACC "
                 f"and not with the safe-speed law (seeds tried: {len(search)})"
                 if shown is not None else
                 f"seed 0: no seed in 0 .. {len(search) - 1} breaks down with TPACC and not "
                 f"with the safe-speed law")
    rows = [
        ("**state at the merge** (per realisation, ± 95 %)", None, None),
        ("mean speed in the merging region (m/s)", "v_merge_mps", "f"),
        ("mean speed at the breakdown detector x_on − 500 m (m/s)", "v_detector_mps", "f"),
        (f"flow leaving it at x_on + {EXIT_M:g} m (veh/h; demand {q_sum:g})",
         "exit_flow_veh_h", "f0"),
        ("time headway there, AVs (s)", "exit_headway_av_s", "f"),
        ("time headway there, human drivers (s)", "exit_headway_human_s", "f"),
        ("**AV braking** in x_on − 300 m .. x_on + L_m + 300 m (pooled AV-steps)", None, None),
        ("AV-steps", "av_steps", "i"),
        ("share of AV-steps braking", "braking_share", "%"),
        ("mean braking of a braking AV-step (m/s²)", "braking_mean_mps2", "f"),
        ("p95 of braking (m/s²)", "braking_p95_mps2", "f"),
        ("share of AV-steps braking harder than 1 m/s²", "hard_braking_share", "%"),
        ("braking AV-steps by choice (new speed > 0.1 m/s below the cap)",
         "choice_share_of_braking_steps", "%"),
        ("share of the braked speed that was by choice", "choice_share_of_braked_speed", "%"),
        ("AV-steps with a gap inside TPACC's band, g ≤ 1.4 v", "in_tpacc_band_share", "%"),
        ("lag v_ℓ − v behind an accelerating leader, x_on .. x_on + L_m + 300 m (m/s)",
         "lag_behind_accelerating_leader_mps", "f"),
        ("**merges directly in front of an AV** (pooled events)", None, None),
        ("merges scored / in front of an AV", "merges", "merges"),
        ("AV speed drop in 30 s after the merge (m/s)", "av_drop_mps", "f"),
        ("  the same for a human driver behind a merger (m/s)",
         "human_behind_merger_drop_mps", "f"),
        ("AV time gap to the merger right after the merge (s)", "av_time_gap_at_merge_s", "f"),
        ("AV time gap to the merger after 30 s (s)", "av_time_gap_after_window_s", "f"),
        ("1st human behind the AV: speed drop in 40 s (m/s)", "f1_human_drop_mps", "f"),
        ("1st human behind the AV: lowest speed (m/s)", "f1_human_vmin_mps", "f"),
        ("1st human behind the AV: share with lowest speed < 25 m/s",
         "f1_human_vmin_below_25_share", "%"),
        ("2nd human behind the AV: lowest speed (m/s)", "f2_human_vmin_mps", "f"),
    ]
    cols = ("tpacc", "safe", "human")
    broke = ", ".join(
        f"{SHORT[c]} {sum(w[c + '_breakdown_time_s'] is not None for w in data['per_seed'])}"
        f"/{len(data['per_seed'])}" for c in cols)
    lines = [f"20 % automated, q_in {data['q_in']:g}, q_on {data['q_on']:g} veh/h, "
             f"{data['seeds']} realisations (seeds 0 .. {data['seeds'] - 1}) per law, the same "
             f"seeds and windows for every law: {minutes:.0f} min of free flow in all "
             f"(from 2 min after the on-ramp opens to 2 min before the first breakdown of "
             f"TPACC or human-only traffic). Time-space figure: {seed_text}; TPACC driven "
             f"natively and through the external path gives the same map there: "
             f"{data['native_equals_external_tpacc']}. Realisations that break down "
             f"within T_ob = {data['duration_s'] / 60:g} min: {broke}.", "",
             "| | " + " | ".join(TITLES[c] for c in cols) + " |", "|---|---|---|---|"]
    for name, key, kind in rows:
        if key is None:
            lines.append(f"| {name} | | | |")
            continue
        cells = []
        for c in cols:
            value = laws[c].get(key)
            if kind == "%":
                cells.append(_pct(value))
            elif kind == "i":
                cells.append("–" if value is None else f"{value:,}")
            elif kind == "merges":
                n_av = laws[c].get("merges_in_front_of_av")
                cells.append("–" if value is None else f"{value} / {n_av}")
            else:
                cells.append(_fmt(value, 0 if kind == "f0" else 2))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if data.get("extra"):
        lines += ["", "**The flow the merge passes in free flow, against the demand** (veh/h, "
                  "mean ± 95 % over realisations; the same windows rule; AV and human time "
                  "headways at x_on + 600 m in s):", "",
                  "| q_on (veh/h) | demand | realisations (free min) | "
                  + " | ".join(TITLES[c] for c in cols) + " |", "|---|---|---|---|---|---|"]
        for point in [{"q_on": data["q_on"], "seeds": data["seeds"],
                       "per_seed": data["per_seed"], "laws": laws}, *data["extra"]]:
            free = sum(max(0, b - a) for a, b in (w["window_s"] for w in point["per_seed"]))
            cells = []
            for c in cols:
                law = point["laws"][c]
                head = (f"; AV {law['exit_headway_av_s']['mean']:.2f}"
                        if law["exit_headway_av_s"]["mean"] is not None else "")
                hum = law["exit_headway_human_s"]["mean"]
                cells.append(f"{_fmt(law['exit_flow_veh_h'], 0)} (human "
                             f"{'–' if hum is None else f'{hum:.2f}'}{head})")
            lines.append(f"| {point['q_on']:g} | {data['q_in'] + point['q_on']:g} | "
                         f"{point['seeds']} ({free / 60:.0f}) | " + " | ".join(cells) + " |")
    lines += ["", "Braking by choice: the AV's new speed is more than 0.1 m/s below "
              "min(v_free, v_s), with v_s the safe speed in its observation row; the safe-speed "
              "law asks for v_s − 0.05 m/s, so by this rule it never brakes by choice. "
              "Command: `python results/safe_speed/make_time_space.py` "
              "(meta_time_space.json)."]
    return "\n".join(lines) + "\n"


def plot(out: Path) -> None:
    from matplotlib.figure import Figure

    d = np.load(out / "time_space.npz")
    data = json.loads((out / "time_space.json").read_text())
    pos = d["map_positions"]
    cols = (pos >= ROAD.x_on - MAP_HALF_M) & (pos < ROAD.x_on + MAP_HALF_M)
    shared = speed_range(*(d[f"{law}_speed_map"][:, cols] for law in SHOWN))
    fig = Figure(figsize=(14, 4.8), layout="constrained")
    seed = data["shown_seed"]
    for ax, law in zip(fig.subplots(1, 2, sharey=True), SHOWN, strict=True):
        tb = float(d[f"{law}_breakdown_time"])
        state_text = "no breakdown" if np.isnan(tb) else f"breakdown at {tb / 60:g} min"
        plot_speed_map(d[f"{law}_speed_map"], d["map_times"], pos, ax=ax,
                       title=f"{TITLES[law]}: {state_text}", x_on_m=ROAD.x_on,
                       merge_end_m=ROAD.x_on + ROAD.merge_length, vmin=shared[0],
                       vmax=shared[1])
        if not np.isnan(tb):
            ax.axvline(tb / 60.0, color="w", linestyle=":", linewidth=1.2)
        ax.set_ylim((ROAD.x_on - MAP_HALF_M) / 1000.0, (ROAD.x_on + MAP_HALF_M) / 1000.0)
    fig.suptitle(f"{100 * data['share']:g} % automated, q_in {data['q_in']:g}, q_on "
                 f"{data['q_on']:g} veh/h, seed {0 if seed is None else seed} (realisation 0); "
                 f"merging region dashed")
    save_figure(fig, out / "time_space.png")


def report(args) -> str:
    data = json.loads((args.out / "time_space.json").read_text())
    text = table(data)
    (args.out / "time_space.md").write_text(text)
    plot(args.out)
    return text


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, seeds=(int, 20, "realisations per law (seeds 0 ..)"),
                           max_seed=(int, 50, "seeds searched for the shown one"),
                           q_in=(float, 2000.0, "main-road inflow, veh/h"),
                           q_on=(float, 360.0, "on-ramp inflow, veh/h"),
                           share=(float, 0.2, "automated share of both inflows"),
                           duration=(int, 1800, "T_ob, s"),
                           extra_q_on=(str, "400,440", "higher on-ramp flows, veh/h, "
                                       "comma-separated: exit flow against demand"),
                           extra_seeds=(int, 10, "realisations per law at each of them"))
    return run_script(parser, argv, "results/safe_speed/make_time_space.py", make, report,
                      meta_file="meta_time_space.json")


if __name__ == "__main__":
    raise SystemExit(main())
