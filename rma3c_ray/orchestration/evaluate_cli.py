"""``rma3c-ray evaluate``: test a trained policy under a perturbation with the paper's protocol."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from rma3c_ray.argtypes import seed_type
from rma3c_ray.envs import check_budget, parse_perturb
from rma3c_ray.envs.threat import parse_agent_list
from rma3c_ray.errors import UserError
from rma3c_ray.runs.ray_utils import init_ray
from rma3c_ray.runs.rundir import RunDir
from rma3c_ray.runs.tracking import default_tracking_uri, reveal

OWN = {"own": "adversary", "noise+own": "noise+adversary"}  # an RMA3C policy's own co-trained adversary
ATTACKS = ("random-vertex", "mad", "critic")  # per-state attacks (``perturbation.attacks``; no torch import here)

# This module is imported for the parser of ``rma3c-ray --help``: the imports that load torch, Ray or MLflow
# (chi_star, resolve, evaluation, mlflow) are deferred into the command that needs them.


def add_evaluate_parser(sub) -> None:
    p = sub.add_parser("evaluate", help="test a trained policy (2000 episodes x 10 runs by default)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="checkpoint directory (holds policy.pt)")
    src.add_argument("--run-dir", help="run directory of rma3c-ray train (its latest checkpoint is used)")
    src.add_argument("--run-id", help="MLflow run id of a finished training (its final checkpoint is used)")
    src.add_argument("--model", help="an MLflow model of a trained policy: models:/NAME@ALIAS, models:/NAME/VERSION "
                                     "or models:/MODEL_ID (see rma3c-ray register); results go to the run that "
                                     "logged it")
    p.add_argument("--perturb", default="none",
                   help="none | noise | adversary:<RMA3C checkpoint, run directory, MLflow run id or random[:seed]> "
                        "| noise+adversary:<same> (noise, then the adversary: the authors' 'RMA3C w/ N') | own | "
                        "noise+own (an RMA3C policy's own adversary: 'RMA3C w/ chi*', 'w/ N') | best-response "
                        "(a fresh RMA3C adversary trained against the frozen policy; --br-restarts) | random-vertex | "
                        "mad | critic (per-state attacks: random corners of the ball; PGD on the KL of each agent's "
                        "actor; PGD lowering the policy's own critics)")
    p.add_argument("--episodes", type=int, default=2000)
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--seed", type=seed_type, default=0)
    p.add_argument("--d", type=float, default=None, help="budget (default: the policy's training d)")
    p.add_argument("--br-episodes", type=int, default=2000, help="best-response adversary training episodes")
    p.add_argument("--br-restarts", type=int, default=1,
                   help="best response: train this many independently seeded adversaries; the result is the worst")
    p.add_argument("--attack-steps", type=int, default=10, help="mad / critic: PGD steps per state")
    p.add_argument("--attack-step-size", type=float, default=0.25, help="mad / critic: PGD step, a fraction of d")
    p.add_argument("--attacked-agents", default=None, help="agent indices the perturbation attacks, e.g. 0 or 0,2 "
                                                          "(default: the policy's training setting, all agents)")
    p.add_argument("--perturb-scope", choices=("all", "informative"), default=None,
                   help="threat model: every real coordinate, or only informative ones (default: the policy's)")
    p.add_argument("--d-units", choices=("abs", "std"), default=None,
                   help="threat model: d absolute, or times each coordinate's std (default: the policy's)")
    p.add_argument("--tracking-uri", default=None,
                   help="MLflow store of --run-id / to log to (default: the run's own, else sqlite:///mlflow.db)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(a) -> int:
    if a.episodes < 1 or a.runs < 1:
        raise UserError(f"--episodes and --runs must be positive, got {a.episodes} and {a.runs}")
    if a.br_episodes < 1:
        raise UserError(f"--br-episodes must be positive (an untrained adversary is no best response), "
                        f"got {a.br_episodes}")
    if a.br_restarts < 1:
        raise UserError(f"--br-restarts must be positive, got {a.br_restarts}")
    if a.d is not None:
        check_budget(a.d)
    threat = {k: v for k, v in (("perturb_scope", a.perturb_scope), ("d_units", a.d_units)) if v is not None}
    if a.attacked_agents is not None:
        threat["attacked_agents"] = parse_agent_list(a.attacked_agents)
    attack = None
    if a.perturb in ATTACKS[1:]:
        if a.attack_steps < 1 or not 0 < a.attack_step_size <= 2:
            raise UserError(f"--attack-steps must be positive and --attack-step-size in (0, 2], got "
                            f"{a.attack_steps} and {a.attack_step_size}")
        attack = {"steps": a.attack_steps, "step_size": a.attack_step_size}
    if a.perturb not in ("best-response", *OWN, *ATTACKS):
        parse_perturb(a.perturb)  # before any file is read: a malformed spec is the first thing reported
    meta = None
    if a.model:
        ckpt, meta = _model_source(a)
    elif a.run_id:
        from rma3c_ray.runs.resolve import run_checkpoint  # deferred: start-up time (torch)
        from rma3c_ray.runs.tracking import absolute_uri, redact

        ckpt = Path(run_checkpoint(a.run_id, a.tracking_uri))  # its logged model where the path is not here
        rd_meta = ckpt.parent.parent / "run.json"
        meta = (json.loads(rd_meta.read_text()) if rd_meta.is_file() else
                {"mlflow_run_id": a.run_id, "tracking_uri": redact(absolute_uri(a.tracking_uri or
                                                                                default_tracking_uri()))})
    elif a.run_dir:
        rd = RunDir(Path(a.run_dir).resolve())
        if not rd.meta_file.is_file():
            raise UserError(f"{a.run_dir} is not a run directory of rma3c-ray train (no run.json)")
        ckpt = rd.latest()
        if ckpt is None:
            raise UserError(f"run directory {a.run_dir} has no complete checkpoint yet")
        meta = rd.read_meta()
    else:
        ckpt = Path(a.checkpoint).resolve()
        rd_meta = ckpt.parent.parent / "run.json"
        if rd_meta.is_file():
            meta = json.loads(rd_meta.read_text())
    from rma3c_ray.perturbation.chi_star import ADVERSARY_PREFIX, load_policy  # deferred: start-up time (torch)
    from rma3c_ray.runs.resolve import resolve_perturb, source_as_given  # deferred: start-up time (torch)

    policy = load_policy(str(ckpt))  # verifies the manifest; one-line error if bad
    own = a.perturb if a.perturb in OWN else None  # reported as "own" / "noise+own" (its source is the checkpoint)
    if a.perturb in OWN:
        if not any(k.startswith(ADVERSARY_PREFIX) for k in policy["state_dict"]):
            raise UserError(f"--perturb {a.perturb}: the policy at {ckpt} ({policy['meta'].get('algo')}) has no "
                            f"adversary of its own (only RMA3C policies do)")
        a.perturb = f"{OWN[a.perturb]}:{ckpt}"
    if a.perturb == "best-response":
        _check_best_response_budget(a.br_episodes, policy["meta"].get("settings", {}))
    elif a.perturb in ATTACKS:
        _check_attack(a.perturb, policy)
    else:
        given = a.perturb
        a.perturb = resolve_perturb(a.perturb, a.tracking_uri, obs_dims=policy.get("meta", {}).get("obs_dims"))
        a.perturb_origin = source_as_given(given, a.perturb)  # lineage: models:/... or a run id, not a cache path
    init_ray()
    from rma3c_ray.orchestration.evaluation import evaluate_protocol, train_best_response  # deferred: torch, Ray

    def say(msg):  # progress; with --json on stderr, so that stdout is the JSON alone
        print(msg, file=sys.stderr if a.json else sys.stdout, flush=True)

    asked = own or a.perturb  # other sources: as resolved (which checkpoint was used)
    if a.perturb == "best-response":
        res = _best_response(a, ckpt, threat, say, train_best_response, evaluate_protocol)
    else:
        say(f"evaluating {ckpt} under {asked}: {a.runs} runs x {a.episodes} episodes ...")
        res = evaluate_protocol(str(ckpt), a.perturb, episodes=a.episodes, runs=a.runs, seed=a.seed, d=a.d,
                                threat=threat or None, attack=attack,
                                progress=lambda k, n, m: say(f"  run {k}/{n} done: mean {m:.2f}"))
    res["perturb"] = asked
    res["checkpoint"] = str(ckpt)
    res["threat"] = _threat_of(policy["meta"].get("settings", {}), threat)
    if attack:
        res["attack"] = attack
    if a.json:  # the result first: if MLflow refuses it below, it is still on the screen
        print(json.dumps(res, indent=2), flush=True)
    else:
        print(f"{asked}: mean {res['mean']:.2f} +- {res['std_episodes']:.2f} over episodes, "
              f"+- {res['std_runs']:.2f} over {a.runs} runs", flush=True)
    if meta is not None:
        _log_to_mlflow(meta, a, res)
    return 0


def _threat_of(settings: dict, threat: dict) -> dict:
    """The threat model a test ran under: the flags over the policy's training settings (the paper's defaults)."""
    base = {"perturb_scope": "all", "d_units": "abs", "attacked_agents": "all"}
    base.update({k: settings[k] for k in base if k in settings})
    base.update(threat)
    return base


def _check_attack(name: str, policy: dict) -> None:
    """A per-state attack the policy file supports, else one line (before Ray starts)."""
    from rma3c_ray.algorithms import get_algorithm  # deferred: start-up time (torch, Ray)

    algo = policy["meta"].get("algo")
    spec = get_algorithm(algo)
    if name not in spec.attacks:
        raise UserError(f"--perturb {name} is not available for {algo.upper()} policies (its attacks: "
                        f"{', '.join(spec.attacks) or 'none'})")
    if name == "critic" and not any(k.startswith("nets.critics.") for k in policy["state_dict"]):
        raise UserError("--perturb critic: this policy file holds no critics (exported before the attack suite); "
                        "retrain it or use mad")


def _best_response(a, ckpt: Path, threat: dict, say, train_best_response, evaluate_protocol) -> dict:
    """``--br-restarts`` independently seeded best-response adversaries (seeds seed, seed + 1, ...), each trained
    ``--br-episodes``; with more than one, the strongest is chosen on selection episodes no test run plays
    (``strongest_adversary``: choosing on the test episodes would bias the worst case low), and only it is tested
    with the protocol. Every restart's selection mean, training curve and final saturation and spread are kept."""
    from rma3c_ray.orchestration.evaluation import strongest_adversary  # deferred with the rest of evaluation

    restarts = []
    for r in range(a.br_restarts):
        br_dir = (ckpt.parent / f"best_response_{ckpt.name}" if ckpt.is_dir()  # a model's policy.pt: beside it
                  else ckpt.parent.parent / "best_response")
        if r:
            br_dir = br_dir.with_name(f"{br_dir.name}_r{r}")
        curve, last = [], {}

        def on_iter(f, r=r, curve=curve, last=last):
            if "episode_return_mean" in f:
                curve.append([int(f["episodes_lifetime"]), float(f["episode_return_mean"])])
            last.update({k: float(f[k]) for k in ("adversary_saturation", "adversary_spread") if k in f})
            say(f"  best response {r + 1}/{a.br_restarts}: episodes {f['episodes_lifetime']}, "
                f"return {f.get('episode_return_mean', float('nan')):.1f}")

        say(f"training best-response adversary {r + 1}/{a.br_restarts} against the frozen policy "
            f"({a.br_episodes} episodes)...")
        train_best_response(str(ckpt), str(br_dir), episodes=a.br_episodes, seed=a.seed + r, d=a.d,
                            threat=threat or None, progress=on_iter)
        restarts.append({"seed": a.seed + r, "adversary": str(br_dir), "curve": curve, **last})
    chosen = 0
    if len(restarts) > 1:
        say(f"choosing the strongest of {len(restarts)} adversaries on {a.episodes} selection episodes ...")
        chosen, means = strongest_adversary(str(ckpt), [x["adversary"] for x in restarts], episodes=a.episodes,
                                            seed=a.seed, d=a.d, threat=threat or None)
        for x, m in zip(restarts, means):
            x["select_mean"] = m
    say(f"evaluating {ckpt} under best response {chosen + 1}: {a.runs} runs x {a.episodes} episodes ...")
    out = evaluate_protocol(str(ckpt), f"adversary:{restarts[chosen]['adversary']}", episodes=a.episodes,
                            runs=a.runs, seed=a.seed, d=a.d, threat=threat or None,
                            progress=lambda k, n, m: say(f"  run {k}/{n} done: mean {m:.2f}"))
    out.update(br_episodes=a.br_episodes, br_restarts=a.br_restarts, worst_restart=chosen, restarts=restarts)
    if len(restarts) > 1:
        out["restart_spread"] = float(max(x["select_mean"] for x in restarts) - min(x["select_mean"] for x in restarts))
    return out


def _model_source(a) -> tuple[Path, dict | None]:
    """(policy file, what ``_log_to_mlflow`` needs of the run that logged the model) of ``--model``."""
    from rma3c_ray.runs.models import fetch_policy, is_model_uri, source_run_of  # deferred: MLflow, torch
    from rma3c_ray.runs.tracking import absolute_uri, redact

    if not is_model_uri(a.model):
        raise UserError(f"--model takes models:/NAME@ALIAS, models:/NAME/VERSION or models:/MODEL_ID, got {a.model!r}")
    uri = absolute_uri(a.tracking_uri or default_tracking_uri())
    f = Path(fetch_policy(a.model, uri))
    run_id = source_run_of(str(f))
    return f, ({"mlflow_run_id": run_id, "tracking_uri": redact(uri)} if run_id else None)


def _check_best_response_budget(br_episodes: int, policy_settings: dict) -> None:
    from rma3c_ray.orchestration.evaluation import best_response_untrained  # deferred: start-up time (Ray, torch)

    reason = best_response_untrained(br_episodes, policy_settings)
    if reason:
        raise UserError(f"--br-episodes {br_episodes}: {reason}")


def _log_to_mlflow(meta: dict, a, res: dict) -> None:
    from mlflow.entities import Metric  # deferred: start-up time (see the top)
    from mlflow.tracking import MlflowClient

    from rma3c_ray.orchestration.evaluation import result_metrics  # deferred: start-up time (torch, Ray)

    uri = a.tracking_uri or (reveal(meta["tracking_uri"]) if meta.get("tracking_uri") else default_tracking_uri())
    mode, _, source = a.perturb.partition(":")
    tag = mode.replace("+", "_").replace("-", "_")  # MLflow metric names take no '+'; tags as the sweep's
    if source and source == res.get("checkpoint"):  # the policy's own adversary: test/own, test/noise_own
        tag, source = {"adversary": "own", "noise+adversary": "noise_own"}[mode], ""
    source = getattr(a, "perturb_origin", None) or source
    # what makes two results comparable: the sweep's "10x2000", plus the budget, the threat model, the attack and
    # the adversary when not default
    th = res.get("threat", {})
    threat = " ".join(f"{k}={v}" for k, v in (("scope", th.get("perturb_scope")), ("units", th.get("d_units")))
                      if v not in (None, "all", "abs"))
    if th.get("attacked_agents", "all") != "all":
        threat += f" agents={','.join(map(str, th['attacked_agents']))}"
    atk = res.get("attack")
    proto = (f"{res['runs']}x{res['episodes']}" + (f" d={a.d:g}" if a.d is not None else "")
             + (f" {threat.strip()}" if threat.strip() else "")
             + (f" steps={atk['steps']} step_size={atk['step_size']:g}" if atk else "")
             + (f" source={source}" if source else "")
             + (f" br_episodes={a.br_episodes} br_restarts={a.br_restarts}" if tag == "best_response" else ""))
    try:
        client = MlflowClient(uri)
        run_id = meta["mlflow_run_id"]
        run = client.get_run(run_id)
        held = run.data.tags.get(f"test/{tag}/protocol")
        if held not in (None, proto) and f"test/{tag}/mean" in run.data.metrics:
            print(f"rma3c-ray: note: not logged to MLflow run {run_id}: it holds a test/{tag} result of another "
                  f"protocol ({held}; this one: {proto}), which it keeps", file=sys.stderr)
            return
        client.log_batch(run_id, metrics=result_metrics(tag, res))
        client.set_tag(run_id, f"test/{tag}/protocol", proto)
        select = [Metric(f"test/{tag}/restart_select_mean_r{k}", r["select_mean"], int(time.time() * 1000), 0)
                  for k, r in enumerate(res.get("restarts", [])) if "select_mean" in r]
        if select:  # each best-response restart's selection mean beside the tested strongest one
            client.log_batch(run_id, metrics=select)
    except Exception as e:  # noqa: BLE001
        raise UserError(f"evaluation done but not logged to MLflow ({uri}): {str(e).splitlines()[0][:200]}") from None
