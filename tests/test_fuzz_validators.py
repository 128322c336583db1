"""Fuzzing the validators with hypothesis: random settings, perturbation strings and env options either
pass or raise a UserError (a one-line message), never any other exception. When a value is accepted, the test
checks that it round-trips and obeys the documented constraint: a validator that silently accepted garbage
would fail here."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rma3c_ray.algorithms import ALGORITHMS
from rma3c_ray.envs import make_env, parse_perturb
from rma3c_ray.errors import UserError
from rma3c_ray.runs.train import _parse_overrides, build_config

KEYS = ["actor_lr", "critic_lr", "gamma", "tau", "d", "warmup_steps", "buffer_size", "train_every",
        "train_batch_size_per_learner", "hidden", "gda_steps", "adversary_lr", "episode_len", "noise_std",
        "steps_per_iteration", "clip_param", "num_epochs", "entropy_coeff", "lambda_", "grad_clip", "grad_clip_per",
        "bogus"]
VALUES = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                   st.booleans(), st.none(), st.lists(st.integers(-5, 100), max_size=3))


def _one_line(e: Exception) -> bool:
    """One line that names the problem (not a Python type error leaking through)."""
    msg = str(e).strip()
    return "\n" not in msg and "not supported between" not in msg and "NoneType" not in msg


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(algo=st.sampled_from(list(ALGORITHMS) + ["dqn"]), task=st.sampled_from(["cn", "et", "ka", "zz"]),
       seed=st.one_of(st.integers(-5, 10**6), st.text(max_size=3)),
       perturb=st.sampled_from(["none", "noise", "adversary", "adversary:/nonexistent", "x"]),
       overrides=st.dictionaries(st.sampled_from(KEYS), VALUES, max_size=4))
@example(algo="maddpg", task="cn", seed=0, perturb="none", overrides={"train_batch_size_per_learner": None})
def test_build_config_accepts_or_raises_user_error(algo, task, seed, perturb, overrides):
    try:
        cfg = build_config(algo, task, seed, perturb, overrides)
    except UserError as e:
        assert _one_line(e), str(e)
        return
    assert (cfg.algo_name, cfg.task, cfg.seed, cfg.train_perturb) == (algo, task, seed, perturb)
    _check_accepted(cfg, overrides)


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# the documented constraint of each fuzzed setting (config docstrings; the paper's values satisfy them)
CONSTRAINTS = {
    "actor_lr": lambda v: _number(v) and v > 0, "critic_lr": lambda v: _number(v) and v > 0,
    "adversary_lr": lambda v: _number(v) and v > 0, "gamma": lambda v: _number(v) and 0 <= v < 1,
    "tau": lambda v: _number(v) and 0 < v <= 1, "d": lambda v: _number(v) and 0 <= v <= 1e6,
    "warmup_steps": lambda v: isinstance(v, int) and v >= 1, "buffer_size": lambda v: isinstance(v, int) and v >= 1,
    "train_every": lambda v: isinstance(v, int) and v >= 1, "gda_steps": lambda v: isinstance(v, int) and v >= 1,
    "train_batch_size_per_learner": lambda v: isinstance(v, int) and v >= 1,
    "episode_len": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1,
    "steps_per_iteration": lambda v: isinstance(v, int) and v >= 1,
    "hidden": lambda v: len(v) >= 1 and all(isinstance(h, int) and h > 0 for h in v),
    "grad_clip": lambda v: _number(v) and v > 0, "grad_clip_per": lambda v: v in ("network", "tensor"),
    "noise_std": lambda v: _number(v) or v is not None,  # only checked where noise is used (below)
}


def _check_accepted(cfg, overrides: dict) -> None:
    """An accepted setting is the config's value, and obeys its constraint."""
    for k, v in overrides.items():
        got = getattr(cfg, k)
        assert got == (tuple(v) if k == "hidden" and isinstance(v, list) else v), (k, v, got)
        if k in CONSTRAINTS and hasattr(cfg, "gda_steps") | (k != "gda_steps"):
            assert CONSTRAINTS[k](got), (k, got)
    if hasattr(cfg, "warmup_steps"):  # the replay family's orderings
        assert cfg.train_batch_size_per_learner <= cfg.warmup_steps <= cfg.buffer_size
    if parse_perturb(cfg.train_perturb).mode == "noise":
        assert _number(cfg.noise_std) and cfg.noise_std > 0


@settings(max_examples=80, deadline=None)
@given(items=st.lists(st.text(max_size=12), max_size=4))
@example(items=["0\n=\x1f"])  # control characters from the user: shown escaped, still one line
def test_set_parser(items):
    try:
        out = _parse_overrides(items)
    except UserError as e:
        assert _one_line(e)
        return
    assert list(out) == list(dict.fromkeys(i.partition("=")[0].strip() for i in items))  # every key=value, in order
    assert all(isinstance(k, str) and k for k in out)


@settings(max_examples=100, deadline=None)
@given(text=st.text(max_size=20))
@example(text="adversary:random:")
@example(text="noise+adversary:random:12")
def test_parse_perturb(text):
    from rma3c_ray.perturbation import ADVERSARY_MODES, PERTURB_MODES

    try:
        spec = parse_perturb(text)
    except UserError as e:
        assert _one_line(e)
        return
    assert spec.mode in PERTURB_MODES and str(spec) == text  # round-trips
    assert (spec.source is not None) == (spec.mode in ADVERSARY_MODES) and (spec.source is None or spec.source)
    if spec.random_seed is not None:
        assert 0 <= spec.random_seed < 2**32


@settings(max_examples=40, deadline=None)
@given(d=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3), st.none()),
       std=st.one_of(st.floats(-2, 2), st.just(float("nan"))), n=st.one_of(st.integers(-2, 7), st.none()),
       mode=st.sampled_from(["none", "noise", "gauss"]))
@example(d=1.06137120408508e+38, std=1.0, n=2, mode="noise")  # finite, but overflows float32 observations
def test_make_env_options(d, std, n, mode):
    try:
        env = make_env("cn", perturb=mode, d=d, noise_std=std, n_agents=n)
        obs, infos = env.reset(seed=0)
    except UserError as e:
        assert _one_line(e)
        return
    assert all(math.isfinite(float(o.sum())) for o in obs.values())
    assert len(obs) == (3 if n is None else n)
    for a, o in obs.items():  # the perturbation stays in the admissible ball of radius d (Def. 3.1)
        assert float(abs(o - infos[a]["true_obs"]).max()) <= float(d) + 1e-5


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(algo=st.sampled_from(list(ALGORITHMS)), perturb=st.sampled_from(["none", "noise"]),
       overrides=st.dictionaries(st.sampled_from(KEYS), VALUES, min_size=1, max_size=3))
@example(algo="maddpg", perturb="none", overrides={"warmup_steps": "\n"})
def test_settings_on_valid_runs(algo, perturb, overrides):
    try:
        build_config(algo, "cn", 0, perturb if algo != "rma3c" else "none", overrides)
    except UserError as e:
        assert _one_line(e), str(e)


# ------------------------------------------------------------------------------------------ sweep files / CLI
SWEEP_KEYS = ["name", "algorithms", "tasks", "seeds", "train_modes", "episodes", "d", "settings", "algo_settings",
              "eval", "resources", "checkpoint_every", "groups", "experiment", "algos", "bogus"]
LEAF = st.one_of(st.integers(-3, 50), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
                 st.booleans(), st.none(),
                 st.sampled_from(["rma3c", "maddpg", "mappo", "cn", "ka", "chi*", "noise", "best-response"]))
NODE = st.recursive(LEAF, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                  st.dictionaries(st.sampled_from(SWEEP_KEYS + KEYS + ["modes", "runs"]),
                                                                  inner, max_size=3)), max_leaves=8)
GOOD = {"name": "f", "algorithms": ["rma3c", "maddpg"], "tasks": ["cn"], "episodes": 1100, "seeds": 2,
        "train_modes": ["none", "chi*"]}  # 1100 episodes: past the default replay warm-up


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example(changes={"groups": [None]}, drop=[])  # once found by the fuzzer: "got NoneType"
@given(changes=st.dictionaries(st.sampled_from(SWEEP_KEYS), NODE, max_size=4),
       drop=st.lists(st.sampled_from(list(GOOD)), max_size=2))
def test_random_sweep_files_pass_or_name_the_field(changes, drop):
    from rma3c_ray.orchestration.sweep.spec import parse_spec

    data = {k: v for k, v in {**GOOD, **changes}.items() if k not in drop}
    try:
        spec = parse_spec(data, "fuzz.yaml")
    except UserError as e:
        assert _one_line(e) and str(e).startswith("fuzz.yaml"), str(e)
        return
    from rma3c_ray.envs import TASKS
    from rma3c_ray.orchestration.sweep.spec import EVAL_MODES, NAME_RE, TRAIN_MODES

    assert spec.trials and len({t.key for t in spec.trials}) == len(spec.trials)
    assert NAME_RE.fullmatch(spec.name) and spec.cpus_per_trial > 0 and spec.checkpoint_every >= 1
    for t in spec.trials:  # every accepted trial is one the tools can run
        assert t.algo in ALGORITHMS and t.task in TASKS and t.train_mode in TRAIN_MODES
        assert isinstance(t.seed, int) and t.seed >= 0 and 0 <= t.d <= 1e6 and t.episodes >= 1
        assert set(t.eval_modes) <= set(EVAL_MODES) and t.eval_episodes >= 1 and t.eval_runs >= 1
        assert t.depends_on is None or t.depends_on in {u.key for u in spec.trials}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(argv=st.lists(st.one_of(st.sampled_from(["sweep", "tune", "report", "--resume", "--check", "--num-cpus",
                                                "--trials", "--algo", "--env", "maddpg", "cn", "-1", "0", "x.yaml",
                                                "--address", "--episodes", "--storage", "demo", "ui", "--port"]),
                               st.text(max_size=5)), min_size=1, max_size=6))
def test_random_cli_arguments_fail_cleanly(argv):
    """Parsing never raises anything but UserError; commands that need a file or a cluster are not run."""
    from rma3c_ray.cli import build_parser

    try:
        build_parser().parse_args(argv)
    except UserError as e:
        assert _one_line(e), str(e)
    except SystemExit as e:  # --help
        assert e.code == 0
