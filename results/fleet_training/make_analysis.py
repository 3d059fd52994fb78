"""Why a learned fleet policy works or not, beside TPACC.

    python results/fleet_training/make_analysis.py --model results/models/<name>/model.zip

1. time_space.png: speed maps of the same realisation (seed 0 of the board's 20 % point,
   q_in 2000 + q_on 320 veh/h, 1800 s) with every automated vehicle driven by the learned
   policy, by TPACC (K_Δv 0.6) and by ACC (K2 0.6).
2. accel_maps.png: the learned policy's acceleration over (gap, Δv) beside TPACC's law and
   their difference, binned over the observations the learned fleet itself met in that
   realisation (speeds 15-30 m/s), so the comparison is on the states that occur.
3. merge.png: the mean of (learned − TPACC) acceleration over the position relative to the
   merge, with and without a merging vehicle beside (`has_other`): what it does at a merge.
Writes analysis.json (the numbers quoted in README.md: RMS and mean difference from TPACC,
share of steps where they differ by more than 0.5 m/s², P(B)-relevant flows of the
realisation) and meta.json into --out.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

from tpacc_gym.experiments.artefacts import result_parser, run_script  # noqa: E402
from tpacc_gym.files import read_json, write_json_atomic  # noqa: E402

HERE = Path(__file__).resolve().parent
A_SCALE = 3.0                          # m/s² per action unit (the action contract, 3 / 3 m/s²)


class Recorder:
    """A policy that keeps every observation it is asked about (float64, default layout)."""

    def __init__(self, policy):
        self.policy, self.seen = policy, []
        self.observation_space = getattr(policy, "observation_space", None)
        self.action_space = getattr(policy, "action_space", None)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.seen.append(np.array(observation, np.float64))
        return self.policy.predict(observation, deterministic=True)


def realisation(av_model: str, policy=None, duration: int = 1800):
    """The board's 20 % point, seed 0, with the AVs as `av_model` (or driven by `policy`)."""
    import tpacc_gym as tg

    sc = tg.Scenario(q_in=2000.0, q_on=320.0, av_share=0.2, av_model=av_model)
    return tg.simulate(sc, duration=duration, seed=0, controller=policy, progress=False)


def make(args) -> dict:
    from tpacc_gym.agents import load_policy, make_policy
    from tpacc_gym.control import observation as ol
    from tpacc_gym.control.policy import DEFAULT_LAYOUT

    learned = Recorder(load_policy(args.model))
    runs = {"learned": realisation("external", learned, args.duration),
            "tpacc": realisation("tpacc", duration=args.duration),
            "acc": realisation("acc", duration=args.duration)}
    obs = np.concatenate(learned.seen)
    a_learned = A_SCALE * np.asarray(learned.policy.predict(obs)[0], np.float64).reshape(-1)
    a_tpacc = A_SCALE * np.asarray(make_policy("tpacc-kdv-0.6").predict(obs)[0],
                                   np.float64).reshape(-1)
    names = ol.feature_names(*DEFAULT_LAYOUT)
    scale = {f[0]: f[2] for f in ol.layout(DEFAULT_LAYOUT[0])}
    col = {n: obs[:, names.index(n)] * scale[n] for n in
           ("v", "gap", "dv", "x_rel_merge", "has_other", "v_safe")}
    diff = a_learned - a_tpacc
    np.savez_compressed(args.out / "analysis_data.npz", a_learned=a_learned, a_tpacc=a_tpacc,
                        **col, **{f"{k}_speed_map": r.speed_map for k, r in runs.items()},
                        map_times=runs["tpacc"].map_times,
                        map_positions=runs["tpacc"].map_positions)
    return {"model": str(args.model), "observations": int(obs.shape[0]),
            "rms_difference_mps2": float(np.sqrt(np.mean(diff ** 2))),
            "mean_difference_mps2": float(diff.mean()),
            "share_differing_by_0.5_mps2": float(np.mean(np.abs(diff) > 0.5)),
            "breakdown": {k: r.breakdown for k, r in runs.items()},
            "breakdown_time_s": {k: r.breakdown_time for k, r in runs.items()},
            "cap_share": {k: r.served["cap_share"] for k, r in runs.items()}}


def _binned(x, y, z, xe, ye):
    """Mean of z in the bins (xe, ye) of (x, y); NaN where a bin holds fewer than 5."""
    n, _, _ = np.histogram2d(x, y, (xe, ye))
    s, _, _ = np.histogram2d(x, y, (xe, ye), weights=z)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n >= 5, s / n, np.nan)


def report(args) -> str:
    from matplotlib.figure import Figure

    import tpacc_gym as tg
    from tpacc_gym.plots import plot_speed_map, save_figure, speed_range

    d = np.load(args.out / "analysis_data.npz")
    road = tg.RoadParams()
    fig = Figure(figsize=(14, 4), layout="constrained")
    panels = (("learned", "learned policy drives the AVs"), ("tpacc", "TPACC (K_Δv 0.6)"),
              ("acc", "ACC (K2 0.6)"))
    vmin, vmax = speed_range(*(d[f"{key}_speed_map"] for key, _ in panels))   # one scale
    for ax, (key, title) in zip(fig.subplots(1, 3), panels, strict=True):
        plot_speed_map(d[f"{key}_speed_map"], d["map_times"], d["map_positions"], ax=ax,
                       title=f"20 % AVs, seed 0: {title}", x_on_m=road.x_on,
                       merge_end_m=road.x_on + road.merge_length, vmin=vmin, vmax=vmax)
    save_figure(fig, args.out / "time_space.png")

    sel = (d["v"] > 15) & (d["v"] < 30)
    ge, de = np.linspace(0, 80, 33), np.linspace(-6, 6, 25)
    maps = [_binned(d["gap"][sel], d["dv"][sel], d[k][sel], ge, de)
            for k in ("a_learned", "a_tpacc")]
    fig = Figure(figsize=(14, 4), layout="constrained")
    axes = fig.subplots(1, 3)
    for ax, m, title, cmap, lim in zip(
            axes, [*maps, maps[0] - maps[1]],
            ("learned policy", "TPACC (K_Δv 0.6)", "learned − TPACC"),
            ("coolwarm", "coolwarm", "PiYG"), (3.0, 3.0, 1.5), strict=True):
        im = ax.pcolormesh(ge, de, m.T, cmap=cmap, vmin=-lim, vmax=lim)
        ax.set_xlabel("gap (m)")
        ax.set_ylabel("Δv = v_leader − v (m/s)")
        ax.set_title(f"{title}: mean acceleration, m/s² (15 < v < 30 m/s)", fontsize=9)
        fig.colorbar(im, ax=ax)
    save_figure(fig, args.out / "accel_maps.png")

    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    xe = np.linspace(-2000, 1500, 36)
    diff = d["a_learned"] - d["a_tpacc"]
    for other, label in ((0.0, "no merging vehicle beside"), (1.0, "a merging vehicle beside")):
        m = d["has_other"] == other
        n, _ = np.histogram(d["x_rel_merge"][m], xe)
        s, _ = np.histogram(d["x_rel_merge"][m], xe, weights=diff[m])
        with np.errstate(invalid="ignore", divide="ignore"):
            ax.plot(0.5 * (xe[1:] + xe[:-1]), np.where(n >= 20, s / n, np.nan), "o-", ms=3,
                    label=label)
    ax.axhline(0, color="k", lw=0.8)
    ax.axvspan(0, road.merge_length, color="0.9", label="merging region")
    ax.set_xlabel("position relative to the merge start (m)")
    ax.set_ylabel("mean learned − TPACC acceleration (m/s²)")
    ax.legend(fontsize=8)
    save_figure(fig, args.out / "merge.png")

    meta = read_json(args.out / "meta.json", "analysis record")
    summary = {k: meta[k] for k in ("model", "observations", "rms_difference_mps2",
                                    "mean_difference_mps2", "share_differing_by_0.5_mps2",
                                    "breakdown", "breakdown_time_s", "cap_share")}
    write_json_atomic(args.out / "analysis.json", summary, indent=1)
    return "\n".join(f"{k}: {v}" for k, v in summary.items())


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, model=(Path, None, "the learned model (.zip)"),
                           duration=(int, 1800, "observation time of the realisation, s"))
    args = parser.parse_known_args(argv)[0]
    if args.model is None and not args.plot_only:
        parser.error("--model is required (the learned model to analyse)")
    return run_script(parser, argv, "results/fleet_training/make_analysis.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
