"""Direct policy search on common random numbers: CMA-ES (the `cma` package) and augmented
random search (ARS, Mania et al. 2018, "Simple random search provides a competitive approach
to reinforcement learning", V1-t) over deterministic policies, scored on the board's own
criteria (issue "Learning that reaches the bar", item 2). `tpacc-gym train --algo cmaes` or
`--algo ars` runs it; settings come from `tpacc_gym/training/hyperparams/<algo>.yml`.

- **Policies** (`SearchSettings.policy`): "mlp", the MLP actor of the default observation
  (hidden layers `hidden`, tanh), exported as the `.npz` actor `load_policy` reads; or "law",
  the structured law of `tpacc_gym.agents.law` (9 parameters, starting at the safe-speed law).
- **Common random numbers.** Every candidate of generation k (and its mean) is scored on the
  same realisations: seed `seed_base + k` (the human drivers' noise does not depend on the AV
  law). Each generation has a fresh seed block; seeds 0 (the board) and 1 (the quick board)
  are refused.
- **The objective** J (higher is better), from the board's criteria:
  J = S(20 %) + low_weight · S(2 %) − override_weight · override
      − cap_weight · max(0, cap − cap_free)
      − throttle_weight · (throttled points) − shortfall_weight · shortfall
      − envelope_weight · max(0, env − env_free)
      − gain_weight · max(0, gain − gain_free),
  S the mean over the flows and runs of the time to breakdown / T_ob (1 without breakdown: a
  smoother surrogate of 1 − P(B)), override the m/s the safe speed took off the requests per
  AV-step at the 20 % flows (graded: a request far above the cap costs more than one just
  above it, so a floor-it-like start has a slope down to the cap), cap the share of AV-steps
  capped there, shortfall the mean over runs and flows of max(0, 1 − downstream flow / its
  demand) (a graded form of throttling: a starved road is a slope to climb, not a plateau),
  env the share of AV-steps outside the safety envelope (`metrics.safety`, one
  realisation with trajectories at the first 20 % flow), gain the quick string-stability gain
  (4 followers, 3 frequencies).
- **Running it.** Candidates are scored in parallel on spawned local processes (`workers`).
  Each scored candidate is appended to `<out>/search/gen<k>.jsonl` as it finishes and the
  optimizer's state is written after each generation (`state.pkl`, with numpy's global
  generator state, which pycma draws from), so a killed search resumes with `--resume`, redoes
  nothing that finished and asks the very candidates an uninterrupted run would. TensorBoard
  (`<out>/tb`, if tensorboard is installed): J and each part, for the generation's best
  candidate and for its mean.
- **The result.** `<out>/policy.npz`: the generation mean with the best J on its own seeds
  (the policy to put on the board); `<out>/search.json`: every generation's summary;
  `<out>/train.json` as `tpacc-gym train` writes.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import multiprocessing
import pickle
import time
from pathlib import Path

import numpy as np

from tpacc_gym.core.params import check_choice, check_number
from tpacc_gym.files import atomic_path, write_atomic, write_json_atomic

SEARCH_ALGORITHMS = ("cmaes", "ars")
POLICIES = ("mlp", "law")
RESERVED_SEEDS = (0, 1)             # the board's and the quick board's realisations
ZOO_KEY = "TPACC-Fleet-v0"          # the settings' key in a hyperparameter file
PARTS = ("objective", "survival", "pb", "survival_low", "pb_low", "cap_share", "override",
         "throttled", "shortfall", "envelope_share", "gain")


@dataclasses.dataclass(frozen=True)
class SearchSettings:
    """What a policy search runs. Flows veh/h, times s, accelerations m/s².

    policy: "mlp" or "law"; hidden: the MLP's hidden layer sizes (0..3 layers of 1..64; none:
    the linear actor of Mania et al., one layer from the observation to the action);
    population: candidates per generation (CMA-ES; ARS: directions, 2 evaluations each), 2..256;
    sigma0: CMA-ES's initial step (MLP weights; the law's in units of `law.PARAM_SCALES`) or
    ARS's exploration noise ν; step_size: ARS's α; top: ARS's best directions b (None: all);
    generations: 1..10⁵; runs: realisations per flow, 2..1000; q_in, q_ons, share: the 20 %
    flows scored; low_share, low_q_ons, low_weight: the 2 % term (weight 0: left out);
    duration: T_ob; seed_base: generation k's seed is seed_base + k (never 0 or 1);
    init_scale: sd of the MLP's initial weights; init_bias: its output bias (action units, in
    [-1, 1]: +0.3 asks for about +0.9 m/s² everywhere, as PPO's fleet runs start); the
    weights and free levels of the penalties;
    workers: parallel processes (None: all cores)."""

    policy: str = "mlp"
    hidden: tuple[int, ...] = (8,)
    population: int = 12
    sigma0: float = 0.3
    step_size: float = 0.02
    top: int | None = None
    generations: int = 30
    runs: int = 24
    q_in: float = 2000.0
    q_ons: tuple[float, ...] = (380.0, 400.0)
    share: float = 0.2
    low_share: float = 0.02
    low_q_ons: tuple[float, ...] = (320.0,)
    low_weight: float = 0.25
    duration: int = 1800
    seed_base: int = 1000
    init_scale: float = 0.1
    init_bias: float = 0.3
    override_weight: float = 10.0
    cap_weight: float = 1.0
    cap_free: float = 0.01
    throttle_weight: float = 1.0
    shortfall_weight: float = 5.0
    envelope_weight: float = 5.0
    envelope_free: float = 0.015
    gain_weight: float = 5.0
    gain_free: float = 1.005
    workers: int | None = None

    def __post_init__(self):
        check_choice("SearchSettings", "policy", self.policy, POLICIES)
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "q_ons", tuple(float(q) for q in self.q_ons))
        object.__setattr__(self, "low_q_ons", tuple(float(q) for q in self.low_q_ons))
        if len(self.hidden) > 3:
            raise ValueError(f"SearchSettings.hidden = {self.hidden} must hold 0 to 3 layers")
        for h in self.hidden:
            check_number("SearchSettings", "hidden", h, 1, 64, integer=True)
        check_number("SearchSettings", "population", self.population, 2, 256, integer=True)
        check_number("SearchSettings", "sigma0", self.sigma0, 0.0, 10.0, low_open=True)
        check_number("SearchSettings", "step_size", self.step_size, 0.0, 10.0, low_open=True)
        if self.top is not None:
            check_number("SearchSettings", "top", self.top, 1, self.population, integer=True)
        check_number("SearchSettings", "generations", self.generations, 1, 10**5, integer=True)
        check_number("SearchSettings", "runs", self.runs, 2, 1000, integer=True)
        check_number("SearchSettings", "q_in", self.q_in, 0.0, 3600.0)
        if not self.q_ons:
            raise ValueError("SearchSettings.q_ons must hold at least one flow")
        for q in self.q_ons + self.low_q_ons:
            check_number("SearchSettings", "q_ons", q, 0.0, 3600.0)
        check_number("SearchSettings", "share", self.share, 0.0, 1.0, low_open=True)
        check_number("SearchSettings", "low_share", self.low_share, 0.0, 1.0, low_open=True)
        check_number("SearchSettings", "duration", self.duration, 60, 7200, integer=True)
        check_number("SearchSettings", "seed_base", self.seed_base, 2, 2**31 - 10**5 - 1,
                     integer=True)
        for f in ("low_weight", "init_scale", "override_weight", "cap_weight", "cap_free",
                  "throttle_weight", "shortfall_weight", "envelope_weight", "envelope_free",
                  "gain_weight"):
            check_number("SearchSettings", f, getattr(self, f), 0.0, 1000.0)
        check_number("SearchSettings", "gain_free", self.gain_free, 0.5, 2.0)
        check_number("SearchSettings", "init_bias", self.init_bias, -1.0, 1.0)
        if self.workers is not None:
            check_number("SearchSettings", "workers", self.workers, 1, 256, integer=True)

    def generation_seed(self, k: int) -> int:
        """The seed of generation k's realisations (never the boards' 0 or 1)."""
        seed = self.seed_base + int(k)
        assert seed not in RESERVED_SEEDS
        return seed


def settings_from(data: dict, where: str) -> SearchSettings:
    """SearchSettings from a hyperparameter file's entry: unknown keys are an error naming
    them and the allowed ones."""
    names = {f.name for f in dataclasses.fields(SearchSettings)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed {sorted(names)}")
    return SearchSettings(**data)


# --- policies as parameter vectors -----------------------------------------------------------

def mlp_shapes(hidden: tuple[int, ...]) -> list[tuple[tuple[int, int], tuple[int]]]:
    """(W shape, b shape) of each layer of the MLP actor."""
    from tpacc_gym.control.policy import expected_shape

    sizes = [expected_shape()[0], *hidden, 1]
    return [((o, i), (o,)) for i, o in zip(sizes[:-1], sizes[1:], strict=True)]


def dimension(s: SearchSettings) -> int:
    """Number of searched parameters."""
    if s.policy == "law":
        from tpacc_gym.agents.law import PARAMS

        return len(PARAMS)
    return sum(w[0] * w[1] + b[0] for w, b in mlp_shapes(s.hidden))


def search_basis() -> np.ndarray:
    """T (F, F): the inputs the search's first layer weighs, z = T x, from the observation x.
    Differences to the own speed in m/s (v_ℓ − v, v_s − v, v_other − v, the leader's speed
    changes v_ℓ,k − v_ℓ), the other features as observed (O(1)). A vector's first-layer weights
    W' act on z; the MLP shipped has W0 = W' T, a plain MLP on the observation. The search's
    coordinates are only better conditioned: the safe-speed law is a weight of order 1 on
    v_s − v here, where it is two weights of order 30 of opposite sign on the observation."""
    from tpacc_gym.control import observation as obs_layout
    from tpacc_gym.control.policy import DEFAULT_LAYOUT

    names = obs_layout.feature_names(*DEFAULT_LAYOUT)
    scale = {f[0]: f[2] for f in obs_layout.layout(DEFAULT_LAYOUT[0])}
    col = {n: i for i, n in enumerate(names)}
    t = np.eye(len(names))
    def diff(row: str, a: str, b: str) -> None:         # z_row = x_a·s_a − x_b·s_b, m/s
        t[col[row]] = 0.0
        t[col[row], col[a]] += scale[a]
        t[col[row], col[b]] -= scale[b]
    diff("v_leader", "v_leader", "v")
    diff("v_safe", "v_safe", "v")
    diff("other_v", "other_v", "v")
    for k in range(1, 8):
        if f"v_leader_lag{k}" in col:
            diff(f"v_leader_lag{k}", f"v_leader_lag{k}", "v_leader")
    t[col["dv"]] = 0.0
    t[col["dv"], col["dv"]] = scale["dv"]
    return t


def to_layers(x: np.ndarray, hidden: tuple[int, ...]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The MLP's layers [(W, b), ...] of a flat parameter vector, the first layer's weights
    mapped from the search's inputs to the observation (W0 = W' T, `search_basis`)."""
    layers, k = [], 0
    for (o, i), (n,) in mlp_shapes(hidden):
        w = x[k:k + o * i].reshape(o, i)
        k += o * i
        layers.append((w, x[k:k + n]))
        k += n
    w0, b0 = layers[0]
    layers[0] = (w0 @ search_basis(), b0)
    return layers


def law_params(x: np.ndarray) -> dict:
    """The law's parameters of a search vector (in units of `PARAM_SCALES` around the
    safe-speed start)."""
    from tpacc_gym.agents.law import PARAM_SCALES, PARAMS, SAFE_SPEED_START

    return {k: SAFE_SPEED_START[k] + PARAM_SCALES[k] * float(v)
            for k, v in zip(PARAMS, x, strict=True)}


def policy_of(x: np.ndarray, s: SearchSettings, name: str = "candidate"):
    """The policy of a search vector."""
    if s.policy == "law":
        from tpacc_gym.agents.law import LawPolicy

        return LawPolicy(law_params(x), name=name)
    from tpacc_gym.agents.mlp import MLPPolicy

    return MLPPolicy(to_layers(np.asarray(x, float), s.hidden), "tanh", name=name)


def initial_vector(s: SearchSettings, seed: int) -> np.ndarray:
    """Where the search starts: the law at the safe-speed law (zeros); the MLP at small random
    weights (sd init_scale, seeded)."""
    if s.policy == "law":
        return np.zeros(dimension(s))
    x = np.random.default_rng(seed).normal(0.0, s.init_scale, dimension(s))
    x[-1] = s.init_bias                                # the output layer's bias, last
    return x


def save_policy(x: np.ndarray, s: SearchSettings, path: Path, source: str) -> Path:
    """The policy of vector x as an .npz file `load_policy` reads."""
    if s.policy == "law":
        from tpacc_gym.agents.law import save_law

        return save_law(path, law_params(x), source=source)
    from tpacc_gym.agents.mlp import save_mlp

    return save_mlp(path, to_layers(np.asarray(x, float), s.hidden), "tanh", source=source)


# --- the objective -----------------------------------------------------------------------------

def _survival(est, duration: int) -> float:
    """Mean over runs of (time to breakdown, or T_ob) / T_ob."""
    t = np.asarray(est.breakdown_times, float)
    return float(np.mean(np.where(np.isnan(t), 1.0, np.clip(t, 0.0, duration) / duration)))


def _override_per_step(est) -> float:
    """m/s the safe speed took off the AVs' requests per AV-step, pooled over the runs."""
    sv = est.served
    capped = np.asarray(sv["av_capped"], float)
    over = np.nansum(np.asarray(sv["override_mps"], float) * capped)
    return float(over / max(1.0, float(np.sum(sv["av_steps"]))))


def _points(policy, s: SearchSettings, share: float, q_ons, seed: int) -> dict[str, list]:
    """Per flow of `q_ons` at `share`: survival, P(B), cap share, override per AV-step,
    throttled, shortfall (lists, one value per flow) of `s.runs` realisations of `seed`."""
    import tpacc_gym as tg

    out = {k: [] for k in ("survival", "pb", "cap", "override", "throttled", "shortfall")}
    for q_on in q_ons:
        sc = tg.Scenario(q_in=s.q_in, q_on=q_on, av_share=share, av_model="external")
        est = tg.breakdown_probability(sc, runs=s.runs, duration=s.duration, seed=seed,
                                       controller=policy, progress=False)
        out["survival"].append(_survival(est, s.duration))
        out["pb"].append(est.p)
        out["cap"].append(float(np.mean(est.served["cap_share"])))
        out["override"].append(_override_per_step(est))
        out["throttled"].append(int(bool(est.throttled)))
        out["shortfall"].append(_shortfall(est))
    return out


def _shortfall(est) -> float:
    """Mean over runs of max(0, 1 − downstream flow / downstream demand)."""
    flow = np.asarray(est.served["flow_down_veh_h"], float)
    demand = np.asarray(est.served["demand_down_veh_h"], float)
    return float(np.mean(np.clip(1.0 - flow / np.maximum(demand, 1e-9), 0.0, 1.0)))


def score(x: np.ndarray, s: SearchSettings, seed: int) -> dict:
    """J and its parts (`PARTS`) of vector x on the realisations of `seed`, with timings
    (kernel_s: simulation, policy_s: the policy's forward passes)."""
    import tpacc_gym as tg
    from tpacc_gym.metrics.safety import step_safety, trajectory_steps
    from tpacc_gym.metrics.string_stability import string_stability

    t0 = time.perf_counter()
    policy = _Timed(policy_of(np.asarray(x, float), s))
    high = _points(policy, s, s.share, s.q_ons, seed)
    low = _points(policy, s, s.low_share, s.low_q_ons if s.low_weight > 0 else (), seed)
    surv, pbs, caps, over = (high[k] for k in ("survival", "pb", "cap", "override"))
    low_surv, low_pb = low["survival"], low["pb"]
    throttled = sum(high["throttled"]) + sum(low["throttled"])
    short = high["shortfall"] + low["shortfall"]
    sc = tg.Scenario(q_in=s.q_in, q_on=s.q_ons[0], av_share=s.share, av_model="external")
    r = tg.simulate(sc, duration=s.duration, seed=seed, run=0, trajectories=True,
                    controller=policy, progress=False)
    with np.errstate(invalid="ignore"):      # DRAC's p99 between two infinite values (g = 0)
        envelope = step_safety(trajectory_steps(r.trajectories, sc.kk.d, (1, 2, 3)))
    gain = string_stability(policy, n_vehicles=4, omegas=(0.1, 0.2, 0.4)).gain
    parts = {"survival": float(np.mean(surv)), "pb": float(np.mean(pbs)),
             "survival_low": float(np.mean(low_surv)) if low_surv else None,
             "pb_low": float(np.mean(low_pb)) if low_pb else None,
             "cap_share": float(np.mean(caps)), "override": float(np.mean(over)),
             "throttled": int(throttled),
             "shortfall": float(np.mean(short)),
             "envelope_share": float(envelope["envelope_share"]), "gain": float(gain)}
    parts["objective"] = objective(parts, s)
    wall = time.perf_counter() - t0
    return {**parts, "seconds": wall, "policy_s": policy.seconds,
            "kernel_s": wall - policy.seconds}


def objective(parts: dict, s: SearchSettings) -> float:
    """J of a candidate's parts (see the module docstring)."""
    j = parts["survival"]
    if parts.get("survival_low") is not None:
        j += s.low_weight * parts["survival_low"]
    j -= s.override_weight * parts.get("override", 0.0)
    j -= s.cap_weight * max(0.0, parts["cap_share"] - s.cap_free)
    j -= s.throttle_weight * parts["throttled"]
    j -= s.shortfall_weight * parts.get("shortfall", 0.0)
    j -= s.envelope_weight * max(0.0, parts["envelope_share"] - s.envelope_free)
    j -= s.gain_weight * max(0.0, parts["gain"] - s.gain_free)
    return float(j)


class _Timed:
    """A policy whose forward passes are timed (seconds)."""

    def __init__(self, policy):
        self.policy, self.seconds = policy, 0.0
        self.name = getattr(policy, "name", "policy")
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        t0 = time.perf_counter()
        out = self.policy.predict(observation, state, episode_start, deterministic)
        self.seconds += time.perf_counter() - t0
        return out


def _score_task(args) -> dict:
    x, settings, seed = args
    return score(np.asarray(x, float), SearchSettings(**settings), seed)


def _worker_init() -> None:
    from tpacc_gym.processes import die_with_parent

    die_with_parent()


# --- the optimisers ------------------------------------------------------------------------------

class CMAES:
    """pycma's CMA-ES maximising J (it minimises −J); its state is the pickled strategy."""

    def __init__(self, x0: np.ndarray, s: SearchSettings, seed: int):
        import cma

        self.es = cma.CMAEvolutionStrategy(
            list(x0), s.sigma0, {"popsize": s.population, "seed": seed + 1, "verbose": -9})

    def ask(self) -> list[np.ndarray]:
        return [np.asarray(c, float) for c in self.es.ask()]

    def mean(self) -> np.ndarray:
        return np.asarray(self.es.mean, float)

    def tell(self, candidates, values) -> None:
        self.es.tell([list(c) for c in candidates], [-float(v) for v in values])


class ARS:
    """Augmented random search V1-t (Mania et al. 2018): θ ← θ + α / (b σ_R) Σ_top (J₊ − J₋) δ,
    with δ ~ N(0, I), J± = J(θ ± ν δ), the b best directions by max(J₊, J₋) and σ_R the sd of
    their 2b values. The candidates of a generation are θ ± ν δ_i, i < population."""

    def __init__(self, x0: np.ndarray, s: SearchSettings, seed: int):
        self.theta = np.asarray(x0, float).copy()
        self.rng = np.random.default_rng(seed + 1)
        self.nu, self.alpha = s.sigma0, s.step_size
        self.top = s.top or s.population
        self.n = s.population
        self.deltas = None

    def ask(self) -> list[np.ndarray]:
        self.deltas = self.rng.standard_normal((self.n, self.theta.size))
        return ([self.theta + self.nu * d for d in self.deltas]
                + [self.theta - self.nu * d for d in self.deltas])

    def mean(self) -> np.ndarray:
        return self.theta.copy()

    def tell(self, candidates, values) -> None:
        v = np.asarray(values, float)
        plus, minus = v[:self.n], v[self.n:]
        best = np.argsort(-np.maximum(plus, minus), kind="stable")[:self.top]
        sd = np.std(np.concatenate([plus[best], minus[best]]))
        if sd > 0:
            step = (plus[best] - minus[best]) @ self.deltas[best]
            self.theta = self.theta + self.alpha / (self.top * sd) * step


OPTIMISERS = {"cmaes": CMAES, "ars": ARS}


# --- the run -----------------------------------------------------------------------------------

@dataclasses.dataclass
class SearchRun:
    """The files of a search under `out`."""

    out: Path

    @property
    def folder(self) -> Path:
        return self.out / "search"

    def journal(self, k: int) -> Path:
        return self.folder / f"gen{k}.jsonl"

    @property
    def state(self) -> Path:
        return self.folder / "state.pkl"

    @property
    def summary(self) -> Path:
        return self.out / "search.json"


def _read_journal(path: Path) -> dict[int, dict]:
    """Scored candidates of one generation by index (a line cut short by a kill is dropped)."""
    done = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            done[int(row["index"])] = row
    return done


def _save_state(run: SearchRun, opt, k: int, history: list[dict]) -> None:
    """The optimiser after generation k, numpy's global generator (pycma draws from it) and
    the history, atomically."""
    blob = pickle.dumps({"optimiser": opt, "np_random": np.random.get_state(),  # noqa: NPY002 (pycma draws from it)
                         "generation": k, "history": history})
    with atomic_path(run.state) as tmp:
        tmp.write_bytes(blob)


def _load_state(run: SearchRun):
    """(optimiser, next generation, history) of a search folder, or None without a state. The
    file is this search's own, written by this process (as train's replay buffers)."""
    if not run.state.is_file():
        return None
    try:
        state = pickle.loads(run.state.read_bytes())
    except Exception as exc:                       # pickle raises many kinds on a damaged file
        raise ValueError(f"{run.state} is damaged ({type(exc).__name__}); delete it and the "
                         f"gen*.jsonl after the last finished generation to restart") from exc
    np.random.set_state(state["np_random"])          # noqa: NPY002 (pycma draws from it)
    return state["optimiser"], state["generation"] + 1, state["history"]


def _generation(pool, candidates, s: SearchSettings, seed: int, journal: Path,
                done: dict) -> list[dict]:
    """Scores of every candidate (index i; the last is the mean), reading those the journal
    holds and appending each new one as it finishes."""
    settings = dataclasses.asdict(s)
    todo = [i for i in range(len(candidates)) if i not in done
            or not np.allclose(done[i]["x"], candidates[i], rtol=0, atol=1e-12)]
    results = {i: done[i] for i in range(len(candidates)) if i not in todo}
    futures = {pool.submit(_score_task, (candidates[i].tolist(), settings, seed)): i
               for i in todo}
    write_atomic(journal, "".join(json.dumps(results[i]) + "\n" for i in sorted(results)))
    with open(journal, "a") as f:                   # (a line cut by a kill is gone above)
        for fut in cf.as_completed(futures):
            i = futures[fut]
            row = {"index": i, "x": candidates[i].tolist(), **fut.result()}
            f.write(json.dumps(row) + "\n")
            f.flush()
            results[i] = row
    return [results[i] for i in range(len(candidates))]


def search(s: SearchSettings, algo: str, out: Path, seed: int = 0, resume: bool = False,
           generations: int | None = None, log=None) -> dict:
    """Run (or resume) a search; returns train.json's content. log(text): a line per
    generation (default: stderr)."""
    import sys

    check_choice("search", "algo", algo, SEARCH_ALGORITHMS)
    log = log or (lambda text: print(text, file=sys.stderr, flush=True))
    run = SearchRun(Path(out))
    total = int(generations or s.generations)
    loaded = _load_state(run) if resume else None
    if not resume and run.folder.exists():
        raise FileExistsError(f"{run.folder} already holds a search; pass --resume to "
                              f"continue it or choose another --out")
    run.folder.mkdir(parents=True, exist_ok=True)
    if loaded is None:
        opt, start, history = OPTIMISERS[algo](initial_vector(s, seed), s, seed), 0, []
        write_json_atomic(run.out / "config.json", {"algo": algo, "seed": seed,
                                                    "settings": dataclasses.asdict(s)}, indent=1)
    else:
        opt, start, history = loaded
    writer = _tensorboard(run.out / "tb")
    t0 = time.perf_counter()
    workers = s.workers or multiprocessing.cpu_count()
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init) as pool:
        for k in range(start, total):
            candidates = opt.ask()
            candidates = [*candidates, opt.mean()]          # the mean, scored on the same seeds
            seed_k = s.generation_seed(k)
            rows = _generation(pool, candidates, s, seed_k, run.journal(k),
                               _read_journal(run.journal(k)))
            values = [r["objective"] for r in rows[:-1]]
            opt.tell(candidates[:-1], values)
            summary = _summary(k, seed_k, rows)
            history.append(summary)
            _save_state(run, opt, k, history)
            _log_tensorboard(writer, summary, k)
            if summary["mean"]["objective"] >= max(h["mean"]["objective"] for h in history):
                save_policy(np.asarray(rows[-1]["x"]), s, run.out / "policy.npz",
                            source=f"{algo} generation {k}, mean, seed {seed_k}")
            _result(history, s, algo, run)
            log(_line(summary, total, time.perf_counter() - t0))
    if writer is not None:
        writer.close()
    result = _result(history, s, algo, run)
    write_json_atomic(run.out / "train.json", result, indent=1)
    return result


def _result(history: list[dict], s: SearchSettings, algo: str, run: SearchRun) -> dict:
    """What the search found so far; written with the history to search.json and search.md
    (after every generation, so a stopped search shows where it stands)."""
    best = max(history, key=lambda h: h["mean"]["objective"])
    evals = sum(h["candidates"] for h in history)
    seconds = sum(h["seconds"] for h in history)
    result = {"algo": algo, "policy": s.policy, "dimension": dimension(s),
              "generations": len(history), "candidate_evaluations": evals,
              "cpu_seconds": round(seconds, 1),
              "evaluations_per_cpu_second": evals / seconds if seconds else None,
              "policy_share_of_time": (sum(h["policy_s"] for h in history) / seconds
                                       if seconds else None),
              "best_generation": best["generation"], "best": best["mean"],
              "model": str(run.out / "policy.npz")}
    write_json_atomic(run.summary, {"result": result, "history": history}, indent=1)
    write_atomic(run.out / "search.md", markdown(history, result))
    return result


def _summary(k: int, seed: int, rows: list[dict]) -> dict:
    cands = rows[:-1]
    best = max(cands, key=lambda r: r["objective"])
    pick = [*PARTS]
    return {"generation": k, "seed": seed, "candidates": len(rows),
            "best": {p: best[p] for p in pick}, "mean": {p: rows[-1][p] for p in pick},
            "objective_median": float(np.median([r["objective"] for r in cands])),
            "seconds": sum(r["seconds"] for r in rows),
            "policy_s": sum(r["policy_s"] for r in rows),
            "kernel_s": sum(r["kernel_s"] for r in rows)}


def _line(h: dict, total: int, elapsed: float) -> str:
    m = h["mean"]
    return (f"search: generation {h['generation'] + 1}/{total}: J mean {m['objective']:.3f} "
            f"(P(B) {m['pb']:.2f}, cap {m['cap_share']:.3f}, gain {m['gain']:.4f}), best "
            f"candidate {h['best']['objective']:.3f}, median {h['objective_median']:.3f}; "
            f"{elapsed / 60:.1f} min elapsed")


def _tensorboard(folder: Path):
    """A SummaryWriter (torch's, as SB3 uses), or None without torch/tensorboard."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(folder))


def _log_tensorboard(writer, h: dict, k: int) -> None:
    if writer is None:
        return
    for who in ("mean", "best"):
        for p in PARTS:
            if h[who][p] is not None:
                writer.add_scalar(f"search_{who}/{p}", h[who][p], k)
    writer.add_scalar("search/objective_median", h["objective_median"], k)
    writer.add_scalar("time/evaluations_per_cpu_s", h["candidates"] / h["seconds"], k)
    writer.add_scalar("time/policy_share", h["policy_s"] / h["seconds"], k)
    writer.flush()


def markdown(history: list[dict], result: dict) -> str:
    lines = [f"# Policy search: {result['algo']} over the {result['policy']} "
             f"({result['dimension']} parameters)", "",
             f"{result['generations']} generations, {result['candidate_evaluations']} candidate "
             f"evaluations, {result['cpu_seconds'] / 3600:.2f} CPU-hours "
             f"({result['evaluations_per_cpu_second']:.3f} evaluations per CPU-second; the "
             f"policy's forward passes {100 * result['policy_share_of_time']:.1f} % of it).", "",
             "| generation | seed | J of the mean | P(B) 20 % | P(B) 2 % | cap share | envelope "
             "| gain | best candidate's J |", "|---|---|---|---|---|---|---|---|---|"]
    for h in history:
        m = h["mean"]
        low = "—" if m["pb_low"] is None else f"{m['pb_low']:.2f}"
        lines.append(f"| {h['generation']} | {h['seed']} | {m['objective']:.3f} | "
                     f"{m['pb']:.2f} | {low} | {m['cap_share']:.4f} | "
                     f"{m['envelope_share']:.4f} | {m['gain']:.4f} | "
                     f"{h['best']['objective']:.3f} |")
    return "\n".join(lines) + "\n"


def run_config(cfg) -> dict:
    """A search from `tpacc-gym train`'s TrainConfig: the settings of its hyperparameter file
    (key "TPACC-Fleet-v0": the policy drives every AV) with --hyperparam-overrides over them,
    --steps generations, --seed, --resume."""
    from tpacc_gym.training.config import file_entry

    path = cfg.hyperparams_path
    s = settings_from({**file_entry(path, ZOO_KEY), **(cfg.hyperparams or {})}, str(path))
    return search(s, cfg.algo, cfg.out, seed=cfg.seed, resume=cfg.resume,
                  generations=cfg.total_timesteps)
