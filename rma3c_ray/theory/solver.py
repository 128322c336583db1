"""Exact evaluation, optimal adversaries and robust agent policies for finite SAMGs.

Paper references ("What is the Solution for State-Adversarial Multi-Agent Reinforcement Learning?", TMLR
2024; docs/algorithms.md): V_{pi,chi} (eq. (1) and its Bellman equation (20) in the proof of Prop. 4.1), the
adversaries' MDP (Prop. 4.1), Vbar_pi(s) = min_chi V_{pi,chi}(s) (eq. (2)), the worst-case expected state value
(Def. 4.8) and the robust agent policy argmax_pi E_{s0~p0}[Vbar_pi(s0)] (Def. 4.9, equivalently the maximin problem of
Thm. 4.10).  Values use V = E[sum_{t>=0} gamma^t r(s_t, a_t)].
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from .game import (SAMG, check_adversary, check_policy, deterministic_policies,
                   n_deterministic_policies, uniform_policy, _as_array, _check_simplex_rows,
                   GameError, policy_to_lists)

PI_TOL = 1e-12  # policy-iteration improvement threshold, times (1-gamma)(1+|V|); see optimal_adversary


def _p0(game: SAMG, p0) -> np.ndarray:
    if p0 is None:
        return np.asarray(game.p0, float)
    p0 = _as_array(p0, "p0")
    if p0.shape != (game.n_states,):
        raise GameError(f"p0: expected shape {(game.n_states,)}, got {p0.shape}")
    _check_simplex_rows(p0, "p0")
    return p0


def _outer_rows(vectors: Sequence[np.ndarray]) -> np.ndarray:
    """Flattened outer product of per-agent distributions (C order over agents)."""
    out = np.ones(1)
    for v in vectors:
        out = np.multiply.outer(out, v).ravel()
    return out


def joint_action_distribution(game: SAMG, pi, chi) -> np.ndarray:
    """M(s, a) = sum_rho chi(rho|s) pi(a|rho), shape (S, |A|).

    Because chi(rho|s) = prod_i chi^i(rho^i|s) and pi(a|rho) = prod_i pi^i(a^i|rho^i), the
    sum factorises: M(s, a) = prod_i (chi^i pi^i)(s, a^i).
    """
    marg = [c @ p for c, p in zip(chi, pi)]  # (S, A_i) each
    return np.stack([_outer_rows([m[s] for m in marg]) for s in range(game.n_states)])


def _evaluate_M(game: SAMG, M: np.ndarray):
    """Solve V = r_M + gamma P_M V exactly; return (V, P_M)."""
    r_M = np.einsum("sa,sa->s", M, game.R_flat())
    P_M = np.einsum("sa,sat->st", M, game.P_flat())
    V = np.linalg.solve(np.eye(game.n_states) - game.gamma * P_M, r_M)
    return V, P_M


def state_values(game: SAMG, pi, chi) -> np.ndarray:
    """V_{pi,chi}(s) by an exact linear solve of the SAMG Bellman equation (proof of Prop. 4.1):

    V(s) = sum_rho chi(rho|s) sum_a pi(a|rho) (r(s,a) + gamma sum_s' p(s'|s,a) V(s')).
    """
    pi = check_policy(game, pi)
    chi = check_adversary(game, chi)
    return _evaluate_M(game, joint_action_distribution(game, pi, chi))[0]


# ------------------------------------------------------------- optimal adversary
@dataclass
class AdversaryResult:
    """Optimal deterministic joint adversary against a fixed pi (Prop. 4.1).

    chi   : per-agent one-hot arrays chi[i][s, rho] (a deterministic joint adversary is a
            product of per-agent deterministic adversaries);
    joint : int array (S, n), joint[s] = (rho^1, ..., rho^n) chosen in true state s;
    value : Vbar_pi(s) = min_chi V_{pi,chi}(s), per state;
    iterations : number of policy-iteration evaluations.
    """
    chi: list
    joint: np.ndarray
    value: np.ndarray
    iterations: int


def _adversary_mdp(game: SAMG, pi):
    """Cost c(s,k), transition T(s,k,s') and admissibility of every joint perturbation k.

    Joint perturbations rho in S^n are indexed in C order.  The adversaries' MDP of
    Prop. 4.1 has reward -c(s, rho) = -sum_a pi(a|rho) r(s,a) and transition
    T(s, rho, s') = sum_a pi(a|rho) p(s'|s,a); only rho in P_s = prod_i P^i_s is allowed.
    """
    S = game.n_states
    # pi(a | rho) for every joint rho: shape (S^n, |A|)
    Pj = np.ones((1, 1))
    for p in pi:
        Pj = np.einsum("ka,rb->krab", Pj, p).reshape(Pj.shape[0] * S, -1)
    valid = np.ones((S, 1), bool)
    for m in game.adm:
        valid = (valid[:, :, None] & m[:, None, :]).reshape(S, -1)
    c = game.R_flat() @ Pj.T                                # (S, S^n)
    T = np.einsum("ka,sat->skt", Pj, game.P_flat())         # (S, S^n, S)
    return c, T, valid


def optimal_adversary(game: SAMG, pi, max_iter: int = 10_000) -> AdversaryResult:
    """Solve the adversaries' MDP of Prop. 4.1 by Howard policy iteration.

    The joint adversary picks rho in P_s = P^1_s x ... x P^n_s to minimise the agents'
    value (equivalently maximise the MDP reward -sum_a pi(a|rho) r(s,a)).  Starting from the
    truthful adversary (always admissible), each step evaluates the current deterministic
    joint adversary exactly (linear solve) and switches its choice in state s to the greedy
    one only if that lowers Q(s, .) by more than ``1e-12 * (1 - gamma) * (1 + |V(s)|)``;
    otherwise (ties included) the current choice is kept.  It stops when no state switches
    (or, as a guard against round-off, when a choice vector repeats).  At the stop every
    state's greedy gap is below the threshold, so the returned value is within about
    ``1e-12 * (1 + max|V|)`` of min_chi V_{pi,chi} -- exact to floating point.  (The factor
    (1 - gamma) is needed because a per-step gap e costs up to e / (1 - gamma) in value.)
    An optimal deterministic stationary adversary exists (finite MDP) and is optimal in every
    state simultaneously; it factorises into per-agent deterministic adversaries.
    """
    pi = check_policy(game, pi)
    S, n, g = game.n_states, game.n_agents, game.gamma
    c, T, valid = _adversary_mdp(game, pi)
    strides = np.array([S ** (n - 1 - i) for i in range(n)])
    choice = np.arange(S) * strides.sum()  # truthful adversary: rho = (s, ..., s)
    rows = np.arange(S)
    seen = set()
    for it in range(1, max_iter + 1):
        seen.add(choice.tobytes())
        V = np.linalg.solve(np.eye(S) - g * T[rows, choice], c[rows, choice])
        Q = np.where(valid, c + g * T @ V, np.inf)
        best = np.argmin(Q, axis=1)
        improve = Q[rows, choice] - Q[rows, best] > PI_TOL * (1.0 - g) * (1.0 + np.abs(V))
        new = np.where(improve, best, choice)
        if not np.any(improve) or new.tobytes() in seen:
            break
        choice = new
    else:  # pragma: no cover - Howard PI terminates in finitely many steps
        raise RuntimeError("policy iteration did not converge")
    joint = np.stack([(choice // strides[i]) % S for i in range(n)], axis=1)
    chi = []
    for i in range(n):
        ch = np.zeros((S, S))
        ch[rows, joint[:, i]] = 1.0
        chi.append(ch)
    return AdversaryResult(chi=chi, joint=joint, value=V, iterations=it)


def worst_case_value(game: SAMG, pi, p0=None):
    """(Vbar_pi per state, E_{s0~p0}[Vbar_pi(s0)]) -- eq. (2) and Def. 4.8."""
    p0 = _p0(game, p0)
    V = optimal_adversary(game, pi).value
    return V, float(p0 @ V)


# ------------------------------------------------------------------- gradients
def policy_gradient(game: SAMG, pi, chi, p0=None):
    """Exact gradient of J(pi, chi) = p0^T V_{pi,chi} w.r.t. the entries pi[i][rho, a_i].

    Policy-gradient theorem for the induced chain: with M(s,a) = sum_rho chi(rho|s) pi(a|rho),
    d = p0^T (I - gamma P_M)^{-1} and Q(s,a) = r(s,a) + gamma sum_s' p(s'|s,a) V(s'),
    dJ = sum_s d(s) sum_a dM(s,a) Q(s,a).  Since M(s,a) = prod_j M_j(s,a_j) with
    M_j = chi^j pi^j, dJ/dpi^i[rho,b] = sum_s d(s) chi^i(rho|s) sum_{a: a_i=b}
    prod_{j!=i} M_j(s,a_j) Q(s,a).  Entries are treated as free coordinates (no simplex
    constraint).  Returns (list of gradient arrays, J).
    """
    pi = check_policy(game, pi)
    chi = check_adversary(game, chi)
    p0 = _p0(game, p0)
    S = game.n_states
    M = joint_action_distribution(game, pi, chi)
    V, P_M = _evaluate_M(game, M)
    d = np.linalg.solve((np.eye(S) - game.gamma * P_M).T, p0)
    Q = (game.R + game.gamma * game.P @ V)  # (S, A_1..A_n)
    marg = [c @ p for c, p in zip(chi, pi)]
    n = game.n_agents
    grads = []
    for i in range(n):
        # G_i(s, b) = sum_{a: a_i = b} prod_{j != i} M_j(s, a_j) Q(s, a)
        ops = [Q, list(range(n + 1))]
        for j in range(n):
            if j != i:
                ops += [marg[j], [0, j + 1]]
        G = np.einsum(*ops, [0, i + 1])
        grads.append(chi[i].T @ (d[:, None] * G))
    return grads, float(p0 @ V)


def _project_simplex_rows(X: np.ndarray) -> np.ndarray:
    """Euclidean projection of each row onto the probability simplex."""
    k = X.shape[1]
    U = -np.sort(-X, axis=1)
    css = np.cumsum(U, axis=1) - 1.0
    idx = np.arange(1, k + 1)
    cond = U - css / idx > 0
    r = k - 1 - np.argmax(cond[:, ::-1], axis=1)
    theta = css[np.arange(X.shape[0]), r] / (r + 1)
    return np.maximum(X - theta[:, None], 0.0)


# -------------------------------------------------------------- robust policy
@dataclass
class RobustPolicyResult:
    """Outcome of :func:`robust_agent_policy` (Def. 4.9).

    policy / value / vbar : the best policy found, E_{p0}[Vbar] and Vbar per state (both
        re-evaluated exactly with :func:`optimal_adversary`);
    method : "exhaustive deterministic" or "supergradient ascent, k restarts";
    best_deterministic_* : best over all deterministic policies (None if skipped);
    best_stochastic_* : best found by the local ascent (None if stochastic=False);
    n_deterministic : number of deterministic policies enumerated; notes : remarks.
    """
    policy: list
    value: float
    vbar: np.ndarray
    method: str
    best_deterministic_value: Optional[float]
    best_deterministic_policy: Optional[list]
    best_stochastic_value: Optional[float]
    best_stochastic_policy: Optional[list]
    n_deterministic: int
    notes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-friendly view (policies as nested lists)."""
        pol = lambda p: None if p is None else policy_to_lists(p)  # noqa: E731
        return {"value": float(self.value), "vbar": np.asarray(self.vbar).tolist(), "method": self.method,
                "policy": pol(self.policy), "best_deterministic_value": self.best_deterministic_value,
                "best_deterministic_policy": pol(self.best_deterministic_policy),
                "best_stochastic_value": self.best_stochastic_value,
                "best_stochastic_policy": pol(self.best_stochastic_policy),
                "n_deterministic": self.n_deterministic, "notes": list(self.notes)}


def _ascend(game, pi, p0, max_iter, step0, min_step):
    """Monotone projected Danskin-gradient ascent on F(pi) = p0^T Vbar_pi from pi."""
    adv = optimal_adversary(game, pi)
    F = float(p0 @ adv.value)
    t = step0
    for _ in range(max_iter):
        grads, _ = policy_gradient(game, pi, adv.chi, p0)
        gmax = max(float(np.abs(g).max()) for g in grads)
        if gmax == 0.0:
            break
        while t >= min_step:
            cand = [_project_simplex_rows(p + t * g / gmax) for p, g in zip(pi, grads)]
            adv_c = optimal_adversary(game, cand)
            Fc = float(p0 @ adv_c.value)
            if Fc > F + 1e-13 * (1.0 + abs(F)):
                pi, F, adv, t = cand, Fc, adv_c, min(1.0, 2.0 * t)
                break
            t *= 0.5
        else:
            break
    return pi, F


def robust_agent_policy(game: SAMG, p0=None, *, restarts: int = 6, seed: int = 0,
                        stochastic: bool = True,
                        max_deterministic: int = 100_000, max_iter: int = 100,
                        step0: float = 0.25, min_step: float = 1e-9) -> RobustPolicyResult:
    """Search for a robust agent policy pi* in argmax_pi E_{s0~p0}[Vbar_pi(s0)] (Def. 4.9).

    (a) Exhaustive enumeration of all deterministic joint policies when there are at most
        ``max_deterministic`` of them: exact over deterministic policies.
    (b) Projected supergradient ascent over stochastic policies from the uniform policy, the
        best deterministic policy and ``restarts`` seeded Dirichlet-random policies
        (skipped if ``stochastic`` is False).  By
        Danskin's theorem the gradient of p0^T V_{pi,chi*} at an optimal adversary chi* is a
        (super)gradient of F(pi) = min_chi p0^T V_{pi,chi} wherever chi* is unique; steps are
        accepted only if they increase F (re-evaluated exactly), otherwise halved.

    Honesty: F is neither concave nor smooth, so (b) is a local method and gives a lower
    bound on max_pi F; (a) is exact only over deterministic policies, and the robust
    policy may be stochastic.  The reported optimum is the better of the two (deterministic
    preferred on ties within 1e-9).
    """
    p0 = _p0(game, p0)
    notes = []
    n_det = n_deterministic_policies(game)
    best_det_v, best_det_pi = None, None
    if n_det <= max_deterministic:
        for pi in deterministic_policies(game):
            v = float(p0 @ optimal_adversary(game, pi).value)
            if best_det_v is None or v > best_det_v + PI_TOL * (1 + abs(v)):
                best_det_v, best_det_pi = v, pi
        enumerated = n_det
    else:
        enumerated = 0
        notes.append(f"deterministic enumeration skipped: {n_det} policies > cap {max_deterministic}")

    best_sto_v, best_sto_pi = None, None
    starts = [uniform_policy(game)]
    if best_det_pi is not None:
        starts.append(best_det_pi)
    rng = np.random.default_rng(seed)
    starts += [[rng.dirichlet(np.ones(k), size=game.n_states) for k in game.n_actions]
               for _ in range(restarts)]
    if stochastic:
        for start in starts:
            pi, v = _ascend(game, start, p0, max_iter, step0, min_step)
            if best_sto_v is None or v > best_sto_v:
                best_sto_v, best_sto_pi = v, pi
    k = len(starts) if stochastic else 0
    if best_det_pi is None and best_sto_pi is None:
        raise GameError("robust_agent_policy: nothing searched (too many deterministic policies and stochastic=False)")

    if best_det_v is not None and (best_sto_v is None or best_sto_v <= best_det_v + 1e-9 * (1 + abs(best_det_v))):
        policy, method = best_det_pi, "exhaustive deterministic"
    else:
        policy, method = best_sto_pi, f"supergradient ascent, {k} restarts"
    vbar = optimal_adversary(game, policy).value
    return RobustPolicyResult(policy=policy, value=float(p0 @ vbar), vbar=vbar, method=method,
                              best_deterministic_value=best_det_v, best_deterministic_policy=best_det_pi,
                              best_stochastic_value=best_sto_v, best_stochastic_policy=best_sto_pi,
                              n_deterministic=enumerated, notes=notes)
