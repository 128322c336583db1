"""The ``rma3c-ray`` command line. Bad input prints one line ``rma3c-ray: error: ...`` and exits 2."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import threading
import traceback
import warnings

from rma3c_ray import __version__
from rma3c_ray.argtypes import _RESULTS, positive_int, seed_type
from rma3c_ray.errors import UserError, raise_interrupt, redact, redact_log_records, remember_secrets
from rma3c_ray.runs.ray_utils import leave_ray

# The commands' modules are imported inside build_parser and the _cmd_* functions, not here: importing this
# module stays cheap, and Ray, MLflow, Optuna and torch (seconds of start-up) load only for a command using them.
EXIT_USAGE = 2
JSON_RESULT_COMMANDS = ("train", "sweep", "tune")  # evaluate --json routes its own progress


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as argparse does, without the usage block
        raise UserError(message)


def _cmd_toy(args) -> int:
    from rma3c_ray.theory import toy

    report = toy.toy_report(gamma=args.gamma) if args.gamma is not None else toy.toy_report()
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(toy.format_toy_report(report))
    return 0


def _cmd_solve(args) -> int:
    from rma3c_ray.theory import SAMG, GameError, robust_agent_policy

    try:
        with open(args.game) as f:
            data = json.load(f)
    except OSError as e:
        raise UserError(f"cannot read game file {args.game}: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise UserError(f"game file {args.game} is not valid JSON: {e.msg} (line {e.lineno})") from None
    try:
        game = SAMG.from_dict(data)
        result = robust_agent_policy(game)
    except GameError as e:
        raise UserError(f"{args.game}: {e}") from None
    print(json.dumps(result.to_dict(), indent=2))
    return 0


def _cmd_envs(args) -> int:
    from rma3c_ray.envs import TASKS, get_task, make_env
    from rma3c_ray.envs.rollout import random_returns

    names = [get_task(n).name for n in args.task] or list(TASKS)
    rows = []
    for name in names:
        env = make_env(name, reward_mode=args.reward_mode, action_mode=args.action_mode)
        row = {
            "task": name,
            "title": env.unwrapped.spec.title,
            "cooperative": env.unwrapped.spec.cooperative,
            "reward_mode": args.reward_mode,
            "action_mode": args.action_mode,
            "episode_steps": env.max_cycles,
            "agents": {a: {"obs": list(env.observation_space(a).shape), "action": str(env.action_space(a))}
                       for a in env.possible_agents},
        }
        if args.rollout:
            r = random_returns(name, episodes=args.rollout, seed=args.seed, reward_mode=args.reward_mode,
                               action_mode=args.action_mode)
            row["random_return"] = {"mean": float(r.mean()), "std": float(r.std()), "episodes": int(r.size)}
        rows.append(row)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        kind = "cooperative" if row["cooperative"] else "competitive"
        print(f"{row['task']:4s} {row['title']}  [{kind}, reward {row['reward_mode']}, "
              f"actions {row['action_mode']}, {row['episode_steps']} steps]")
        for a, sp in row["agents"].items():
            print(f"      {a:12s} obs {tuple(sp['obs'])!s:7s} action {sp['action']}")
        if "random_return" in row:
            rr = row["random_return"]
            print(f"      random policy return (sum over agents and steps, {rr['episodes']} episodes): "
                  f"{rr['mean']:.2f} +- {rr['std']:.2f}")
    return 0


SETTINGS_DOC_HEAD = """# Settings

What `--set KEY=VALUE`, a `--config` file, a sweep's `settings:` and an Optuna space may set, per algorithm.
Each setting is declared once, as a field of the algorithm's settings dataclass
(`rma3c_ray/algorithms/*/settings.py`; the MADDPG family's update-rule settings are in
`core/update.py:UpdateConfig`), and these tables are made from those declarations
(`rma3c-ray settings --markdown > docs/settings.md`; a test checks that it is current).

Every algorithm also takes the shared task, threat-model and resource settings, declared in
`rma3c_ray/algorithms/common/task_settings.py` (the first table). `task`, `seed` and `train_perturb` have flags
of their own (`rma3c-ray train --help`).

"""


def _cmd_settings(args) -> int:
    from rma3c_ray.algorithms import ALGORITHMS
    from rma3c_ray.algorithms.common.task_settings import ResourceFields, TaskFields
    from rma3c_ray.algorithms.core.settings import declared, table

    algos = args.algo or list(ALGORITHMS)
    unknown = [a for a in algos if a not in ALGORITHMS]
    if unknown:
        raise UserError(f"unknown algorithm {unknown[0]!r}; choose from {', '.join(ALGORITHMS)}")
    classes = {a: ALGORITHMS[a].config_class() for a in algos}
    if args.markdown:
        shared = [(a, cls, c.SHARED_DEFAULTS) for cls in (TaskFields, ResourceFields) for a, c in classes.items()]
        rows = ((a, c.SETTINGS_CLASS) for a, c in classes.items())
        print(SETTINGS_DOC_HEAD + "## Shared\n\n" + table(shared) + "\n## Per algorithm\n\n" + table(rows), end="")
        return 0
    for a, c in classes.items():
        print(f"{a}:")
        for f in declared(c.SETTINGS_CLASS):
            ref = f" ({f.metadata['ref']})" if f.metadata["ref"] else ""
            print(f"  {f.name} = {f.default!r}: {f.metadata['check'].text}{ref}; {f.metadata['doc']}")
        print(f"  and the shared settings: {', '.join(c.TASK_SETTINGS + c.RLLIB_SETTINGS)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from rma3c_ray.envs import ACTION_MODES, REWARD_MODES, TASKS

    p = _Parser(prog="rma3c-ray", description="Robust multi-agent RL under adversarial state perturbations.")
    p.add_argument("--version", action="version", version=f"rma3c-ray {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    t = sub.add_parser("toy", help="exact solution of the paper's two-agent two-state toy game")
    t.add_argument("--json", action="store_true", help="print JSON instead of a table")
    t.add_argument("--gamma", type=float, default=None, help="discount factor (default 0.99, as in the paper)")
    t.set_defaults(func=_cmd_toy)

    s = sub.add_parser("solve", help="robust agent policy of a finite SAMG given as a JSON file")
    s.add_argument("game", help="JSON file with P, R, adm, gamma and optionally p0 (see rma3c_ray.theory.SAMG)")
    s.set_defaults(func=_cmd_solve)

    e = sub.add_parser("envs", help="list the paper's tasks with agents and spaces")
    e.add_argument("task", nargs="*", metavar="TASK", help=f"subset of {', '.join(TASKS)} (default: all)")
    e.add_argument("--reward-mode", choices=REWARD_MODES, default="paper")
    e.add_argument("--action-mode", choices=ACTION_MODES, default="soft")
    e.add_argument("--rollout", type=positive_int, nargs="?", const=100, default=0, metavar="EPISODES",
                   help="also print a uniformly random policy's episode return (default 100 episodes)")
    e.add_argument("--seed", type=seed_type, default=0)
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=_cmd_envs)

    st = sub.add_parser("settings", help="each algorithm's settings (--set names): default, values, meaning")
    st.add_argument("algo", nargs="*", metavar="ALGO", help="subset of the algorithms (default: all)")
    st.add_argument("--markdown", action="store_true", help="one markdown table (docs/settings.md)")
    st.set_defaults(func=_cmd_settings)

    from rma3c_ray.orchestration.demo import add_demo_parser
    from rma3c_ray.orchestration.evaluate_cli import add_evaluate_parser
    from rma3c_ray.orchestration.report import add_report_parser
    from rma3c_ray.orchestration.tune_command import add_tune_parser
    from rma3c_ray.orchestration.sweep.command import add_sweep_parser
    from rma3c_ray.orchestration.ui import add_ui_parser
    from rma3c_ray.runs.command import add_register_parser, add_train_parser

    add_train_parser(sub)
    add_evaluate_parser(sub)
    add_register_parser(sub)
    add_sweep_parser(sub)
    add_tune_parser(sub)
    add_report_parser(sub)
    add_demo_parser(sub)
    add_ui_parser(sub)
    return p


def _quiet_libraries() -> None:
    """Keep stderr for our own one-line errors: RLlib / Ray / MLflow warnings go to ERROR level."""
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")  # also for Ray workers (they inherit the env)
    # MLflow prints "View run ... at: <tracking URI>" to stdout at every run end: with an http store that URL
    # may hold a password (it is no logger message, so redact_log_records cannot catch it)
    os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # a bar per model logged or fetched
    redact_log_records()
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    for name in ("ray", "ray.rllib", "ray.tune", "mlflow", "alembic", "urllib3"):
        logging.getLogger(name).setLevel(logging.ERROR)


def _signals_as_interrupt() -> None:
    # SIGTERM stops a command like Ctrl-C; both wait until the main thread is out of database code
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, raise_interrupt)


def main(argv: list[str] | None = None) -> int:
    _quiet_libraries()
    try:
        remember_secrets(*(sys.argv[1:] if argv is None else argv))  # masked in every text, in any spelling
        args = build_parser().parse_args(argv)
        if any(redact(x) != x for x in (sys.argv[1:] if argv is None else argv)):
            print("rma3c-ray: warning: a URL with a password on the command line shows in ps (and in Ray's job "
                  "list): give it in $MLFLOW_TRACKING_URI / $OPTUNA_STORAGE instead", file=sys.stderr)
        if threading.current_thread() is threading.main_thread():
            _signals_as_interrupt()  # every command (ui installs its own)
        if getattr(args, "json", False) and args.command in JSON_RESULT_COMMANDS:
            # progress lines (theirs and the libraries') go to stderr; print_result writes the real stdout
            _RESULTS["out"] = sys.stdout
            try:
                with contextlib.redirect_stdout(sys.stderr):
                    return args.func(args)
            finally:
                _RESULTS["out"] = None
        return args.func(args)
    except UserError as e:
        # raised in a Ray task, it arrives as a RayTaskError that is also a UserError, and its text is the remote
        # traceback: report the original's one line
        cause = getattr(e, "cause", None)
        print(f"rma3c-ray: error: {cause if isinstance(cause, UserError) else e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("rma3c-ray: interrupted", file=sys.stderr)
        leave_ray()  # after an interrupt (ray_utils.leave_ray says why)
        return 130
    except OSError as e:  # a file system problem we did not anticipate: still one line, no traceback
        where = f" ({e.filename})" if getattr(e, "filename", None) else ""
        print(redact(f"rma3c-ray: error: {e.strerror or e}{where}"), file=sys.stderr)
        return 1
    except Exception:  # a bug or a library failure: the traceback is for the report, with any password masked
        print(redact(traceback.format_exc()), file=sys.stderr, end="")
        return 1


if __name__ == "__main__":
    sys.exit(main())
