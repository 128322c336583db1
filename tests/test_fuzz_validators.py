"""Fuzzing the validators with hypothesis: random settings, perturbation strings and env options either
pass or raise a UserError (a one-line message), never any other exception. When a value is accepted, the test
checks that it round-trips and obeys the documented constraint.

Random combinations rarely reach a validator's accept path, so each setting every registered algorithm declares
is also tested alone, deterministically (``test_each_setting_accepts_its_valid_values_and_refuses_the_rest``,
from the constraint table RULES): a validator that silently accepted garbage, or lost a check, fails there."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rma3c_ray.algorithms import ALGORITHMS
from rma3c_ray.envs import make_env, parse_perturb
from rma3c_ray.errors import UserError
from rma3c_ray.runs.train import _parse_overrides, build_config

pytestmark = pytest.mark.unit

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


def _int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


# the documented constraint of each fuzzed setting (config docstrings; the paper's values satisfy them)
CONSTRAINTS = {
    "actor_lr": lambda v: _number(v) and v > 0, "critic_lr": lambda v: _number(v) and v > 0,
    "adversary_lr": lambda v: _number(v) and v > 0, "gamma": lambda v: _number(v) and 0 <= v < 1,
    "tau": lambda v: _number(v) and 0 < v <= 1, "d": lambda v: _number(v) and 0 <= v <= 1e6,
    "warmup_steps": lambda v: isinstance(v, int) and v >= 1, "buffer_size": lambda v: isinstance(v, int) and v >= 1,
    "train_every": lambda v: _int(v) and v >= 1, "gda_steps": lambda v: _int(v) and v >= 1,
    "train_batch_size_per_learner": lambda v: _int(v) and v >= 1,
    "episode_len": lambda v: _int(v) and v >= 1,
    "steps_per_iteration": lambda v: _int(v) and v >= 1,
    "hidden": lambda v: len(v) >= 1 and all(_int(h) and h > 0 for h in v),
    "grad_clip": lambda v: _number(v) and v > 0, "grad_clip_per": lambda v: v in ("network", "tensor"),
    "clip_param": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0,  # inf: no clipping
    "num_epochs": lambda v: _int(v) and v >= 1, "entropy_coeff": lambda v: _number(v) and v >= 0,
    "lambda_": lambda v: _number(v) and 0 <= v <= 1,
}
NOISE = ("noise_std", "noise_low", "noise_high")  # only checked where noise is used (below)


def _check_accepted(cfg, overrides: dict) -> None:
    """An accepted setting is the config's value, and obeys its constraint (but for the validator gaps listed
    in KNOWN_GAPS, below)."""
    for k, v in overrides.items():
        got = getattr(cfg, k)
        assert got == (tuple(v) if k == "hidden" and isinstance(v, list) else v), (k, v, got)
        if k in CONSTRAINTS and (k != "gda_steps" or hasattr(cfg, "gda_steps")) and not _known_gap(cfg.algo_name, k, v):
            assert CONSTRAINTS[k](got), (k, got)
    if hasattr(cfg, "warmup_steps"):  # the replay family's orderings
        assert cfg.train_batch_size_per_learner <= cfg.warmup_steps <= cfg.buffer_size
    noisy = parse_perturb(cfg.train_perturb).mode == "noise"
    if noisy and not any(_known_gap(cfg.algo_name, k, overrides[k]) for k in NOISE if k in overrides):
        assert all(_number(getattr(cfg, k)) for k in NOISE) and cfg.noise_std > 0 and cfg.noise_low < cfg.noise_high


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
        cfg = build_config(algo, "cn", 0, perturb if algo != "rma3c" else "none", overrides)
    except UserError as e:
        assert _one_line(e), str(e)
        return
    _check_accepted(cfg, overrides)


# ------------------------------------------------------------------------ every declared setting, one at a time
# The hypothesis tests above change up to 4 keys at once, so almost every example is refused for some other key
# and the accept path is rarely reached: a validator check deleted outright (MADDPG's tau) went unnoticed. Here
# each setting every algorithm of the registry declares is changed alone, from the defaults, through
# build_config: its valid values are accepted and read back, each value its constraint rules out is refused
# with a one-line UserError that names it. RULES is read off the validators (``validate()`` of each
# algorithm's config, ``TaskSettings.validate_task_settings``) and their docstrings.
NAN, INF = float("nan"), float("inf")
NOT_A_NUMBER = ("abc", "0.5", None, True, [])  # None: "needs a value"; True: a bool is no number
NOT_A_FLAG = ("abc", "true", 1, 0, None, NAN, [])
NOT_A_CHOICE = ("abc", 1, True, None, [])


@dataclass(frozen=True)
class Rule:
    valid: tuple  # accepted one at a time, with every other setting at its default (the default is tried too)
    invalid: tuple  # refused, with a one-line UserError naming the setting (or one of also_named)
    perturb: str = "none"  # the training perturbation under which the validator checks the setting
    also_named: tuple = ()  # relational constraints: the refusal may name the other setting instead
    only_default: str = ""  # why no value but the default is valid (given the other defaults)


def _positive(*valid, finite=True) -> Rule:
    return Rule(valid, (0, 0.0, -1e-3, NAN, *((INF,) if finite else ()), -INF, *NOT_A_NUMBER))


def _non_negative(*valid) -> Rule:
    return Rule(valid, (-1e-3, -1, NAN, INF, -INF, *NOT_A_NUMBER))


def _integer(lo: int, *valid, hi: int | None = None) -> Rule:
    out = (lo - 1, *((hi + 1,) if hi is not None else ()))
    return Rule(valid, (*out, 1.5, float(lo + 1), NAN, "abc", "2", None, True, False, []))


def _flag() -> Rule:
    return Rule((True, False), NOT_A_FLAG)


def _choice(*valid, invalid=()) -> Rule:
    return Rule(valid, (*invalid, *NOT_A_CHOICE))


def _bf16_here() -> bool:
    from rma3c_ray.algorithms.core.runtime import bf16_unsupported

    return bf16_unsupported("cpu") is None


_BF16 = _bf16_here()

RULES: dict[str, Rule] = {
    # ---- TaskSettings (validate_task_settings, check_threat_model, check_budget, MPETask)
    "preset": _choice("authors", "none", invalid=("Authors", "paper")),
    "reward_mode": _choice("mpe2", "paper", invalid=("Paper", "mpe")),
    "episode_len": _integer(1, 1, 50),
    "d": Rule((0, 0.5, 2.0, 1e6), (-0.1, 1e6 * 2, NAN, INF, *NOT_A_NUMBER)),
    # the noise of "w/ N": checked only when training under noise (it is never used otherwise); rma3c trains
    # its own adversary and never under noise, so for it only the accept path is tested
    "noise_std": Rule((1.0, 0.25), (0, -0.5, NAN, INF, *NOT_A_NUMBER), perturb="noise"),
    # noise_low < noise_high (default 1.0): the pair is one constraint, its message may name either
    "noise_low": Rule((-0.5, -2.0, 0.0), (1.0, 2.0, NAN, -INF, *NOT_A_NUMBER, False), perturb="noise",
                      also_named=("noise_high",)),
    "noise_high": Rule((0.5, 2.0), (-1.0, -2.0, NAN, INF, *NOT_A_NUMBER, False), perturb="noise",
                       also_named=("noise_low",)),
    "noise_in_rollouts": _flag(),
    "perturb_scope": _choice("informative", invalid=("ALL", "none")),
    "d_units": _choice("std", invalid=("ABS", "rel")),
    # cn has 3 agents: 3 is out of range
    "attacked_agents": Rule(([0], [0, 2], [1], "all"),
                            ([], [-1], [0, 0], [3], [True], [0.5], "abc", "0", 0, None, True)),
    "num_env_runners": _integer(0, 1, 2),
    "num_envs_per_env_runner": _integer(1, 2, 8),
    "num_gpus_per_learner": Rule((0.5, 1), (-1, NAN, INF, *NOT_A_NUMBER)),
    "num_learners": _integer(0, 1, hi=1),
    "restart_failed_env_runners": _flag(),
    # ---- the MADDPG family (maddpg/config.py; m3ddpg and rma3c add their own below)
    "actor_lr": _positive(1e-3, 0.5),
    "critic_lr": _positive(1e-3, 0.5),
    "gamma": Rule((0.0, 0.5, 0.99), (1.0, 1, -0.01, NAN, INF, *NOT_A_NUMBER)),
    "tau": Rule((1.0, 0.5, 1e-3), (0, 0.0, -5, 1.01, NAN, INF, *NOT_A_NUMBER)),
    "hidden": Rule(([32], [128, 64], (16, 16, 16)),
                   ([], [0], [-3], [True], [1.5], [64, "a"], "abc", 64, None, True)),
    # batch <= warmup_steps (default 25600) <= buffer_size (default 1e6): 25601 is too large given the defaults
    "train_batch_size_per_learner": Rule((1, 512, 25600), (25601, *_integer(1).invalid),
                                         also_named=("warmup_steps",)),
    "buffer_size": Rule((25600, 2_000_000), (25599, 1023, *_integer(1).invalid)),  # >= warmup_steps >= batch (1024)
    "warmup_steps": Rule((1024, 5000, 1_000_000), (1023, 1_000_001, *_integer(1).invalid)),  # in [batch, buffer_size]
    "train_every": _integer(1, 1, 25),
    "grad_clip": _positive(1.0, 10),  # finite: grad_clip_per "tensor" divides inf by inf
    "grad_clip_per": _choice("tensor", "network", invalid=("Network", "agent")),
    "logits_reg": _non_negative(0, 0.1),
    "steps_per_iteration": _integer(1, 1, 25, 3200),
    "init": _choice("glorot", "torch", invalid=("xavier",)),
    # bf16 passes only on a machine with native bf16 units (checked now, for a learner in this process)
    "precision": Rule(("fp32", "bf16") if _BF16 else ("fp32",),
                      ("FP32", "fp16", *(() if _BF16 else ("bf16",)), *NOT_A_CHOICE),
                      only_default="" if _BF16 else "bf16 needs native bf16 units, which this machine lacks"),
    # ---- M3DDPG
    "adv_eps": _non_negative(0, 1e-2),
    "adv_eps_s": _non_negative(0, 1e-2),
    # ---- RMA3C (rma3c/config.py)
    "adversary_lr": _positive(1e-2, 0.5),
    "gda_steps": _integer(1, 1, 5),
    "simultaneous_gda": _flag(),
    "train_actors": _flag(),
    "clean_anchor": Rule((0.5, 1.0, 1), (-0.1, 1.1, NAN, INF, *NOT_A_NUMBER)),
    "smooth_weight": _non_negative(0.5, 2),
    # > 0 needs smooth_weight > 0, which is 0 by default: given the defaults only 0 is valid
    "smooth_pgd_steps": Rule((), (1, 3, *_integer(0).invalid), also_named=("smooth_weight",),
                             only_default="any value > 0 needs smooth_weight > 0 (default 0)"),
    "saturation_weight": _non_negative(0.5, 2),
    # in (0, 1], and x num_envs_per_env_runner (default 4) a whole number of env copies: 0.3 is not
    "adversary_env_fraction": Rule((0.25, 0.5, 0.75), (0.3, 0, -0.5, 1.5, NAN, INF, *NOT_A_NUMBER),
                                   also_named=("num_envs_per_env_runner",)),
    "d_ramp_episodes": _integer(0, 1, 10),
    # ---- MAPPO (mappo/config.py)
    "opti_eps": _positive(1e-8, 1e-3),
    "lambda_": Rule((0.0, 0.5, 1.0), (-0.1, 1.01, NAN, INF, *NOT_A_NUMBER)),
    # clip_param / vf_clip_param: > 0; inf (no clipping) is well-defined there, so only the rest is ruled out
    "clip_param": _positive(0.1, 0.3, finite=False),
    "vf_clip_param": _positive(0.1, 10.0, finite=False),
    "num_epochs": _integer(1, 1, 3),
    "num_mini_batch": _integer(1, 2, 4),
    "entropy_coeff": _non_negative(0, 0.1),
    "vf_loss_coeff": _positive(0.5, 2.0),
    "huber_delta": _positive(1.0, 100.0),  # finite: inf makes the Huber gradient 0 * inf = nan
    "use_valuenorm": _flag(),
    "value_norm_beta": Rule((0.9, 0.5), (0, 0.0, 1, 1.0, -0.5, NAN, INF, *NOT_A_NUMBER)),
    "layer_norm": _flag(),
}
# where an algorithm's constraint differs from the shared one
RULE_OVERRIDES: dict[tuple[str, str], Rule] = {
    # MAPPO's centralized value needs the shared team reward
    ("mappo", "reward_mode"): Rule(("paper",), ("mpe2", *RULES["reward_mode"].invalid),
                                   only_default="the centralized value needs the shared team reward"),
}


def _float_text(v) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return isinstance(v, (str, bytes))


ALL = frozenset(ALGORITHMS)
# Values a validator accepts, or refuses without naming the setting, although the setting's constraint rules
# them out: (algorithms, setting, which values, what happens). A value listed here makes its test xfail while the
# gap is open; once a validator closes it the test fails until the entry is removed. Empty: the gaps this table
# found (episode_len named as max_cycles; noise_* bools and inf; num_gpus_per_learner inf; d as text; M3DDPG's
# adv_eps*, RMA3C's adversary_lr inf, simultaneous_gda and train_actors unchecked) are closed in the validators.
KNOWN_GAPS: list[tuple[frozenset, str, object, str]] = []


def _known_gap(algo: str, setting: str, value) -> str | None:
    if value is None:  # settings() refuses None for every setting, by name
        return None
    for algos, name, matches, why in KNOWN_GAPS:
        if algo in algos and name == setting and matches(value):
            return why
    return None


def rule_from_check(check) -> Rule:
    """The Rule an algorithm setting's declared check implies (``core.settings``), for a setting that has no
    hand-written RULES entry: values at and inside its bounds are valid, values past them (and non-values) are
    not. The checks themselves are tested against hand-listed values (``test_the_checks_mean_what_they_say``)."""
    from rma3c_ray.algorithms.core.settings import Flag, Integer, Layers, OneOf, Real

    if isinstance(check, Real):
        lo = check.ge if check.ge is not None else check.gt
        hi = check.le if check.le is not None else check.lt
        inner = [x for x in ((lo + (hi - lo) / 2) if lo is not None and hi is not None else None,
                             (lo + 1) if lo is not None and hi is None else None,
                             (hi - 1) if hi is not None and lo is None else None) if x is not None] or [0.5]
        valid = (*inner, *(b for b in (check.ge, check.le) if b is not None))
        out = (*((check.ge - 1e-3,) if check.ge is not None else ((check.gt, check.gt - 1e-3) if check.gt is not None
                                                                  else ())),
               *((check.le + 1e-3,) if check.le is not None else ((check.lt, check.lt + 1e-3)
                                                                  if check.lt is not None else ())))
        return Rule(valid, (*out, NAN, -INF, *((INF,) if check.finite else ()), *NOT_A_NUMBER))
    if isinstance(check, Integer):
        return _integer(check.ge, check.ge, check.ge + 1)
    if isinstance(check, Flag):
        return _flag()
    if isinstance(check, OneOf):
        return _choice(*check.values, invalid=tuple(v.upper() for v in check.values))
    if isinstance(check, Layers):
        return Rule(([8], (16, 16)), ([], [0], [-3], [True], [1.5], "abc", 64, None, True))
    raise TypeError(f"no rule for a {type(check).__name__} check")


def _declared_check(algo: str, setting: str):
    import dataclasses

    cls = ALGORITHMS[algo].config_class().SETTINGS_CLASS
    return next((f.metadata["check"] for f in dataclasses.fields(cls) if f.name == setting), None)


def _rule(algo: str, setting: str) -> Rule:
    """The hand-written rule of ``setting`` (``RULE_OVERRIDES``, ``RULES``), else the one its declaration
    implies: a new algorithm setting is tested by its one declaration."""
    if (algo, setting) in RULE_OVERRIDES:
        return RULE_OVERRIDES[(algo, setting)]
    return RULES[setting] if setting in RULES else rule_from_check(_declared_check(algo, setting))


def _declared(algo: str) -> tuple:
    return ALGORITHMS[algo].config_class().user_settings()


def _names(msg: str, names) -> bool:
    """The message names one of ``names``: as a whole word (``d`` in "budget d must"), or spelled with spaces
    ("unknown reward mode")."""
    return any(re.search(rf"(?<!\w){re.escape(n)}(?!\w)", msg) or ("_" in n and n.replace("_", " ") in msg)
               for n in names)


def _same(got, want) -> bool:
    """The value read back is the one set (a list may come back as a tuple; 1 is not True)."""
    if isinstance(want, (list, tuple)):
        return isinstance(got, (list, tuple)) and list(got) == list(want)
    return type(got) is type(want) and got == want


def test_every_declared_setting_has_a_tested_constraint():
    """Every setting has a rule: the shared task and RLlib settings a hand-written RULES entry, an algorithm's
    own setting its entry or the rule its declared check implies (so adding one is one declaration)."""
    for algo in ALGORITHMS:
        cls = ALGORITHMS[algo].config_class()
        assert type(build_config(algo, "cn", 0, "none", {})) is cls
        missing = [s for s in cls.user_settings() if s not in RULES and _declared_check(algo, s) is None]
        assert not missing, f"{algo} declares settings with no entry in RULES and no declared check: {missing}"
    declared = {s for algo in ALGORITHMS for s in _declared(algo)}
    assert not set(RULES) - declared, f"RULES entries no algorithm declares: {sorted(set(RULES) - declared)}"
    assert {a for a, _ in RULE_OVERRIDES} <= ALL and all(s in RULES for _, s in RULE_OVERRIDES)
    assert all(name in declared for _, name, _, _ in KNOWN_GAPS)


@pytest.mark.parametrize("algo,setting", [(a, s) for a in ALGORITHMS for s in _declared(a)])
def test_each_setting_accepts_its_valid_values_and_refuses_the_rest(algo, setting):
    cls = ALGORITHMS[algo].config_class()
    rule = _rule(algo, setting)
    # the perturbation under which the validator checks the setting; None: never (rma3c never trains under noise)
    checked_under = None if rule.perturb != "none" and cls.has_adversary else rule.perturb
    default = getattr(cls(), setting)
    non_default = [v for v in rule.valid if not _same(default, v)]
    assert non_default or rule.only_default, f"{algo} {setting}: RULES lists no valid value but the default"
    problems, gaps = [], {}
    for v in (default, *rule.valid):  # the accept path
        try:
            cfg = build_config(algo, "cn", 0, checked_under or "none", {setting: v})
        except UserError as e:
            problems.append(f"valid {v!r} refused: {e}")
            continue
        if not _same(getattr(cfg, setting), v):
            problems.append(f"valid {v!r} accepted but read back as {getattr(cfg, setting)!r}")
    # the refuse path
    for v in rule.invalid if checked_under else ():
        try:
            build_config(algo, "cn", 0, checked_under, {setting: v})
            wrong = f"invalid {v!r} accepted"
        except UserError as e:
            ok = _one_line(e) and _names(str(e), (setting, *rule.also_named))
            wrong = None if ok else f"invalid {v!r} refused, but the message does not name {setting}: {e}"
        gap = _known_gap(algo, setting, v)
        if wrong and gap:
            gaps.setdefault(gap, []).append(repr(v))
        elif wrong:
            problems.append(wrong)
        elif gap:
            problems.append(f"{v!r} is now refused properly: remove its KNOWN_GAPS entry ({gap})")
    assert not problems, f"{algo} {setting}:\n  " + "\n  ".join(problems)
    if gaps:
        pytest.xfail(f"{algo} {setting}, known validator gaps: "
                     + "; ".join(f"{', '.join(vs)}: {why}" for why, vs in gaps.items()))


# ------------------------------------------------------------------------------------------ sweep files / CLI
SWEEP_KEYS = ["name", "algorithms", "tasks", "seeds", "train_modes", "episodes", "d", "settings", "algo_settings",
              "eval", "resources", "checkpoint_every", "snapshot_every", "groups", "experiment", "algos", "bogus"]
LEAF = st.one_of(st.integers(-3, 50), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
                 st.booleans(), st.none(),
                 st.sampled_from(["rma3c", "maddpg", "mappo", "cn", "ka", "chi*", "noise", "best-response"]))
NODE = st.recursive(
    LEAF,
    lambda inner: st.one_of(
        st.lists(inner, max_size=3),
        st.dictionaries(st.sampled_from(SWEEP_KEYS + KEYS + ["modes", "runs"]), inner, max_size=3),
    ),
    max_leaves=8,
)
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
    assert NAME_RE.fullmatch(spec.name) and spec.cpus_per_trial > 0
    assert spec.checkpoint_every >= 1 and spec.snapshot_every >= 1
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


def test_the_shared_settings_start_at_their_declared_defaults():
    """Every config's task, threat-model and resource settings come from ``task_settings.py``'s declarations
    (or the config's SHARED_DEFAULTS), and only those are the shared user settings."""
    from rma3c_ray.algorithms.common.task_settings import ResourceFields, TaskFields
    from rma3c_ray.algorithms.core.settings import declared

    fields = declared(TaskFields) + declared(ResourceFields)
    for algo in ALGORITHMS:
        cls = ALGORITHMS[algo].config_class()
        cfg = cls()
        assert cls.TASK_SETTINGS + cls.RLLIB_SETTINGS == tuple(f.name for f in fields)
        assert set(cls.SHARED_DEFAULTS) <= {f.name for f in fields}
        for f in fields:
            assert _same(getattr(cfg, f.name), cls.SHARED_DEFAULTS.get(f.name, f.default)), (algo, f.name)
    assert ALGORITHMS["mappo"].config_class()().num_envs_per_env_runner == 8


def test_the_checks_mean_what_they_say():
    """The declared checks (``core.settings``) against values listed by hand, and the one line they make."""
    import dataclasses

    from rma3c_ray.algorithms.common.task_settings import Agents
    from rma3c_ray.algorithms.core.settings import Flag, Integer, Layers, OneOf, Real, problem, setting

    cases = [
        (Real(gt=0), (1e-9, 3.0, 7), (0, -1e-9, INF, NAN, True, "1", None), "a finite number > 0"),
        (Real(ge=0, lt=1), (0, 0.0, 0.999), (1, 1.0, -1e-9, NAN), "a number in [0, 1)"),
        (Real(gt=0, le=1), (1, 1e-6), (0, 1.0001, INF), "a number in (0, 1]"),
        (Real(ge=0), (0, 5e9), (-1e-12, INF, -INF), "a finite number >= 0"),
        (Real(gt=0, finite=False), (0.2, INF), (0, -INF, NAN), "a number > 0"),
        (Real(gt=0, none_ok=True), (None, 0.5), (0, INF), "a finite number > 0"),
        (Integer(ge=1), (1, 20), (0, 1.0, 1.5, True, "2"), "an integer >= 1"),
        (Integer(ge=0), (0, 3), (-1, False), "an integer >= 0"),
        (Integer(ge=0, le=1), (0, 1), (2, -1, True), "an integer in [0, 1]"),
        (Agents(), ("all", [0], (0, 2)), ("All", [], [0, 0], [-1], [True], 0, None),
         "all or a non-empty list of distinct agent indices >= 0"),
        (Flag(), (True, False), (0, 1, "true", None), "true or false"),
        (OneOf(("a", "b")), ("a", "b"), ("A", 1, None), "one of a, b"),
        (Layers(), ([64], (64, 64)), ([], [0], [True], [1.5], 64), "a list of positive layer sizes"),
    ]
    for check, good, bad, text in cases:
        assert check.text == text
        assert all(check.ok(v) for v in good), (check, good)
        assert not any(check.ok(v) for v in bad), (check, [v for v in bad if check.ok(v)])

    @dataclasses.dataclass
    class S:
        k: float = setting(0.5, Real(ge=0, le=1), "a weight", "0: off")

    f = dataclasses.fields(S)[0]
    assert problem(f, 0.5) is None
    assert problem(f, 2) == "k must be a number in [0, 1] (0: off), got 2"
