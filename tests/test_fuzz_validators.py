"""Fuzzing the validators with hypothesis: random settings, perturbation strings and env options either
pass or raise a UserError (a one-line message), never any other exception."""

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
def test_build_config_accepts_or_raises_user_error(algo, task, seed, perturb, overrides):
    try:
        build_config(algo, task, seed, perturb, overrides)
    except UserError as e:
        assert _one_line(e), str(e)


@settings(max_examples=80, deadline=None)
@given(items=st.lists(st.text(max_size=12), max_size=4))
@example(items=["0\n=\x1f"])  # control characters from the user: shown escaped, still one line
def test_set_parser(items):
    try:
        out = _parse_overrides(items)
        assert all(isinstance(k, str) and k for k in out)
    except UserError as e:
        assert _one_line(e)


@settings(max_examples=100, deadline=None)
@given(text=st.text(max_size=20))
def test_parse_perturb(text):
    try:
        spec = parse_perturb(text)
        assert spec.mode in ("none", "noise", "adversary")
    except UserError as e:
        assert _one_line(e)


@settings(max_examples=40, deadline=None)
@given(d=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3), st.none()),
       std=st.one_of(st.floats(-2, 2), st.just(float("nan"))), n=st.one_of(st.integers(-2, 7), st.none()),
       mode=st.sampled_from(["none", "noise", "gauss"]))
@example(d=1.06137120408508e+38, std=1.0, n=2, mode="noise")  # finite, but overflows float32 observations
def test_make_env_options(d, std, n, mode):
    try:
        env = make_env("cn", perturb=mode, d=d, noise_std=std, n_agents=n)
        obs, _ = env.reset(seed=0)
        assert all(math.isfinite(float(o.sum())) for o in obs.values())
    except UserError as e:
        assert _one_line(e)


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
GOOD = {"name": "f", "algorithms": ["rma3c", "maddpg"], "tasks": ["cn"], "episodes": 10, "seeds": 2,
        "train_modes": ["none", "chi*"]}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example(changes={"groups": [None]}, drop=[])  # once found by the fuzzer: "got NoneType"
@given(changes=st.dictionaries(st.sampled_from(SWEEP_KEYS), NODE, max_size=4),
       drop=st.lists(st.sampled_from(list(GOOD)), max_size=2))
def test_random_sweep_files_pass_or_name_the_field(changes, drop):
    from rma3c_ray.orchestration.sweep.spec import parse_spec

    data = {k: v for k, v in {**GOOD, **changes}.items() if k not in drop}
    try:
        spec = parse_spec(data, "fuzz.yaml")
        assert spec.trials and len({t.key for t in spec.trials}) == len(spec.trials)
    except UserError as e:
        assert _one_line(e) and str(e).startswith("fuzz.yaml"), str(e)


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
