"""What one run is asked for: its arguments (``TrainArgs``) and the algorithm config built from them
(``--config`` YAML file, programmatic settings, ``--set`` overrides, in rising precedence)."""

from __future__ import annotations

from dataclasses import dataclass, field

import yaml

from rma3c_ray.algorithms import get_algorithm
from rma3c_ray.envs import get_task, parse_perturb
from rma3c_ray.errors import UserError
from rma3c_ray.runs.tracking import DEFAULT_EXPERIMENT


@dataclass
class TrainArgs:
    algo: str
    env: str
    episodes: int
    seed: int | None = 0         # None (and perturb None): not given; a new run takes 0 / "none", a resume the run's
    perturb: str | None = "none"
    config_file: str | None = None
    overrides: list[str] = field(default_factory=list)
    settings: dict = field(default_factory=dict)  # programmatic settings (sweeps), below --set overrides
    tracking_uri: str | None = None  # None: $MLFLOW_TRACKING_URI or sqlite:///mlflow.db, or on resume the run's own
    experiment: str | None = DEFAULT_EXPERIMENT
    out: str = "runs"
    name: str | None = None
    checkpoint_every: int = 10
    resume: bool = False
    num_cpus: int | None = None
    address: str | None = None
    quiet: bool = False
    tags: dict = field(default_factory=dict)
    parent_run_id: str | None = None
    on_iteration: object = None  # callable(family_metrics) after every iteration (sweeps report progress)
    mlflow_state: bool = False  # snapshot the run directory into its MLflow run (no shared FS: runs.transport)
    snapshot_every: int = 1  # with mlflow_state: a snapshot every k-th checkpoint (and the final one)
    from_run: str | None = None  # resume: rebuild the run directory from this MLflow run's snapshot first
    trust_store: bool = False  # from_run without a signing key: the snapshot's pickles are trusted (runs.transport)
    perturb_origin: str | None = None  # the adversary source as given (models:/..., a run id) before it was fetched

    def run_name(self) -> str:
        spec = parse_perturb(self.perturb or "none")
        tag = spec.mode + ("-random" if spec.random_seed is not None else "")  # a fresh adversary, not a chi*
        return self.name or f"{self.algo}-{self.env}-s{0 if self.seed is None else self.seed}-{tag}"


def parse_overrides(items: list[str]) -> dict:
    """``--set key=value`` items as {key: value}, each value read as YAML (numbers as Python reads them)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UserError(f"--set expects key=value, got {item!r}")
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError:
            raise UserError(f"--set {key}: cannot parse value {value!r}") from None
        if isinstance(parsed, str):  # YAML 1.1 reads "1e30" as a string: numbers as Python reads them
            for conv in (int, float):
                try:
                    parsed = conv(parsed)
                    break
                except ValueError:
                    pass
        out[key.strip()] = parsed
    return out


def load_config_file(path: str | None) -> dict:
    """The settings of a ``--config`` YAML file ({} without one); a one-line UserError when it is not a mapping."""
    if not path:
        return {}
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except OSError as e:
        raise UserError(f"cannot read config file {path}: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise UserError(f"config file {path} is not valid YAML: {str(e).splitlines()[0]}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"config file {path} must hold a mapping of setting: value")
    bad = [k for k in data if not isinstance(k, str)]
    if bad:  # YAML reads `1:` as an int and `yes:` as True
        raise UserError(f"config file {path}: setting names must be text, got {bad[0]!r}")
    return data


def given_settings(args: TrainArgs) -> dict:
    """The settings ``args`` give: the --config file, below programmatic settings, below --set overrides."""
    return {**load_config_file(args.config_file), **args.settings, **parse_overrides(args.overrides)}


def build_config(algo: str, task: str, seed: int, perturb: str = "none", settings: dict | None = None):
    """The algorithm's validated config for one run; any bad value is a one-line UserError."""
    spec = get_algorithm(algo)
    task_spec = get_task(task)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**32:
        raise UserError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    parse_perturb(perturb)
    cfg = spec.make_config()
    cfg.task = task
    cfg.train_perturb = perturb
    cfg.seed = seed
    for key in settings or {}:
        if key in ("task", "seed", "train_perturb"):
            raise UserError(f"set {key} with its own flag, not as a setting")
    cfg.settings(**(settings or {}))  # the config's declared user settings; anything else is refused
    if spec.cooperative_only and not task_spec.cooperative:  # the spec's: task_info would build the env first
        raise UserError(f"{algo} supports cooperative tasks only (cn, cn4, cn6, et), as in the paper; got {task!r}")
    return cfg.checked()


def config_params(cfg) -> dict:
    """The run's hyperparameters for MLflow (flat, strings): its flags and every user setting it declares
    (plus MAPPO's derived batch size)."""
    keys = ["task", "train_perturb", "seed", *cfg.user_settings(), "train_batch_size_per_learner"]
    return {"algo": cfg.algo_name, **{k: str(getattr(cfg, k)) for k in dict.fromkeys(keys)}}
