"""Studies: a grid or search over training runs, run as a Ray Tune experiment.

    tpacc-gym study SPEC.json --out runs/studies/NAME [--address HOST:PORT] [--report DIR]

A spec (JSON) names what every trial shares and what varies:

    {"name": "reward",                                  # the Tune experiment's name
     "base": {"algo": "ppo", "env": "fleet", "steps": 300000, "residual": 0.3},
     "grid": {"seed": [0, 1], "reward_weights.safety": [5, 20]},   # every combination
     "search": {"hyperparams.learning_rate": {"loguniform": [1e-5, 1e-3]}},
     "samples": 1,                                      # draws of "search" per grid point
     "resources": {"cpus": 1, "torch_threads": 1}}

A trial setting (`SETTINGS`) is a field of `tpacc_gym.training.config.TrainConfig` ("steps" is its
total_timesteps); reward_weights, env_config and hyperparams are dicts, and a dotted key
("reward_weights.safety") sets one entry of one. Each trial is one `tpacc_gym.training.train.train`
run
in `<out>/runs/<trial name>` with its usual files (config.json, tb/, checkpoints/,
best_model.zip, train.json); Tune's own state lives in `<out>/tune`. A study killed at any
point resumes with the same command: Tune restores the experiment (finished trials are not
run again) and an unfinished trial continues from its newest checkpoint. The table
(`study.md`, `trials.csv`) and the plot (`study.png`) come from each trial's honest
evaluations: the quick board of `tpacc_gym.training.quick_board` (the leaderboard's verdict rule on
realisations the board does not score) of its best and its final model.

Everything is checked before Ray starts or a file is written: the spec's keys and types, every
trial's configuration (hyperparameter file, env config, reward terms), a search space with no
trials, an unreachable --address.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import itertools
import json
import math
import re
import shutil
import time
from pathlib import Path

from tpacc_gym.core.params import check_number
from tpacc_gym.extras import require
from tpacc_gym.files import read_json, write_json_atomic
from tpacc_gym.processes import started_processes_end_with_us
from tpacc_gym.training.config import DICT_FIELDS, study_settings

SPEC_KEYS = {"name", "base", "grid", "search", "samples", "resources", "max_failures"}
# The trial settings and the TrainConfig field each sets.
# The trial settings: TrainConfig's fields, named by their metadata (config.study_settings).
SETTINGS = study_settings()
DICT_SETTINGS = DICT_FIELDS
RESOURCE_KEYS = {"cpus": (1, 256), "torch_threads": (1, 256)}
# Distributions of a "search" entry -> the ray.tune sampler and how many bounds it takes.
DISTRIBUTIONS = {"uniform": 2, "loguniform": 2, "randint": 2, "choice": None}
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
FEATURE = "tpacc-gym study"


class StudyError(ValueError):
    """A spec or study folder that cannot be run, with what is wrong and where."""


@dataclasses.dataclass(frozen=True)
class StudySpec:
    """A checked study spec; `trial_settings` is every grid point with the search at its
    bounds (what the up-front check builds a TrainConfig from)."""

    name: str
    base: dict
    grid: dict
    search: dict
    samples: int = 1
    cpus: int = 1
    torch_threads: int = 1
    max_failures: int = 0

    @property
    def n_trials(self) -> int:
        """Trials the study runs: grid points × samples."""
        return math.prod(len(v) for v in self.grid.values()) * self.samples

    @property
    def varied(self) -> list[str]:
        """The settings that differ between trials (grid and search keys)."""
        return list(self.grid) + list(self.search)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def grid_points(self) -> list[dict]:
        """The grid's combinations, each as {setting: value}."""
        keys = list(self.grid)
        return [dict(zip(keys, values, strict=True))
                for values in itertools.product(*(self.grid[k] for k in keys))]


def _setting_key(where: str, key: str) -> str:
    """A checked setting key: a SETTINGS name, or "<dict setting>.<entry>"."""
    if not isinstance(key, str):
        raise StudyError(f"{where}: key {key!r} is not a string")
    head, dot, entry = key.partition(".")
    if head not in SETTINGS or (dot and (head not in DICT_SETTINGS or not entry)):
        raise StudyError(f"{where}: unknown setting {key!r}; allowed: {sorted(SETTINGS)}, or "
                         f"'<{'|'.join(DICT_SETTINGS)}>.<entry>' for one entry of a dict")
    return key


def _check_search(key: str, dist, source: str = "spec") -> None:
    where = f"{source} search[{key!r}]"
    if not isinstance(dist, dict) or len(dist) != 1 or next(iter(dist)) not in DISTRIBUTIONS:
        raise StudyError(f"{where} must be one of {{'<kind>': [...]}} with kind in "
                         f"{sorted(DISTRIBUTIONS)}, not {dist!r}")
    kind, args = next(iter(dist.items()))
    if not isinstance(args, list) or not args:
        raise StudyError(f"{where}: {kind} takes a non-empty list, not {args!r}: a search "
                         f"with no values has no trials")
    if DISTRIBUTIONS[kind] is not None:
        if len(args) != 2 or not all(isinstance(a, int | float) and not isinstance(a, bool)
                                     for a in args):
            raise StudyError(f"{where}: {kind} takes [low, high] numbers, not {args!r}")
        low, high = args
        if not low < high or (kind == "loguniform" and low <= 0):
            raise StudyError(f"{where}: {kind} needs low < high" +
                             (" and low > 0" if kind == "loguniform" else "") +
                             f", not [{low}, {high}]")
        if kind == "randint" and not all(isinstance(a, int) for a in args):
            raise StudyError(f"{where}: randint takes integer bounds, not {args!r}")


def parse_spec(data, source: str = "spec") -> StudySpec:
    """A StudySpec from a spec's JSON content; StudyError naming the key otherwise. Every
    trial's TrainConfig is built and checked too (`check_trials`)."""
    if not isinstance(data, dict):
        raise StudyError(f"{source}: a study spec is a JSON object, not a "
                         f"{type(data).__name__}")
    unknown = sorted(set(data) - SPEC_KEYS)
    if unknown:
        raise StudyError(f"{source}: unknown key(s) {unknown}; allowed: {sorted(SPEC_KEYS)}")
    name = data.get("name", "study")
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise StudyError(f"{source}: name {name!r} must be 1-64 letters, digits, '_', '.' or "
                         f"'-', starting with a letter or digit")
    parts = {}
    for part in ("base", "grid", "search"):
        value = data.get(part, {})
        if not isinstance(value, dict):
            raise StudyError(f"{source}: {part} must be an object, not "
                             f"{type(value).__name__}")
        parts[part] = {_setting_key(f"{source} {part}", k): v for k, v in value.items()}
    if "algo" not in parts["base"] and "algo" not in parts["grid"]:
        raise StudyError(f"{source}: base.algo is required (e.g. \"ppo\")")
    for key, values in parts["grid"].items():
        if not isinstance(values, list):
            raise StudyError(f"{source} grid[{key!r}] must be a list of values, not "
                             f"{type(values).__name__}")
        if not values:
            raise StudyError(f"{source} grid[{key!r}] is empty: the search space has no trials")
    for key, dist in parts["search"].items():
        _check_search(key, dist, source)
    both = sorted(set(parts["grid"]) & set(parts["search"]))
    if both:
        raise StudyError(f"{source}: {both} are in both grid and search")
    samples, max_failures = data.get("samples", 1), data.get("max_failures", 0)
    resources = data.get("resources", {})
    if not isinstance(resources, dict) or set(resources) - set(RESOURCE_KEYS):
        raise StudyError(f"{source}: resources may hold {sorted(RESOURCE_KEYS)}, not "
                         f"{resources!r}")
    try:
        check_number(source, "samples", samples, 1, 10_000, integer=True)
        check_number(source, "max_failures", max_failures, 0, 100, integer=True)
        for key, (low, high) in RESOURCE_KEYS.items():
            check_number(f"{source} resources", key, resources.get(key, 1), low, high,
                         integer=True)
    except (TypeError, ValueError) as exc:
        raise StudyError(str(exc)) from None
    spec = StudySpec(name=name, samples=int(samples), cpus=int(resources.get("cpus", 1)),
                     torch_threads=int(resources.get("torch_threads", 1)),
                     max_failures=int(max_failures), **parts)
    if spec.n_trials > 10_000:
        raise StudyError(f"{source}: {spec.n_trials} trials; at most 10000")
    check_trials(spec, source)
    return spec


def read_spec(path) -> StudySpec:
    """The checked spec of a JSON file; StudyError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"study spec {path} does not exist" +
                         (" (it is a folder)" if path.is_dir() else ""))
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StudyError(f"study spec {path} is not valid JSON: {exc}") from None
    return parse_spec(data, f"study spec {path}")


def settings_of(spec: StudySpec, varied: dict) -> dict:
    """A trial's settings: the base, then its varied values (dotted keys into their dict)."""
    settings = {k: (dict(v) if k in DICT_SETTINGS and isinstance(v, dict) else v)
                for k, v in spec.base.items()}
    for key, value in varied.items():
        head, _, entry = key.partition(".")
        if entry:
            if not isinstance(settings.get(head, {}), dict):
                raise StudyError(f"spec: base[{head!r}] must be an object to set {key!r}")
            settings[head] = {**(settings.get(head) or {}), entry: value}
        else:
            settings[key] = value
    return settings


def train_config(settings: dict, out: Path, resume: bool = False, torch_threads: int = 1):
    """The TrainConfig of a trial's settings."""
    from tpacc_gym.training.config import TrainConfig

    fields = {SETTINGS[k]: v for k, v in settings.items()}
    if fields.get("hyperparams_file") is not None:
        fields["hyperparams_file"] = Path(fields["hyperparams_file"])
    return TrainConfig(out=out, resume=resume, torch_threads=torch_threads, **fields)


def _bounds(dist: dict) -> list:
    """The values of a search entry the up-front check tries: its bounds or its choices."""
    kind, args = next(iter(dist.items()))
    return list(args) if kind == "choice" else [args[0], args[-1] - (kind == "randint")]


def check_trials(spec: StudySpec, source: str = "spec") -> None:
    """Build and check (tpacc_gym.training.train.prepare) the TrainConfig of every grid point with
    the
    search at its bounds, before anything runs."""
    from tpacc_gym.training.train import prepare

    search = [[(k, v) for v in _bounds(d)] for k, d in spec.search.items()]
    seen = set()
    for point in spec.grid_points():
        for drawn in itertools.product(*search) if search else [()]:
            varied = {**point, **dict(drawn)}
            settings = settings_of(spec, varied)
            key = json.dumps(settings, sort_keys=True, default=str)
            if key in seen:
                continue
            seen.add(key)
            try:
                prepare(train_config(settings, Path("/nonexistent-study-check"),
                                     torch_threads=spec.torch_threads))
            except (ValueError, TypeError, FileNotFoundError) as exc:
                raise StudyError(f"{source}: the trial {varied or settings} is not a valid "
                                 f"training run: {exc}") from None


def _short(value) -> str:
    """A value as a label part: floats to 3 digits, a dict as "key-value+key-value"."""
    if isinstance(value, dict):
        return "+".join(f"{k}-{_short(v)}" for k, v in value.items()) or "defaults"
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def trial_label(config: dict, varied: list[str]) -> str:
    """A file-safe label of a trial's varied values, e.g. "seed=1,safety=5"."""
    parts = [f"{key.rpartition('.')[2]}={_short(config.get(key))}" for key in varied]
    label = re.sub(r"[^A-Za-z0-9_.,=+-]", "-", ",".join(parts))[:80]
    return label or "base"


def spec_digest(spec: StudySpec) -> str:
    """A short digest of a spec: a study folder belongs to one spec."""
    text = json.dumps(spec.to_json(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_folder(out: Path, trial_name: str) -> Path:
    return Path(out) / "runs" / trial_name


def _trial_resume(run: Path) -> bool:
    """Whether a trial's run folder is to be resumed (a checkpoint exists). A run killed
    before its first checkpoint is moved aside to <run>.partial and started afresh."""
    if not (run / "config.json").exists():
        return False
    if any((run / "checkpoints").glob("model_*_steps.zip")):
        return True
    partial = run.with_name(run.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    run.rename(partial)
    return False


def run_trial(config: dict, out: str, spec_json: dict) -> None:
    """Tune's trainable: one tpacc_gym.training.train run in <out>/runs/<trial name> (resumed from
    its
    newest checkpoint if a killed study left one); reports `trial_metrics` once, at the end,
    with trial_s, the seconds this function ran (Ray's start-up of the trial excluded)."""
    t0 = time.perf_counter()
    from ray import tune

    from tpacc_gym.training.train import train

    spec = StudySpec(**spec_json)
    run = run_folder(Path(out), tune.get_context().get_trial_name())
    finished = (run / "train.json").exists() and not read_json(
        run / "train.json", "run record").get("interrupted", True)
    if not finished:
        cfg = train_config(settings_of(spec, config), run, resume=_trial_resume(run),
                           torch_threads=spec.torch_threads)
        share_references(Path(out), run)
        train(cfg, progress=False)
    tune.report({**trial_metrics(run), "trial_s": round(time.perf_counter() - t0, 1),
                 "ended_at": round(time.time(), 1)})


METRIC_KEYS = {"run", "timesteps", "agent_steps", "wall_s", "agent_steps_per_s", "trial_s",
               "ended_at"}


def trial_metrics(run: Path) -> dict:
    """What a finished run folder reports: its best model's quick-board evaluation (the one
    best_model.zip was chosen by), its final model's, and the run's size and speed."""
    record = read_json(run / "train.json", "run record")
    history = read_json(run / "eval_history.json", "evaluation history")
    best = record.get("best") or {}
    final = history[-1] if history else {}
    out = {"run": str(run), "timesteps": record["timesteps"],
           "agent_steps": record["agent_steps"], "wall_s": record["wall_s"],
           "agent_steps_per_s": record["agent_steps_per_s"]}
    for prefix, ev in (("best", best), ("final", final)):
        out[f"{prefix}_timesteps"] = ev.get("timesteps")
        out[f"{prefix}_points"] = (ev.get("key") or [None])[0]
        for field in ("pb_0.02", "pb_0.2", "throughput", "cap_share", "gain", "stable"):
            out[f"{prefix}_{field}"] = ev.get(field)
        for ref, verdict in (ev.get("verdicts") or {}).items():
            out[f"{prefix}_vs_{ref}"] = verdict
    return out


def share_references(out: Path, run: Path) -> None:
    """Copy the study's quick-board references (`measure_shared_references`) into a trial's
    run folder, where its QuickEval reads them instead of measuring them again."""
    from tpacc_gym.training.callbacks import REFERENCES_FILE

    study, own = Path(out) / REFERENCES_FILE, Path(run) / REFERENCES_FILE
    if study.exists() and not own.exists():
        run.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(study, own)


def measure_shared_references(spec: StudySpec, out: Path) -> None:
    """Measure the quick board's references once, in the driver, before any trial starts
    (unless a trial setting varies the board: then each trial measures its own). Without
    this, every trial of the first wave would measure them at the same time."""
    from tpacc_gym.training.callbacks import QuickEval
    from tpacc_gym.training.quick_board import QuickBoard

    board_keys = {"eval_runs", "eval_duration"}
    if board_keys & {k.partition(".")[0] for k in spec.varied}:
        return
    cfg = train_config(settings_of(spec, spec.grid_points()[0]), Path(out))
    board = QuickBoard(runs=cfg.eval_runs, duration=cfg.eval_duration)   # as train.py builds it
    QuickEval(Path(out), 1, board).reference_measures()     # writes <out>/quick_references.json


def _sampler(tune, dist: dict):
    kind, args = next(iter(dist.items()))
    return tune.choice(args) if kind == "choice" else getattr(tune, kind)(*args)


def param_space(spec: StudySpec, tune) -> dict:
    """Tune's param_space: a grid_search per grid key, a sampler per search key (flat dotted
    keys; `settings_of` puts them into their dicts)."""
    return {**{k: tune.grid_search(v) for k, v in spec.grid.items()},
            **{k: _sampler(tune, d) for k, d in spec.search.items()}}


STATE = "study.json"                  # <out>/study.json: the spec and its digest


def claim_folder(spec: StudySpec, out: Path) -> bool:
    """Whether out resumes a study (True) or starts one (False). A folder that holds another
    spec's study, or files that are no study, is refused before anything is written."""
    state = Path(out) / STATE
    if state.exists():
        held = read_json(state, "study record")
        if held.get("digest") != spec_digest(spec):
            raise StudyError(f"{out} holds the study {held.get('spec', {}).get('name')!r} of "
                             f"another spec (digest {held.get('digest')}, this spec "
                             f"{spec_digest(spec)}); choose another --out")
        return True
    if Path(out).exists() and any(Path(out).iterdir()):
        raise StudyError(f"{out} exists and holds no study ({STATE} missing); choose an empty "
                         f"or new --out")
    return False


def _init_ray(ray, address: str | None, cpus: int | None):
    """Start local Ray (or join the cluster at address); True if this call started it."""
    if ray.is_initialized():
        return False
    env = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
    kwargs = {"address": address} if address else {"num_cpus": cpus}
    start = lambda: ray.init(include_dashboard=False, log_to_driver=False,  # noqa: E731
                             runtime_env=env, logging_level="ERROR", **kwargs)
    if address:
        start()
    else:                                   # our own local cluster: it ends with us
        started_processes_end_with_us(start)
    return True


def run_study(spec: StudySpec, out, *, address: str | None = None, cpus: int | None = None,
              report: Path | None = None, verbose: int = 1) -> list[dict]:
    """Run (or resume) a study in out; returns one row per trial (`trial_metrics` plus its
    varied values) and writes the table and plot into `report` (default out)."""
    ray = require("ray", "ray", FEATURE)
    tune = require("ray.tune", "ray", FEATURE)
    from tpacc_gym.experiments.sweep import check_reachable

    out = Path(out).resolve()
    if address:
        check_reachable(address)                    # before any file is written
    resuming = claim_folder(spec, out)
    tune_dir = out / "tune"
    t0, since = time.perf_counter(), time.time()
    started = _init_ray(ray, address, cpus)
    timing = {"since": round(since, 1), "ray_init_s": round(time.perf_counter() - t0, 1),
              "cluster_cpus": ray.cluster_resources().get("CPU", 0)}
    try:
        if not resuming:
            out.mkdir(parents=True, exist_ok=True)
            write_json_atomic(out / STATE, {"spec": spec.to_json(),
                                            "digest": spec_digest(spec)}, indent=1)
        measure_shared_references(spec, out)
        trainable = tune.with_resources(
            tune.with_parameters(run_trial, out=str(out), spec_json=spec.to_json()),
            {"cpu": spec.cpus})
        path = tune_dir / spec.name
        if resuming and tune.Tuner.can_restore(str(path)):
            tuner = tune.Tuner.restore(str(path), trainable=trainable, resume_unfinished=True,
                                       resume_errored=True)
        else:
            tuner = tune.Tuner(
                trainable, param_space=param_space(spec, tune),
                tune_config=tune.TuneConfig(num_samples=spec.samples,
                                            trial_name_creator=_namer(spec),
                                            trial_dirname_creator=_namer(spec)),
                run_config=tune.RunConfig(
                    name=spec.name, storage_path=str(tune_dir), verbose=verbose,
                    failure_config=tune.FailureConfig(max_failures=spec.max_failures)))
        t1 = time.perf_counter()
        grid = tuner.fit()
        timing["fit_s"] = round(time.perf_counter() - t1, 1)
    finally:
        if started:
            ray.shutdown()
    rows = collect_rows(spec, grid)
    session = record_timing(out, spec, rows, timing, resuming)
    write_report(spec, rows, Path(report) if report is not None else out, session)
    return rows


def record_timing(out: Path, spec: StudySpec, rows: list[dict], timing: dict,
                  resumed: bool) -> dict:
    """Append this session's timing to <out>/timing.json: Ray's start, Tune's fit, the trials
    that ended in it (trial_s: time inside the trainable in this session; a trial finished in
    an earlier session reports again without running) and the Ray overhead per trial, the
    slot-seconds of the fit not spent inside a trainable: (fit_s · slots − Σ trial_s) / n,
    with slots = min(cluster CPUs / CPUs per trial, trials run). Returns the session's row."""
    path = Path(out) / "timing.json"
    sessions = read_json(path, "study timing") if path.exists() else []
    ran = [r for r in rows if r.get("trial_s") is not None and
           (r.get("ended_at") or 0) >= timing["since"]]
    slots = max(1, min(int(timing["cluster_cpus"] // spec.cpus), len(ran) or 1))
    busy = sum(r["trial_s"] for r in ran)
    row = {**timing, "resumed": resumed, "trials": [r["trial"] for r in ran], "slots": slots,
           "trial_s_sum": round(busy, 1),
           "overhead_per_trial_s": round((timing["fit_s"] * slots - busy) / len(ran), 1)
           if ran else None}
    write_json_atomic(path, [*sessions, row], indent=1)
    return row


class _namer:
    """Tune's trial name (and folder) creator: "<index>-<varied values>", stable across a
    restore (the index is Tune's trial counter)."""

    def __init__(self, spec: StudySpec):
        self.varied = spec.varied

    def __call__(self, trial) -> str:
        return f"{trial.trial_id.rpartition('_')[2]}-{trial_label(trial.config, self.varied)}"


def collect_rows(spec: StudySpec, grid) -> list[dict]:
    """One row per trial of Tune's ResultGrid: its varied values, its metrics or its error."""
    rows = []
    for result in grid:
        config = result.config or {}
        row = {"trial": Path(result.path).name,
               **{k: config.get(k) for k in spec.varied}}
        metrics = result.metrics or {}
        if result.error is not None:
            row["error"] = str(result.error).strip().splitlines()[-1][:200]
        elif "run" in metrics:
            row.update({k: v for k, v in metrics.items() if k in METRIC_KEYS or
                        k.startswith(("best_", "final_"))})
        rows.append(row)
    return sorted(rows, key=lambda r: r["trial"])


def _cell(v, fmt: str = "{:.2f}") -> str:
    if v is None or (isinstance(v, float) and v != v):
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return fmt.format(v) if isinstance(v, int | float) else str(v)


def table(spec: StudySpec, rows: list[dict]) -> str:
    """The study's Markdown table: per trial its varied values, its best model's verdicts and
    quick-board numbers, its final model's verdict points, its size and time."""
    refs = sorted({k[len("best_vs_"):] for r in rows for k in r if k.startswith("best_vs_")})
    head = (["trial"] + spec.varied + [f"vs {r}" for r in refs] +
            ["points best / final", "P(B) 2 %", "P(B) 20 %", "throughput veh/h", "cap share",
             "gain (stable)", "best at steps", "AV-steps", "train s"])
    lines = [f"Study {spec.name!r}: {len(rows)} trials. Best model = the checkpoint with the "
             f"largest selection key (tpacc_gym/training/quick_board.py); P(B), throughput, cap "
             f"share and gain are its quick-board numbers.", "",
             "| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for r in rows:
        if "error" in r:
            cells = [r["trial"]] + [_short(r.get(k)) for k in spec.varied] + [
                f"error: {r['error']}"] + [""] * (len(head) - len(spec.varied) - 2)
        else:
            gain = (f"{_cell(r.get('best_gain'), '{:.3f}')} "
                    f"({_cell(r.get('best_stable'))})")
            cells = ([r["trial"]] + [_short(r.get(k)) for k in spec.varied] +
                     [_cell(r.get(f"best_vs_{ref}")) for ref in refs] +
                     [f"{_cell(r.get('best_points'), '{:g}')} / "
                      f"{_cell(r.get('final_points'), '{:g}')}",
                      _cell(r.get("best_pb_0.02")), _cell(r.get("best_pb_0.2")),
                      _cell(r.get("best_throughput"), "{:.0f}"),
                      _cell(r.get("best_cap_share"), "{:.1%}"), gain,
                      _cell(r.get("best_timesteps"), "{:d}"),
                      _cell(r.get("agent_steps"), "{:d}"), _cell(r.get("wall_s"), "{:.0f}")])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_report(spec: StudySpec, rows: list[dict], folder: Path,
                 session: dict | None = None) -> None:
    """study.md (with the last session's timing), trials.csv and study.png (`plot_study`)."""
    folder.mkdir(parents=True, exist_ok=True)
    text = table(spec, rows)
    if session is not None:
        text += (f"\nLast session{' (resumed)' if session['resumed'] else ''}: Ray started in "
                 f"{session['ray_init_s']} s; Tune ran {len(session['trials'])} trial(s) in "
                 f"{session['fit_s']} s on {session['slots']} slot(s), "
                 f"{session['trial_s_sum']} s inside the trainables; Ray overhead "
                 f"{session['overhead_per_trial_s']} s per trial (timing.json).\n")
    (folder / "study.md").write_text(text)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    tmp = folder / "trials.csv.tmp"
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(folder / "trials.csv")
    plot_study(spec, rows, folder / "study.png")


def plot_study(spec: StudySpec, rows: list[dict], path: Path) -> None:
    """Two panels: each trial's best model at P(B) 20 % against its throughput beside the
    references of the quick board; each trial's verdict points over its training steps."""
    import matplotlib.pyplot as plt

    from tpacc_gym.plots import save_figure

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    done = [r for r in rows if "error" not in r and r.get("run")]
    for k, r in enumerate(done):
        color = f"C{k % 10}"
        best = (r.get("best_throughput"), r.get("best_pb_0.2"))
        final = (r.get("final_throughput"), r.get("final_pb_0.2"))
        left.scatter(*best, s=36, color=color)
        if None not in final and None not in best:
            left.scatter(*final, s=36, facecolors="none", edgecolors=color)
            left.annotate("", final, best, arrowprops={"arrowstyle": "->", "color": color,
                                                       "alpha": 0.5})
        history = read_json(Path(r["run"]) / "eval_history.json", "evaluation history")
        right.plot([h["timesteps"] for h in history], [h["key"][0] for h in history],
                   marker=".", color=color, label=r["trial"])
    refs = _references(done)
    for name, (throughput, pb) in refs.items():
        left.scatter(throughput, pb, marker="s", color="k", s=25)
        left.annotate(name, (throughput, pb), fontsize=7, xytext=(3, -9),
                      textcoords="offset points")
    left.set(xlabel="throughput at 100 % share, veh/h", ylabel="P(B) at 20 % share",
             title="each trial: best model (filled) → final model (hollow)")
    right.set(xlabel="env steps", ylabel="verdict points (beats 3, ties 2, loses 1)",
              title="quick-board verdict points during training")
    if done:
        right.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle(f"study {spec.name!r}: {len(done)} of {len(rows)} trials finished")
    save_figure(fig, path)


def _references(rows: list[dict]) -> dict:
    """{reference: (throughput, P(B) at 20 %)} from a trial's quick_references.json."""
    from tpacc_gym.training.callbacks import REFERENCES_FILE

    for r in rows:
        path = Path(r["run"]) / REFERENCES_FILE
        if path.exists():
            refs = read_json(path, "quick-board references").get("references", {})
            return {name: (m.get("throughput_veh_h"),
                           next((p["p"] for p in m.get("points", []) if p["share"] == 0.2),
                                None)) for name, m in refs.items()}
    return {}


def add_arguments(p) -> None:
    p.set_defaults(prog=p.prog)               # the prefix of error lines, as argparse's own
    p.add_argument("spec", type=Path,
                   help="the study spec (JSON; tpacc_gym/training/study.py says how)")
    p.add_argument("--out", type=Path, required=True,
                   help="study folder: runs/, tune/, study.json (resumed if it holds this "
                        "spec's study)")
    p.add_argument("--address", default=None,
                   help="an existing Ray cluster, host:port (default: start Ray locally)")
    p.add_argument("--cpus", type=int, default=None,
                   help="CPUs of the local Ray (default: all cores)")
    p.add_argument("--report", type=Path, default=None,
                   help="folder for study.md, trials.csv and study.png (default: --out)")
    p.add_argument("--quiet", action="store_true", help="no Tune status tables")


def run(args) -> int:
    """The command: check everything, then run or resume the study and print its table.
    Errors are one line "<prog>: error: ..." on stderr (prog: "tpacc-gym study", argparse's
    prefix of the command's own errors)."""
    import sys

    prog = getattr(args, "prog", "tpacc-gym study")
    try:
        spec = read_spec(args.spec)
        if args.cpus is not None:
            check_number("--cpus", "cpus", args.cpus, 1, 4096, integer=True)
            if args.address:
                raise StudyError("--cpus is for the local Ray; a cluster's CPUs are its own")
        rows = run_study(spec, args.out, address=args.address, cpus=args.cpus,
                         report=args.report, verbose=0 if args.quiet else 1)
    except (ValueError, TypeError, ConnectionError, FileNotFoundError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    print(table(spec, rows))
    failed = [r["trial"] for r in rows if "error" in r]
    if failed:
        print(f"{prog}: error: {len(failed)} trial(s) failed: {failed}; run the command again "
              f"to retry them", file=sys.stderr)
        return 1
    return 0
