"""Computational checks of the non-existence results (Thm. 4.3 and Thm. 4.7).

Both proofs in the paper rest on the upper bound Vbar_pi(s) <= r_max / (1 - gamma) and on
which policies reach it.  Whether pi reaches it from s depends only on the *support* of pi
(which actions each agent may take after each observation): Vbar_pi(s) equals the bound iff
every (state, joint action) that can occur from s with positive probability under *some*
admissible adversary pays r_max (the adversary that reports every admissible state with
positive probability realises all of them at once).  Enumerating the finitely many support
patterns therefore decides the question for *all* stochastic policies, exactly.
"""
from __future__ import annotations

import itertools
import math
from typing import Optional

import numpy as np

from .game import SAMG, deterministic_policies, uniform_policy, check_policy, policy_to_lists
from .solver import optimal_adversary

VAL_TOL = 1e-9  # relative tolerance for comparing values


def _close(x: float, y: float) -> bool:
    return abs(x - y) <= VAL_TOL * (1.0 + max(abs(x), abs(y)))


def upper_bound(game: SAMG) -> float:
    """r_max / (1 - gamma), an upper bound on every V_{pi,chi}(s)."""
    return float(game.R.max()) / (1.0 - game.gamma)


def n_support_patterns(game: SAMG) -> int:
    return math.prod((2 ** k - 1) ** game.n_states for k in game.n_actions)


def support_patterns(game: SAMG):
    """All support patterns: per agent a bool array supp[i][rho, a_i] with non-empty rows."""
    per_agent = []
    for k in game.n_actions:
        subsets = [np.array(b, bool) for b in itertools.product((False, True), repeat=k) if any(b)]
        per_agent.append([np.stack(rows) for rows in itertools.product(subsets, repeat=game.n_states)])
    for combo in itertools.product(*per_agent):
        yield list(combo)


def reaches_bound(game: SAMG, supp, s: int) -> bool:
    """True iff every policy with support ``supp`` has Vbar(s) = r_max / (1 - gamma)."""
    rmax = game.R.max()
    seen, todo = {s}, [s]
    while todo:
        x = todo.pop()
        # joint actions possible in true state x: each agent's adversary picks rho_i in P^i_x
        possible = np.ones((), bool)
        for i in range(game.n_agents):
            u = supp[i][game.adm[i][x]].any(axis=0)
            possible = np.multiply.outer(possible, u)
        if np.any(game.R[x][possible] < rmax - VAL_TOL * (1 + abs(rmax))):
            return False
        if game.gamma == 0.0:
            continue
        nxt = np.flatnonzero((game.P[x][possible] > 0).any(axis=0))
        for y in nxt:
            if int(y) not in seen:
                seen.add(int(y))
                todo.append(int(y))
    return True


def _support_policy(supp) -> list:
    """Uniform policy on a support pattern (deterministic if every row is a singleton)."""
    return [m / m.sum(axis=1, keepdims=True) for m in (x.astype(float) for x in supp)]


def _is_deterministic(supp) -> bool:
    return all(np.all(m.sum(axis=1) == 1) for m in supp)


def bound_attaining_supports(game: SAMG, s: int, max_patterns: int = 100_000) -> Optional[list]:
    """Support patterns whose policies reach the bound in state s (None if too many to enumerate)."""
    if n_support_patterns(game) > max_patterns:
        return None
    return [supp for supp in support_patterns(game) if reaches_bound(game, supp, s)]


def dominating_policy_exists(game: SAMG, candidates: Optional[dict] = None,
                             max_patterns: int = 100_000) -> dict:
    """Thm. 4.3 (no state-robust totally optimal agent policy) checked on ``game``.

    1. Among ``candidates`` (name -> policy; default: all deterministic policies and the
       uniform one) find those whose Vbar weakly dominates every other candidate in every
       state.
    2. Proof over *all* policies (the argument of the paper's proof): let b(s) be the best
       candidate value in s.  If b(s) equals the bound r_max/(1-gamma) for some s, a
       dominating policy must reach the bound in s; the support enumeration lists every such
       policy.  When they are all deterministic they are evaluated exactly, and if none of
       them reaches b in every state, no state-robust totally optimal policy exists.

    Returns a JSON-friendly dict; ``nonexistence_proved`` is True only when step 2 succeeds.
    """
    if candidates is None:
        candidates = {f"deterministic #{k}": pi for k, pi in enumerate(deterministic_policies(game))}
        candidates["uniform"] = uniform_policy(game)
    vbar = {name: optimal_adversary(game, check_policy(game, pi)).value for name, pi in candidates.items()}
    names = list(vbar)
    best = np.max(np.stack([vbar[k] for k in names]), axis=0)

    def dominates(v):
        return all(v[s] >= best[s] or _close(v[s], best[s]) for s in range(game.n_states))

    dom = [k for k in names if dominates(vbar[k])]
    B = upper_bound(game)
    out = {"upper_bound": B, "vbar": {k: vbar[k].tolist() for k in names},
           "best_candidate_value_per_state": best.tolist(), "dominating_candidates": dom,
           "exists_among_candidates": bool(dom), "nonexistence_proved": False, "bound_argument": None}
    bound_states = [s for s in range(game.n_states) if _close(best[s], B)]
    for s in bound_states:
        supps = bound_attaining_supports(game, s, max_patterns)
        if supps is None:
            out["bound_argument"] = {"state": s, "note": "too many support patterns to enumerate"}
            continue
        det = all(_is_deterministic(p) for p in supps)
        vals = [optimal_adversary(game, _support_policy(p)).value for p in supps]
        arg = {"state": s, "n_attaining_policies_supports": len(supps), "all_deterministic": det,
               "attaining_policies": [policy_to_lists(_support_policy(p)) for p in supps] if det else None,
               "attaining_vbar": [v.tolist() for v in vals] if det else None}
        out["bound_argument"] = arg
        if det and not any(dominates(v) for v in vals):
            out["nonexistence_proved"] = True
            arg["max_vbar_given_bound"] = np.max(np.stack(vals), axis=0).tolist() if vals else None
            break
    if out["nonexistence_proved"]:
        s = out["bound_argument"]["state"]
        out["conclusion"] = (
            f"Vbar(s{s + 1}) = {B:g} is reached only by {len(out['bound_argument']['attaining_vbar'])} "
            f"deterministic policies, none of which matches the best candidate values "
            f"{[round(x, 6) for x in best.tolist()]} in every state: no state-robust totally "
            f"optimal agent policy exists (Thm 4.3)"
        )
    elif dom:
        out["conclusion"] = f"candidates {dom} dominate the other candidates (not a proof over all policies)"
    else:
        out["conclusion"] = "no candidate dominates the others; the bound argument was inconclusive"
    return out


def _agree_range(game: SAMG, supp, s: int):
    """(min, max) over admissible joint rho at s of Pr(a^1 = a^2) under the uniform policy on supp."""
    pi = _support_policy(supp)
    vals = [float(pi[0][r1] @ pi[1][r2]) for r1 in game.admissible(0, s) for r2 in game.admissible(1, s)]
    return min(vals), max(vals)


def _per_state_optima(game: SAMG) -> dict:
    S, B = game.n_states, upper_bound(game)
    supps_all = list(support_patterns(game))
    reach = [[reaches_bound(game, p, s) for p in supps_all] for s in range(S)]
    per_state = []
    two = game.n_agents == 2 and game.n_actions[0] == game.n_actions[1]
    for s in range(S):
        idx = [k for k, ok in enumerate(reach[s]) if ok]
        entry = {"state": s, "bound": B, "bound_reachable": bool(idx), "n_attaining_supports": len(idx),
                 "all_deterministic": all(_is_deterministic(supps_all[k]) for k in idx)}
        if not idx:  # per-state optimum below the bound: best deterministic only (not exact)
            entry["best_deterministic_vbar"] = max(float(optimal_adversary(game, pi).value[s])
                                                   for pi in deterministic_policies(game))
        if two and idx:
            rngs = [_agree_range(game, supps_all[k], s) for k in idx]
            entry["pr_agree_in_state"] = [min(r[0] for r in rngs), max(r[1] for r in rngs)]
        per_state.append(entry)
    common = [k for k in range(len(supps_all)) if all(reach[s][k] for s in range(S))]
    return {"per_state": per_state, "n_supports_attaining_all_states": len(common),
            "all_bounds_reachable": all(e["bound_reachable"] for e in per_state),
            "example_common_policy": policy_to_lists(_support_policy(supps_all[common[0]])) if common else None}


def stage_wise_conflict(game: SAMG, max_patterns: int = 100_000) -> dict:
    """Thm. 4.7 (no robust total Nash equilibrium): per-state optima that conflict.

    For each true state s the per-state robust optimum is the bound r_max/(1-gamma) when some
    policy reaches it (the proof's "V(s) = 100"); the support enumeration gives *every* policy
    that does, and (for two agents with equal action sets) the probability Pr(a^1 = a^2) those
    policies induce in s under every admissible perturbation.  ``conflict`` is True when the
    bound is reachable from every state separately but no single policy reaches it in all
    states at once: then the stage-wise requirements cannot all hold, which is the argument of
    the proof of Thm. 4.7.  The same analysis without adversaries (adm = identity) is included
    to show the conflict is created by the state perturbations.
    """
    if n_support_patterns(game) > max_patterns:
        return {"conflict": None, "note": f"more than {max_patterns} support patterns; not enumerated"}
    adv = _per_state_optima(game)
    truthful = SAMG(game.P, game.R, [np.eye(game.n_states, dtype=bool)] * game.n_agents, game.gamma, game.p0)
    noadv = _per_state_optima(truthful)
    conflict = adv["all_bounds_reachable"] and adv["n_supports_attaining_all_states"] == 0
    out = {"with_adversary": adv, "without_adversary": noadv, "conflict": bool(conflict)}
    if conflict:
        req = "; ".join(f"s{e['state'] + 1}: Pr(a1=a2) in {e['pr_agree_in_state']}" for e in adv["per_state"]
                        if "pr_agree_in_state" in e)
        out["conclusion"] = (
            f"each state reaches Vbar = {adv['per_state'][0]['bound']:g} on its own ({req}) but no agent "
            f"policy reaches it in all states at once: the stage-wise optima conflict, so no robust "
            f"total Nash equilibrium exists (Thm 4.7)"
            + ("; without adversaries a single policy does" if noadv["n_supports_attaining_all_states"] else "")
        )
    else:
        out["conclusion"] = "no stage-wise conflict found by the bound argument"
    return out
