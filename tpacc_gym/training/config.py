"""The typed configuration of a training run and the rl-zoo3-format hyperparameter files.

A hyperparameter file (tpacc_gym/training/hyperparams/<algo>.yml for TPACC-OnRamp-v0,
<algo>_fleet.yml for the fleet env) maps the env's key (`ENV_IDS`) to rl-zoo3's keys: n_envs,
n_timesteps, policy, policy_kwargs (a "dict(...)" string), env_kwargs and the algorithm's own
constructor arguments. Everything is checked before any training starts: an
unknown algorithm, a malformed file, unknown keys, a resume folder without a checkpoint.
PyYAML, stable-baselines3 and torch (the "train" extra) are imported by the functions that use
them, so this module imports without them.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
import zipfile
import zlib
from pathlib import Path

from tpacc_gym.core.params import check_number
from tpacc_gym.extras import require
from tpacc_gym.training.envs import TRAIN_ENVS

ENV_ID = TRAIN_ENVS["onramp"].zoo_id
# The env a run trains on -> its key in the hyperparameter files (`TRAIN_ENVS` holds the rest).
ENV_IDS = {name: spec.zoo_id for name, spec in TRAIN_ENVS.items()}
ALGORITHMS = {"ppo": "PPO", "sac": "SAC", "td3": "TD3"}
# Direct policy search over deterministic policies (`tpacc_gym.training.policy_search`): its
# settings are the hyperparameter file's SearchSettings, --steps its generations.
SEARCH_ALGORITHMS = ("cmaes", "ars")
OFF_POLICY = ("sac", "td3")                   # checkpoints include the replay buffer
# Preset laws a PPO policy may start as a clone of (`tpacc_gym.training.imitation`).
CLONE_TEACHERS = ("tpacc-kdv-0.6", "acc-k2-0.6")
CHECKPOINT_NAME = re.compile(r"model_(\d+)_steps\.zip")
HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams"
ZOO_KEYS = {"n_envs", "n_timesteps", "policy", "policy_kwargs", "env_kwargs", "normalize"}
# Keys of this project beside rl-zoo3's (only in the fleet files, which rl-zoo3 does not read):
# action_bias, in [-1, 1]: the initial bias of the policy's action head (PPO's mean action
# before any training; docs/training.md says why the fleet runs start at +0.3).
OWN_KEYS = {"action_bias"}
FEATURE = "training"                          # what MissingExtra names without the train extra


def _setting(default, help: str, *, flag: str | None = None, study: str | None = None,
             **argparse_kw):
    """A TrainConfig field with what its command-line flag and study setting need: `help`,
    the flag (default "--" + the name with dashes), the study's name for it (default the
    field's), and argparse keywords (choices, metavar, required)."""
    meta = {"help": help, "flag": flag, "study": study, "argparse": argparse_kw}
    if isinstance(default, dict):
        raise TypeError("a dict default would be shared: use None")
    return dataclasses.field(default=default, metadata=meta)


_REQUIRED = dataclasses.MISSING


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run. Steps are env steps (all sub-envs together). Every field is one flag of
    `tpacc-gym train` and one setting of a study (`cli_fields`, `study_settings`): this class
    is their only source."""

    algo: str = _setting(_REQUIRED, f"one of {sorted(ALGORITHMS)} (SB3) or "
                                    f"{list(SEARCH_ALGORITHMS)} (policy search)",
                         required=True)
    out: Path = _setting(_REQUIRED, "run folder", required=True, study="")   # the study's own
    seed: int = _setting(0, "seed of the env and the model")
    total_timesteps: int | None = _setting(
        None, "total env steps (default: the hyperparameter file's n_timesteps); for cmaes "
              "and ars the generations (default: the file's generations)",
        flag="--steps", study="steps")
    hyperparams_file: Path | None = _setting(
        None, "rl-zoo3 YAML (default tpacc_gym/training/hyperparams/<algo>.yml)",
        flag="--hyperparams")
    checkpoint_every: int = _setting(50_000, "env steps between checkpoints")
    eval_every: int = _setting(50_000, "env steps between quick-board evaluations "
                                       "(best_model.zip)")
    eval_runs: int = _setting(24, "realisations per P(B) point of the quick board that picks "
                                  "best_model")
    reward_weights: dict | None = _setting(
        None, 'JSON overrides of the env reward weights, e.g. \'{"disturbance": 2}\'')
    env_config: dict | None = _setting(
        None, 'JSON overrides of the env config, e.g. \'{"headway_band": [1.0, 2.0]}\'')
    resume: bool = _setting(False, "continue from the newest checkpoint", study="")
    env: str = _setting("onramp", "TPACC-OnRamp-v0 (one ego) or the fleet env (one policy "
                                  "drives every AV; hyperparameters from <algo>_fleet.yml)",
                        choices=tuple(TRAIN_ENVS))
    residual: float = _setting(0.0, "learn a correction to TPACC's action of reach SCALE in "
                                    "(0, 1] (action units; 0: the policy's action is its own)",
                               metavar="SCALE")
    clone: str | None = _setting(None, "PPO: start as a clone of this preset law "
                                       "(tpacc-kdv-0.6 or acc-k2-0.6), then train on the reward",
                                 metavar="PRESET")
    eval_duration: int = _setting(1800, "T_ob of the quick board's P(B) runs, s")
    clone_samples: int = _setting(200_000, "labelled observations the clone is fitted to")
    hyperparams: dict | None = _setting(
        None, "JSON overrides of the hyperparameter file's entries, e.g. "
              "'{\"learning_rate\": 0.0001}'", flag="--hyperparam-overrides")
    torch_threads: int = _setting(1, "torch's intra-op threads (the env shares them)",
                                  study="")     # a study sets it per trial as a resource

    def __post_init__(self):
        if self.algo not in (*ALGORITHMS, *SEARCH_ALGORITHMS):
            raise ValueError(f"TrainConfig.algo = {self.algo!r} is not one of "
                             f"{sorted(ALGORITHMS) + list(SEARCH_ALGORITHMS)}")
        if self.algo in SEARCH_ALGORITHMS and (self.residual or self.clone is not None):
            raise ValueError(f"TrainConfig.algo = {self.algo!r}: the policy search has no "
                             f"--residual or --clone (its policy is an MLP or a law)")
        object.__setattr__(self, "out", Path(self.out))
        check_number("TrainConfig", "seed", self.seed, 0, 2**31 - 1, integer=True)
        if self.total_timesteps is not None:
            check_number("TrainConfig", "total_timesteps", self.total_timesteps, 1, 10**10,
                         integer=True)
        for f in ("checkpoint_every", "eval_every"):
            check_number("TrainConfig", f, getattr(self, f), 1, 10**10, integer=True)
        check_number("TrainConfig", "eval_runs", self.eval_runs, 1, 1000, integer=True)
        if self.env not in ENV_IDS:
            raise ValueError(f"TrainConfig.env = {self.env!r} is not one of {sorted(ENV_IDS)}")
        check_number("TrainConfig", "residual", self.residual, 0.0, 1.0)
        check_number("TrainConfig", "eval_duration", self.eval_duration, 60, 7200, integer=True)
        check_number("TrainConfig", "clone_samples", self.clone_samples, 1000, 10**7,
                     integer=True)
        check_number("TrainConfig", "torch_threads", self.torch_threads, 1, 256, integer=True)
        for f in ("hyperparams", "reward_weights", "env_config"):
            value = getattr(self, f)
            if value is not None and not isinstance(value, dict):
                raise TypeError(f"TrainConfig.{f} must be a dict (or None), not "
                                f"{type(value).__name__}")
        if self.clone is not None:
            if self.clone not in CLONE_TEACHERS:
                raise ValueError(f"TrainConfig.clone = {self.clone!r} is not one of "
                                 f"{list(CLONE_TEACHERS)}")
            if self.algo != "ppo" or self.residual:
                raise ValueError("TrainConfig.clone: cloning a teacher is for PPO without "
                                 "--residual (a residual policy starts as TPACC already)")

    @property
    def hyperparams_path(self) -> Path:
        suffix = "" if self.algo in SEARCH_ALGORITHMS else TRAIN_ENVS[self.env].file_suffix
        return (Path(self.hyperparams_file) if self.hyperparams_file is not None
                else HYPERPARAMS / f"{self.algo}{suffix}.yml")


def algorithm_class(algo: str):
    """The SB3 class of an algorithm name."""
    return getattr(require("stable_baselines3", "train", FEATURE), ALGORITHMS[algo])


def file_entry(path: Path, key: str) -> dict:
    """The mapping under `key` of a hyperparameter file: FileNotFoundError / ValueError naming
    the file and what it holds instead."""
    if not path.is_file():
        raise FileNotFoundError(f"hyperparameter file {path} does not exist")
    data = _read_yaml(path)
    if not isinstance(data, dict) or not isinstance(data.get(key), dict):
        raise ValueError(f"hyperparameter file {path} must map {key!r} to its "
                         f"hyperparameters (rl-zoo3 format); {_what_it_holds(data, key)}")
    return data[key]


def load_hyperparams(path: Path, algo: str, env: str = "onramp",
                     overrides: dict | None = None) -> dict:
    """The hyperparameters of the env's key (`ENV_IDS`) in an rl-zoo3 file, with `overrides`
    (a dict of the same keys) put over them, checked against the algorithm."""
    path = Path(path)
    env_id = ENV_IDS[env]
    hp = {**file_entry(path, env_id), **(overrides or {})}
    allowed = set(inspect.signature(algorithm_class(algo).__init__).parameters) - {
        "self", "env", "policy", "seed", "device", "tensorboard_log", "verbose"}
    allowed = {k for k in allowed if not k.startswith("_")}    # e.g. _init_setup_model
    unknown = sorted(set(hp) - allowed - ZOO_KEYS - OWN_KEYS)
    if unknown:
        where = (f"hyperparameter override(s) {sorted(set(unknown) & set(overrides))}"
                 if overrides and set(unknown) & set(overrides)
                 else f"hyperparameter file {path}: unknown key(s) {unknown}")
        raise ValueError(f"{where} for {ALGORITHMS[algo]}: allowed "
                         f"{sorted(allowed | ZOO_KEYS | OWN_KEYS)}")
    if "action_bias" in hp:
        if algo != "ppo":
            raise ValueError(f"hyperparameter file {path}: action_bias is for PPO only "
                             f"(SAC and TD3 squash their actions)")
        check_number(str(path), "action_bias", hp["action_bias"], -1.0, 1.0)
    if hp.get("normalize"):
        raise ValueError(f"hyperparameter file {path}: normalize is not supported (the "
                         f"observations are already scaled to O(1))")
    hp.pop("normalize", None)
    for key in ("n_envs", "n_timesteps"):
        if key in hp:
            check_number(str(path), key, hp[key], 1, 10**10)
            hp[key] = int(hp[key])
    if isinstance(hp.get("policy_kwargs"), str):
        hp["policy_kwargs"] = _policy_kwargs(hp["policy_kwargs"], path)
    env_kwargs = hp.get("env_kwargs", {}) or {}
    allowed_kwargs = TRAIN_ENVS[env].env_kwargs
    if not isinstance(env_kwargs, dict) or set(env_kwargs) - allowed_kwargs:
        raise ValueError(f"hyperparameter file {path}: env_kwargs may only hold "
                         f"{sorted(allowed_kwargs)}")
    hp["env_kwargs"] = env_kwargs
    return hp


def _read_yaml(path: Path):
    """The YAML content of a hyperparameter file. A file cut short in the middle of a line
    (a copy or write that was killed) is refused: it could still parse, with a number cut to
    its first digits or keys missing. (A file cut exactly at a line end cannot be told from a
    shorter file.)"""
    yaml = require("yaml", "train", f"reading the hyperparameter file {path.name}")
    raw = path.read_bytes()
    if not raw.strip():
        raise ValueError(f"hyperparameter file {path} is empty")
    if not raw.endswith(b"\n"):
        last = raw.rsplit(b"\n", 1)[-1][-40:].decode(errors="replace")
        raise ValueError(f"hyperparameter file {path} does not end with a newline: it looks "
                         f"cut short (last line {last!r}); restore it, or end it with a "
                         f"newline if it is complete")
    try:
        return yaml.safe_load(raw.decode())
    except UnicodeDecodeError as exc:
        raise ValueError(f"hyperparameter file {path} is not text (UTF-8): {exc}") from exc
    except (yaml.YAMLError, ValueError) as exc:     # ValueError: e.g. "!!float 3e" cut short
        raise ValueError(f"hyperparameter file {path} is not valid YAML: {exc}") from exc


def _what_it_holds(data, env_id: str = ENV_ID) -> str:
    """What a hyperparameter file that is not in rl-zoo3 format holds instead."""
    if data is None:
        return "it holds nothing but comments"
    if not isinstance(data, dict):
        return f"its top level is a {type(data).__name__}"
    if env_id in data:
        return f"{env_id!r} holds {data[env_id]!r}"
    return f"its keys are {sorted(map(str, data))}"


# What a hyperparameter file's policy_kwargs may hold (rl-zoo3's "dict(...)" string, read by a
# whitelist, never evaluated): these keys, with literal values (numbers, strings, booleans,
# None, lists, tuples, dicts and dict(...) of literals), and activation_fn one of these torch.nn
# classes, written nn.<Name>.
POLICY_KWARGS_KEYS = ("net_arch", "activation_fn", "log_std_init", "ortho_init", "use_sde",
                      "full_std", "use_expln", "squash_output", "share_features_extractor",
                      "n_critics", "normalize_images", "optimizer_kwargs")
ACTIVATIONS = ("ReLU", "Tanh", "ELU", "LeakyReLU", "SiLU", "GELU", "Sigmoid", "Softplus",
               "Mish", "SELU", "CELU", "Hardtanh", "Identity")


def _policy_kwargs(text: str, path: Path) -> dict:
    """rl-zoo3's "dict(key=value, ...)" string of policy_kwargs, parsed by a whitelist
    (POLICY_KWARGS_KEYS, ACTIVATIONS): nothing in it is evaluated, so a file cannot run code."""
    import ast

    def refuse(why: str) -> ValueError:
        return ValueError(f"hyperparameter file {path}: policy_kwargs {text!r}: {why}; it may "
                          f"hold dict(key=literal, ...) with keys {list(POLICY_KWARGS_KEYS)} "
                          f"and activation_fn=nn.<one of {list(ACTIVATIONS)}>")

    def literal(node):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and (
                node.func.id == "dict") and not node.args:
            return {k.arg: literal(k.value) for k in node.keywords if k.arg is not None}
        try:
            return ast.literal_eval(node)
        except ValueError:
            raise refuse(f"{ast.unparse(node)!r} is not a literal") from None

    try:
        tree = ast.parse(text.strip(), mode="eval").body
    except SyntaxError as exc:
        raise refuse(f"not Python syntax ({exc.msg})") from None
    if not (isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name)
            and tree.func.id == "dict" and not tree.args):
        raise refuse("not a dict(...) of keyword arguments")
    out = {}
    for kw in tree.keywords:
        if kw.arg not in POLICY_KWARGS_KEYS:
            raise refuse(f"key {kw.arg!r} is not allowed")
        if kw.arg == "activation_fn":
            v = kw.value
            if not (isinstance(v, ast.Attribute) and isinstance(v.value, ast.Name)
                    and v.value.id == "nn" and v.attr in ACTIVATIONS):
                raise refuse(f"activation_fn = {ast.unparse(v)!r} is not nn.<activation>")
            out[kw.arg] = getattr(require("torch.nn", "train", FEATURE), v.attr)
        else:
            out[kw.arg] = literal(kw.value)
    return out


def checkpoint_path(folder: Path, steps: int) -> Path:
    """The model file of the checkpoint after `steps` env steps (SB3 CheckpointCallback's
    name with prefix "model")."""
    return Path(folder) / f"model_{steps}_steps.zip"


def replay_buffer_path(checkpoint: Path) -> Path:
    """The replay buffer file that belongs to a checkpoint's model file (SAC, TD3)."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(checkpoint.name.replace("model_", "model_replay_buffer_", 1)
                                ).with_suffix(".pkl")


def checkpoint_problem(path: Path, off_policy: bool) -> str | None:
    """What is wrong with a checkpoint's files (None if nothing): the model zip must be a
    whole zip archive whose entries all pass their CRC check, with SB3's "data" entry in JSON;
    an off-policy checkpoint also needs its replay buffer."""
    if not zipfile.is_zipfile(path):
        return "not a whole zip archive: cut short or overwritten"
    try:
        with zipfile.ZipFile(path) as z:
            if "data" not in z.namelist():
                return "no 'data' entry: cut short, or not a stable-baselines3 model"
            bad = z.testzip()
            if bad is None:
                json.loads(z.read("data"))
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError) as exc:
        return f"unreadable zip archive ({exc})"
    except ValueError as exc:
        return f"its 'data' entry is not JSON ({exc})"
    if bad is not None:
        return f"entry {bad!r} is corrupt (CRC mismatch)"
    if off_policy and not replay_buffer_path(path).is_file():
        return f"its replay buffer {replay_buffer_path(path).name} is missing"
    return None


def latest_checkpoint(out: Path, off_policy: bool = False) -> Path:
    """The newest checkpoint (most steps) of a run folder. FileNotFoundError if there is none;
    ValueError naming the file if the newest one is damaged (a run killed while saving it with
    an SB3 that does not write atomically, or a disk problem): resuming from it would fail
    deep inside SB3 or silently lose the replay buffer. Leftover *.tmp files of a killed save
    are ignored."""
    folder = Path(out) / "checkpoints"
    found = sorted((int(m.group(1)), p) for p in folder.glob("model_*_steps.zip")
                   if (m := CHECKPOINT_NAME.fullmatch(p.name)))
    if not found:
        raise FileNotFoundError(f"resume: no checkpoint in {folder} "
                                f"(expected model_<steps>_steps.zip)")
    newest = found[-1][1]
    problem = checkpoint_problem(newest, off_policy)
    if problem is None:
        return newest
    if len(found) > 1:
        raise ValueError(f"resume: checkpoint {newest} is damaged ({problem}); delete it to "
                         f"resume from the previous checkpoint, {found[-2][1].name}")
    raise ValueError(f"resume: checkpoint {newest} is damaged ({problem}) and there is no "
                     f"earlier one; delete it and start the run again in another --out")


DICT_FIELDS = tuple(f.name for f in dataclasses.fields(TrainConfig)
                    if f.type in ("dict | None", "dict"))


def cli_fields() -> list[tuple[dataclasses.Field, str]]:
    """(field, flag) of every TrainConfig field: its command-line flag."""
    return [(f, f.metadata["flag"] or "--" + f.name.replace("_", "-"))
            for f in dataclasses.fields(TrainConfig)]


def add_config_arguments(p) -> None:
    """One argparse option per TrainConfig field (`cli_fields`): store_true for a bool, JSON
    text for a dict, the field's type otherwise; defaults and help from the field."""
    kinds = {"int": int, "int | None": int, "float": float, "str": str, "str | None": str,
             "Path": Path, "Path | None": Path}
    for f, flag in cli_fields():
        meta, kw = f.metadata, dict(f.metadata["argparse"])
        if f.type != "bool":
            kw.setdefault("metavar", flag[2:].upper().replace("-", "_"))
        if f.default is not dataclasses.MISSING:
            kw["default"] = f.default
        if f.type == "bool":
            p.add_argument(flag, dest=f.name, action="store_true", help=meta["help"], **kw)
        elif f.name in DICT_FIELDS:
            p.add_argument(flag, dest=f.name, help=meta["help"], **kw)
        else:
            p.add_argument(flag, dest=f.name, type=kinds[f.type], help=meta["help"], **kw)


def config_from_args(args) -> TrainConfig:
    """The TrainConfig of parsed options (`add_config_arguments`); a dict option's JSON text is
    parsed (ValueError naming the flag)."""
    from tpacc_gym.files import json_object

    values = {}
    for f, flag in cli_fields():
        value = getattr(args, f.name)
        values[f.name] = json_object(flag, value) if f.name in DICT_FIELDS else value
    return TrainConfig(**values)


def study_settings() -> dict[str, str]:
    """The settings a study's trials may set: study name -> TrainConfig field (every field but
    those whose metadata says study="": the study's own folder, resume and resources)."""
    out = {}
    for f in dataclasses.fields(TrainConfig):
        name = f.name if f.metadata["study"] is None else f.metadata["study"]
        if name:
            out[name] = f.name
    return out
