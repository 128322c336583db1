"""Declarative sweep files (YAML): validation with one-line errors naming the field, and expansion into trials.

A sweep file is a mapping; its top-level keys are the defaults of every group, ``groups`` (optional) lists
groups that override them (e.g. the paper's main comparison, the CN scaling study, the budget-d study). A
group's ``settings``, ``eval``, ``resources`` and ``algo_settings`` (per algorithm) are merged key by key into
the top-level ones; any other key replaces the top-level value::

    name: smoke                      # [A-Za-z0-9_-]+, names the output directory and the MLflow experiment
    algorithms: [rma3c, maddpg]
    tasks: [cn]
    seeds: 3                         # 3 -> [0, 1, 2]; or a list of integers
    train_modes: [none, noise, chi*] # for the baselines; RMA3C always trains against its own adversary
    episodes: 300                    # or {rma3c: 300, maddpg: 200}
    d: 0.25                          # one budget or a list (budget study)
    settings: {warmup_steps: 1000}   # for every algorithm (validated against each algorithm's config)
    algo_settings: {rma3c: {gda_steps: 5}}
    eval: {modes: [none, noise, chi*, best-response], episodes: 2000, runs: 10, br_episodes: 2000,
           br_settings: {}}    # the best-response trainer's RMA3C settings (e.g. warmup_steps)
    resources: {cpus_per_trial: 1, max_concurrent: null}
    checkpoint_every: 10
    snapshot_every: 1                # --no-shared-fs: upload every k-th checkpoint to MLflow (and the final one)
    groups: [{name: main}, {name: budget, d: [0.5, 1.0], train_modes: [none]}]

``chi*`` (train or test) is the RMA3C adversary of the same group, task, seed and d: it needs rma3c among the
group's algorithms. The registry's flags shape the expansion: an algorithm that trains its own adversary
(``has_adversary``) trains against nothing else; a ``cooperative_only`` one (MAPPO) is skipped on competitive
tasks (ka, pd), as in the paper; a best-response test is left out where the registry says it does not apply.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import asdict, dataclass, replace
from dataclasses import field as dc_field  # "field" names a sweep-file field below
from pathlib import Path

import yaml

from rma3c_ray.algorithms import ALGORITHMS
from rma3c_ray.envs import TASKS, check_budget, get_task
from rma3c_ray.errors import UserError
from rma3c_ray.runs.settings import build_config

MERGED_KEYS = ("settings", "eval", "resources")  # a group's mapping adds to the top-level one, key by key


def _merge_group(defaults: dict, g: dict) -> dict:
    """The group's effective fields (mappings merged, see the module doc; ill-typed values are left for the
    field checks to report)."""
    out = {**defaults, **g}
    for k in MERGED_KEYS:
        if isinstance(defaults.get(k), dict) and isinstance(g.get(k), dict):
            out[k] = {**defaults[k], **g[k]}
    top, mine = defaults.get("algo_settings"), g.get("algo_settings")
    if isinstance(top, dict) and isinstance(mine, dict):
        out["algo_settings"] = {**top, **{a: {**top[a], **s} if isinstance(top.get(a), dict) and isinstance(s, dict)
                                          else s for a, s in mine.items()}}
    return out


GROUP_KEYS = ("name", "algorithms", "tasks", "seeds", "train_modes", "episodes", "d", "settings", "algo_settings",
              "eval", "chi_group")
TOP_KEYS = GROUP_KEYS + ("description", "experiment", "groups", "resources", "checkpoint_every", "snapshot_every")
EVAL_KEYS = ("modes", "episodes", "runs", "br_episodes", "br_settings", "br_restarts")
RESOURCE_KEYS = ("cpus_per_trial", "max_concurrent")
TRAIN_MODES = ("none", "noise", "chi*", "chi*-random")
EVAL_MODES = ("none", "noise", "chi*", "noise+chi*", "own", "noise+own", "chi*-random", "best-response",
              "random-vertex", "mad", "critic")
ATTACK_MODES = ("random-vertex", "mad", "critic")  # per-state attacks (``perturbation.attacks``; AlgoSpec.attacks)
CHI_MODES = ("chi*", "noise+chi*")  # the eval modes that need the chi group's RMA3C adversary
OWN_MODES = ("own", "noise+own")    # the policy's own co-trained adversary: algorithms with has_adversary only
# MLflow metric names allow no '*' or '+': test/<metric key>/...
EVAL_METRIC_KEY = {"none": "none", "noise": "noise", "chi*": "chistar", "noise+chi*": "noise_chistar", "own": "own",
                   "noise+own": "noise_own", "chi*-random": "chistar_random", "best-response": "best_response",
                   "random-vertex": "random_vertex", "mad": "mad", "critic": "critic"}
MODE_TAG = {"none": "none", "noise": "noise", "chi*": "chistar", "chi*-random": "chirandom"}
NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")  # used with fullmatch: re.match(...$) accepted a trailing newline
PAPER_EVAL = {"modes": ["none", "noise", "chi*"], "episodes": 2000, "runs": 10, "br_episodes": 2000,
              "br_settings": {}, "br_restarts": 1}


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep: (group, algorithm, task, seed, training mode, budget d)."""

    key: str
    group: str
    algo: str
    task: str
    seed: int
    train_mode: str
    d: float
    episodes: int
    settings: dict
    eval_modes: tuple
    eval_episodes: int
    eval_runs: int
    br_episodes: int
    chi_group: str = ""  # the group whose RMA3C trial is this trial's chi* ("": its own group)
    br_settings: dict = dc_field(default_factory=dict)  # RMA3C settings of the best-response adversary's trainer
    br_restarts: int = 1  # independently seeded best responses; the test result is the worst
    chi_only: bool = False  # trained only as a chunk's chi* source (sweep --train-chi): no tests, not reported
    trained_by: str = ""  # the trial whose training this one shares (``share_trainings``): tested, not trained

    @property
    def chi_key(self) -> str:
        """Key of the RMA3C trial whose adversary is this trial's chi* (train mode chi*, eval chi*, noise+chi*)."""
        return rma3c_key(self.chi_group or self.group, self.task, self.seed, self.d)

    @property
    def needs_chi(self) -> bool:
        return self.train_mode == "chi*" or any(m in CHI_MODES for m in self.eval_modes)

    @property
    def depends_on(self) -> str | None:
        """Key of the RMA3C trial whose adversary this trial trains against (chi*), if any."""
        return self.chi_key if self.train_mode == "chi*" else None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["eval_modes"] = list(self.eval_modes)
        return d


def rma3c_key(group: str, task: str, seed: int, d: float) -> str:
    return trial_key(group, "rma3c", task, seed, "none", d)


def trial_key(group: str, algo: str, task: str, seed: int, mode: str, d: float) -> str:
    return f"{group}.{algo}-{task}-s{seed}-{MODE_TAG[mode]}-d{d:g}"


@dataclass
class SweepSpec:
    name: str
    experiment: str
    description: str
    cpus_per_trial: float
    max_concurrent: int | None
    checkpoint_every: int
    snapshot_every: int
    trials: list
    skipped: list  # (what, why) pairs: combinations left out on purpose (MAPPO on competitive tasks)
    raw: dict  # the file's content (what is stored with the sweep and compared on --resume)

    def trial(self, key: str) -> Trial:
        for t in self.trials:
            if t.key == key:
                return t
        raise KeyError(key)


class _Where:
    def __init__(self, path: str):
        self.path = path

    def fail(self, field: str, msg: str):
        raise UserError(f"{self.path}: {field}: {msg}")


def _kind(v) -> str:
    """A value's kind in YAML's words (a message names what the user wrote, not a Python type)."""
    if v is None:
        return "null (an empty value)"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list"}.get(
        type(v), type(v).__name__)


def _suggest(key: str, allowed) -> str:
    close = difflib.get_close_matches(key, allowed, n=1)
    return f" (did you mean {close[0]!r}?)" if close else f" (allowed: {', '.join(allowed)})"


def _check_keys(w: _Where, field: str, data: dict, allowed) -> None:
    for k in data:
        if not isinstance(k, str) or k not in allowed:
            w.fail(field or "top level", f"unknown key {k!r}{_suggest(str(k), allowed)}")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _pos_int(w, field, v, minimum=1) -> int:
    if not _is_int(v) or v < minimum:
        w.fail(field, f"must be an integer >= {minimum}, got {v!r}")
    return v


def _names(w, field, v, known, what) -> list:
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not v:
        w.fail(field, f"must be a non-empty list of {what}, got {v!r}")
    out = []
    for i, item in enumerate(v):
        if not isinstance(item, str) or item not in known:
            w.fail(f"{field}[{i}]", f"unknown {what[:-1]} {item!r}{_suggest(str(item), list(known))}")
        if item in out:
            w.fail(f"{field}[{i}]", f"{item!r} is listed twice")
        out.append(item)
    return out


def _seeds(w, field, v) -> list:
    if _is_int(v):
        if v < 1:
            w.fail(field, f"a seed count must be >= 1, got {v}")
        return list(range(v))
    if not isinstance(v, list) or not v:
        w.fail(field, f"must be a seed count or a non-empty list of integers, got {v!r}")
    for i, s in enumerate(v):
        if not _is_int(s) or s < 0:
            w.fail(f"{field}[{i}]", f"seeds must be non-negative integers, got {s!r}")
    if len(set(v)) != len(v):
        w.fail(field, "a seed is listed twice")
    return list(v)


def _budgets(w, field, v) -> list:
    vals = v if isinstance(v, list) else [v]
    if not vals:
        w.fail(field, "must be a budget or a non-empty list of budgets")
    out = []
    for i, x in enumerate(vals):
        f = field if not isinstance(v, list) else f"{field}[{i}]"
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            w.fail(f, f"budget d must be a number, got {x!r}")
        try:
            check_budget(float(x))
        except UserError as e:
            w.fail(f, str(e))
        out.append(float(x))
    if len({f"{x:g}" for x in out}) != len(out):  # trial keys, directories and MLflow tags name d as {d:g}
        w.fail(field, "a budget is listed twice (budgets equal to 6 significant digits name the same trials)")
    return out


def _mapping(w, field, v) -> dict:
    if v is None:
        return {}
    if not isinstance(v, dict):
        w.fail(field, f"must be a mapping, got {_kind(v)}")
    for k in v:
        if not isinstance(k, str):
            w.fail(field, f"keys must be strings, got {k!r}")
    return v


def _episodes(w, field, v, algos) -> dict:
    if isinstance(v, dict):
        _check_keys(w, field, v, list(algos))
        for a in algos:
            if a not in v:
                w.fail(field, f"no budget for {a!r}")
        return {a: _pos_int(w, f"{field}.{a}", v[a]) for a in algos}
    return {a: _pos_int(w, field, v) for a in algos}


def _eval(w, field, v, has_rma3c) -> dict:
    v = _mapping(w, field, v)
    _check_keys(w, field, v, EVAL_KEYS)
    out = dict(PAPER_EVAL)
    if not has_rma3c:
        out["modes"] = ["none", "noise"]
    out.update(v)
    out["modes"] = _names(w, f"{field}.modes", out["modes"], EVAL_MODES, "evaluation modes")
    for k in ("episodes", "runs", "br_episodes", "br_restarts"):
        _pos_int(w, f"{field}.{k}", out[k])
    out["br_settings"] = dict(_mapping(w, f"{field}.br_settings", out["br_settings"]))
    return out


def parse_spec(data, path: str = "<sweep>") -> SweepSpec:
    """Validate a sweep mapping and expand it into trials; UserError names the first bad field."""
    w = _Where(path)
    if not isinstance(data, dict):
        raise UserError(f"{path}: a sweep file must be a mapping of key: value")
    _check_keys(w, "", data, TOP_KEYS)
    name = data.get("name")
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        w.fail("name", f"required, letters/digits/_/- only (1-64), got {name!r}")
    experiment = data.get("experiment", f"sweep-{name}")
    if not isinstance(experiment, str) or not experiment.strip():
        w.fail("experiment", f"must be a non-empty string, got {experiment!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        w.fail("description", "must be a string")
    res = _mapping(w, "resources", data.get("resources"))
    _check_keys(w, "resources", res, RESOURCE_KEYS)
    cpus = res.get("cpus_per_trial", 1)
    if isinstance(cpus, bool) or not isinstance(cpus, (int, float)) or not 0 < cpus <= 1024:
        w.fail("resources.cpus_per_trial", f"must be a number in (0, 1024], got {cpus!r}")
    max_conc = res.get("max_concurrent")
    if max_conc is not None:
        _pos_int(w, "resources.max_concurrent", max_conc)
    ckpt_every = _pos_int(w, "checkpoint_every", data.get("checkpoint_every", 10))
    snap_every = _pos_int(w, "snapshot_every", data.get("snapshot_every", 1))

    defaults = {k: data[k] for k in GROUP_KEYS if k in data and k != "name"}
    groups = data.get("groups")
    if groups is None:
        groups = [{"name": "main"}]
    if not isinstance(groups, list) or not groups:
        w.fail("groups", "must be a non-empty list of group mappings")

    trials: list[Trial] = []
    skipped: list = []
    seen_groups: set = set()
    for gi, g in enumerate(groups):
        gf = f"groups[{gi}]"
        if not isinstance(g, dict):
            w.fail(gf, f"must be a mapping, got {_kind(g)}")
        _check_keys(w, gf, g, GROUP_KEYS)
        gname = g.get("name", "main" if len(groups) == 1 else None)
        if not isinstance(gname, str) or not NAME_RE.fullmatch(gname):
            w.fail(f"{gf}.name", f"required, letters/digits/_/- only, got {gname!r}")
        if gname in seen_groups:
            w.fail(f"{gf}.name", f"group {gname!r} is defined twice")
        seen_groups.add(gname)
        _expand_group(w, gname, lambda k, gi=gi, g=g: f"groups[{gi}].{k}" if k in g else k,
                      _merge_group(defaults, g), trials, skipped)
    if not trials:
        w.fail("groups", "the sweep expands to no trials")
    keys = {t.key for t in trials}
    for t in trials:  # chi* comes from an RMA3C trial of the chi group with the same task, seed and d
        if t.needs_chi and t.chi_key not in keys:
            where = next((f"groups[{i}]" for i, g in enumerate(groups) if g.get("name", "main") == t.group), "")
            field = f"{where}.chi_group" if t.chi_group else f"{where}.algorithms".lstrip(".")
            w.fail(field, f"{t.key} tests or trains against chi*, the adversary of {t.chi_key}, which the sweep "
                          f"does not train: add rma3c to group {t.chi_group or t.group!r}")
    return SweepSpec(name=name, experiment=experiment, description=description, cpus_per_trial=float(cpus),
                     max_concurrent=max_conc, checkpoint_every=ckpt_every, snapshot_every=snap_every,
                     trials=trials, skipped=skipped, raw=data)


def _expand_group(w, gname: str, field, merged: dict, trials: list, skipped: list) -> None:
    """Validate one group's effective fields (``field(k)`` names where a key came from) and append its trials,
    and the combinations it leaves out on purpose, to ``trials`` / ``skipped``."""
    for req in ("algorithms", "tasks", "episodes"):
        if req not in merged:
            w.fail(field(req), "required")
    algos = _names(w, field("algorithms"), merged["algorithms"], ALGORITHMS, "algorithms")
    tasks = [get_task(t).name for t in _names(w, field("tasks"), merged["tasks"], TASKS, "tasks")]
    seeds = _seeds(w, field("seeds"), merged.get("seeds", [0]))
    modes = _names(w, field("train_modes"), merged.get("train_modes", ["none"]), TRAIN_MODES, "train modes")
    budgets = _episodes(w, field("episodes"), merged["episodes"], algos)
    ds = _budgets(w, field("d"), merged.get("d", 1.0))
    common = _mapping(w, field("settings"), merged.get("settings"))
    per_algo = _mapping(w, field("algo_settings"), merged.get("algo_settings"))
    _check_keys(w, field("algo_settings"), per_algo, list(ALGORITHMS))
    for a, s in per_algo.items():
        _mapping(w, f"{field('algo_settings')}.{a}", s)
    chi_group = merged.get("chi_group", "")
    if chi_group and (not isinstance(chi_group, str) or not NAME_RE.fullmatch(chi_group)):
        w.fail(field("chi_group"), f"must name a group of this sweep, got {chi_group!r}")
    has_rma3c = "rma3c" in algos or bool(chi_group)
    if "chi*" in modes and not has_rma3c and any(not ALGORITHMS[a].has_adversary for a in algos):
        w.fail(field("train_modes"), "chi* trains against RMA3C's adversary: add rma3c to algorithms")
    ev = _eval(w, field("eval"), merged.get("eval"), has_rma3c)
    if any(m in CHI_MODES for m in ev["modes"]) and not has_rma3c:
        w.fail(f"{field('eval')}.modes", "chi* tests against RMA3C's adversary: add rma3c to algorithms "
                                         "(or name a chi_group)")
    for a in algos:
        for key in ("d", "seed", "task", "train_perturb"):
            if key in common or key in per_algo.get(a, {}):
                w.fail(field("settings") if key in common else f"{field('algo_settings')}.{a}",
                       f"{key!r} is set by the sweep itself (use the sweep's own field)")
    for d in ds:
        for task in tasks:
            for a in algos:
                spec = ALGORITHMS[a]
                settings = {**common, **per_algo.get(a, {}), "d": d}
                if spec.cooperative_only and not TASKS[task].cooperative:
                    try:  # skipped, but a typo in its settings is still an error of the file
                        spec.make_config().settings(**settings)
                    except UserError as e:
                        w.fail(field("algo_settings") if a in per_algo else field("settings"), f"{a}: {e}")
                    skipped.append((f"{gname}: {a} on {task}", "cooperative tasks only (as in the paper)"))
                    continue
                try:  # every (algorithm, task) pair is validated before anything runs
                    cfg = build_config(a, task, 0, "none", settings)
                except UserError as e:
                    w.fail(field("algo_settings") if a in per_algo else field("settings"), f"{a} on {task}: {e}")
                reason = cfg.no_update_reason(budgets[a])
                if reason:  # it would finish with an untrained policy and report its return as a result
                    w.fail(field("episodes"), reason)
                if "best-response" in ev["modes"] and not spec.no_best_response:
                    _check_best_response_budget(w, field("eval"), ev["br_episodes"], settings, ev["br_settings"])
                a_modes = ["none"] if spec.has_adversary else modes  # it trains against its own adversary
                a_eval = tuple(x for x in ev["modes"] if not (x == "best-response" and spec.no_best_response)
                               and not (x in OWN_MODES and not spec.has_adversary)
                               and not (x in ATTACK_MODES and x not in spec.attacks))
                for seed in seeds:
                    for m in a_modes:
                        trials.append(Trial(
                            key=trial_key(gname, a, task, seed, m, d), group=gname, algo=a, task=task,
                            seed=seed, train_mode=m, d=d, episodes=budgets[a], settings=settings,
                            eval_modes=a_eval, eval_episodes=ev["episodes"], eval_runs=ev["runs"],
                            br_episodes=ev["br_episodes"], chi_group=chi_group, br_settings=ev["br_settings"],
                            br_restarts=ev["br_restarts"]))
                if "best-response" in ev["modes"] and "best-response" not in a_eval:
                    skipped.append((f"{gname}: best-response test of {a} on {task}",
                                    f"not available: {spec.no_best_response}"))
                for x in ev["modes"]:
                    if x in ATTACK_MODES and x not in spec.attacks:
                        skipped.append((f"{gname}: {x} test of {a} on {task}", f"{a} policies support "
                                        f"{', '.join(spec.attacks)}"))
                if any(m in OWN_MODES for m in ev["modes"]) and not spec.has_adversary:
                    skipped.append((f"{gname}: own-adversary tests of {a} on {task}", "it has no adversary of its own"))


def _check_best_response_budget(w, field: str, br_episodes: int, settings: dict, br_settings: dict) -> None:
    from rma3c_ray.orchestration.evaluation import best_response_untrained  # deferred: the CLI imports this module

    try:
        reason = best_response_untrained(br_episodes, settings, br_settings)
    except UserError as e:
        w.fail(f"{field}.br_settings", str(e))
    if reason:
        w.fail(f"{field}.br_episodes", reason)


# settings that only say where and how hard a perturbation acts: a training under none never reads them
THREAT_KEYS = ("d", "perturb_scope", "d_units", "attacked_agents")


def share_trainings(spec: SweepSpec) -> SweepSpec:
    """Each training once: a trial that trains under no perturbation with an algorithm that has no adversary of
    its own (MADDPG, M3DDPG, MAPPO under ``none``) never reads the budget or the threat model, so the same
    algorithm, task, seed, budget of episodes and other settings in another group (another d or threat model)
    is the same training. The first such trial of the sweep trains; the others name it in ``trained_by`` and
    are only tested, under their own group's d and threat model, in an MLflow run of their own that holds a
    copy of the training's params and metrics (``jobs.adopt_training``)."""
    owners: dict = {}
    out = []
    for t in spec.trials:
        if t.train_mode == "none" and not ALGORITHMS[t.algo].has_adversary and not t.chi_only:
            rest = tuple(sorted((k, repr(v)) for k, v in t.settings.items() if k not in THREAT_KEYS))
            owner = owners.setdefault((t.algo, t.task, t.seed, t.episodes, rest), t.key)
            if owner != t.key:
                t = replace(t, trained_by=owner)
        out.append(t)
    return replace(spec, trials=out)


def select_chunk(spec: SweepSpec, seeds: list[int] | None = None, groups: list[str] | None = None,
                 provided: frozenset[str] = frozenset(), train_chi: bool = False) -> SweepSpec:
    """The sweep restricted to ``seeds`` and ``groups``, each training once within it (``share_trainings``): a chunk
    of a sweep too long for one sitting; the trial keys stay those of the whole sweep, so the chunks' reports merge
    into its table (``report --merge``). A chunk must hold the chi group of its chi* tests (they need that group's
    RMA3C run of the same seed), unless those RMA3C trials' adversaries are ``provided`` (keys; ``sweep
    --chi-from``: an earlier chunk's), or ``train_chi``: then the chunk trains those RMA3C trials too, for their
    adversaries only (``chi_only``: no tests of their own, left out of the report, so a chunk's report never repeats
    another chunk's trial)."""
    trials = spec.trials
    for flag, want, have in (("--seeds", seeds, sorted({t.seed for t in trials})),
                             ("--groups", groups, sorted({t.group for t in trials}, key=str))):
        unknown = [x for x in want or () if x not in have]
        if unknown:
            raise UserError(f"{flag} {','.join(map(str, unknown))}: not in sweep {spec.name!r} "
                            f"(it has: {','.join(map(str, have))})")
    trials = [t for t in trials if (seeds is None or t.seed in seeds) and (groups is None or t.group in groups)]
    keys = {t.key for t in trials}
    missing = sorted({t.chi_key for t in trials if t.needs_chi and t.chi_key not in keys | provided})
    if missing and train_chi:  # first in the list: the train stage starts the chi* sources first
        return share_trainings(replace(spec, trials=[replace(t, eval_modes=(), chi_only=True) for t in spec.trials
                                                     if t.key in missing] + trials))
    if missing:
        lacking = sorted({k.split(".")[0] for k in missing})
        raise UserError(f"--groups: the chunk's chi* tests need group(s) {','.join(lacking)} in the same chunk, "
                        f"or their adversaries from --chi-from, or --train-chi (missing: {', '.join(missing)})")
    return share_trainings(replace(spec, trials=trials))


def load_spec(path: str | Path) -> SweepSpec:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise UserError(f"cannot read sweep file {path}: {e.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise UserError(f"sweep file {path} is not valid YAML{where}: {getattr(e, 'problem', None) or e}") from None
    return parse_spec(data, str(path))
