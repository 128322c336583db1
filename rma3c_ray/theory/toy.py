"""The paper's two-agent two-state games (appendix) and the `rma3c-ray toy` report.

State index 0 is s1, 1 is s2; action index 0 is a1, 1 is a2.
"""
from __future__ import annotations

import numpy as np

from .existence import dominating_policy_exists, stage_wise_conflict
from .game import SAMG, policy_to_lists, truthful_adversary
from .solver import optimal_adversary, robust_agent_policy, state_values


def _game(next_state_s1, gamma: float, name: str) -> SAMG:
    """next_state_s1 = (successor if agree, successor if differ) in s1; s2 is fixed."""
    R = np.zeros((2, 2, 2))
    P = np.zeros((2, 2, 2, 2))
    nxt = {0: {True: next_state_s1[0], False: next_state_s1[1]}, 1: {True: 0, False: 1}}
    for s in range(2):
        for a in range(2):
            for b in range(2):
                agree = a == b
                R[s, a, b] = float(agree) if s == 0 else float(not agree)
                P[s, a, b, nxt[s][agree]] = 1.0
    adm = [np.ones((2, 2), bool), np.ones((2, 2), bool)]
    return SAMG(P, R, adm, gamma, [0.5, 0.5], name=name)


def two_state_game(gamma: float = 0.99) -> SAMG:
    """Appendix toy game (Fig. toyexample): reward 1 in s1 if actions agree, in s2 if they differ;
    s1: differ -> s1, agree -> s2; s2: differ -> s2, agree -> s1; P^i_s = {s1, s2}; p0 uniform."""
    return _game((1, 0), gamma, "two-state toy game (appendix)")


def nash_counterexample_game(gamma: float = 0.99) -> SAMG:
    """Game of the proof of Thm. 4.7: the toy game with s1 changed to differ -> s2, agree -> s1."""
    return _game((0, 1), gamma, "Thm 4.7 counterexample game")


def toy_policies() -> dict:
    """Named policies of the appendix, pi[i][rho, a]."""
    a1, a2, half = [1.0, 0.0], [0.0, 1.0], [0.5, 0.5]
    return {
        "no-adversary optimum": [np.array([a1, a1]), np.array([a1, a2])],
        "uniform stochastic": [np.array([half, half]), np.array([half, half])],
        "always differ": [np.array([a1, a1]), np.array([a2, a2])],
        "always agree": [np.array([a1, a1]), np.array([a1, a1])],
    }


def _robust_entry(game, p0, restarts, seed) -> dict:
    res = robust_agent_policy(game, p0, restarts=restarts, seed=seed)
    return {"p0": list(map(float, p0)), **res.to_dict()}


def toy_report(gamma: float = 0.99, restarts: int = 6, seed: int = 0) -> dict:
    """JSON-serialisable summary of the appendix toy game (Thm. 4.3, Def. 4.9) and Thm. 4.7 game."""
    game = two_state_game(gamma)
    pols = {}
    for name, pi in toy_policies().items():
        adv = optimal_adversary(game, pi)
        pols[name] = {"policy": policy_to_lists(pi),
                      "V_no_adversary": state_values(game, pi, truthful_adversary(game)).tolist(),
                      "Vbar": adv.value.tolist(),
                      "worst_adversary": adv.joint.tolist()}
    robust = {"p0=s2": _robust_entry(game, [0.0, 1.0], restarts, seed),
              "p0=uniform": _robust_entry(game, [0.5, 0.5], restarts, seed)}
    return {"game": {"name": game.name, "gamma": game.gamma, "states": ["s1", "s2"], "actions": ["a1", "a2"],
                     "reward_convention": "V = E[sum_{t>=0} gamma^t r(s_t, a_t)]"},
            "policies": pols, "robust_agent_policy": robust,
            "thm_4_3": dominating_policy_exists(game, toy_policies()),
            "thm_4_7": stage_wise_conflict(nash_counterexample_game(gamma))}


def _z(x: float) -> float:
    """Print round-off zeros (e.g. -1e-16) as 0."""
    return 0.0 if abs(x) < 5e-13 else x


def _fmt_policy(pi) -> str:
    parts = []
    for i, p in enumerate(pi):
        rows = ", ".join(f"s{r + 1}:({p[r][0]:.3g},{p[r][1]:.3g})" for r in range(len(p)))
        parts.append(f"pi{i + 1} {rows}")
    return "; ".join(parts)


def format_toy_report(report: dict) -> str:
    """Readable text version of :func:`toy_report`."""
    g = report["game"]
    lines = [f"{g['name']}, gamma = {g['gamma']}  ({g['reward_convention']})", "",
             f"{'policy':<22}{'V(s1)':>10}{'V(s2)':>10}{'Vbar(s1)':>11}{'Vbar(s2)':>11}",
             "-" * 64]
    for name, e in report["policies"].items():
        v, vb = [_z(x) for x in e["V_no_adversary"]], [_z(x) for x in e["Vbar"]]
        lines.append(f"{name:<22}{v[0]:>10.4f}{v[1]:>10.4f}{vb[0]:>11.4f}{vb[1]:>11.4f}")
    lines += ["(V: truthful observations; Vbar: under the optimal adversary, Prop 4.1)", "",
              "Robust agent policy (Def 4.9):"]
    for key, e in report["robust_agent_policy"].items():
        lines.append(f"  {key:<11} value {e['value']:.6f}  Vbar = ({_z(e['vbar'][0]):.4f}, {_z(e['vbar'][1]):.4f})"
                     f"  [{e['method']}]")
        bs = e["best_stochastic_value"]
        lines.append(f"              best deterministic {e['best_deterministic_value']:.6f}, best stochastic "
                     f"{'n/a' if bs is None else f'{bs:.6f}'}")
        lines.append(f"              {_fmt_policy(e['policy'])}")
    t3, t7 = report["thm_4_3"], report["thm_4_7"]
    lines += ["", f"Thm 4.3 (no state-robust totally optimal policy): proved = {t3['nonexistence_proved']}",
              f"  {t3['conclusion']}",
              f"Thm 4.7 (no robust total Nash equilibrium, second game): conflict = {t7['conflict']}",
              f"  {t7['conclusion']}"]
    return "\n".join(lines)
