"""Tests for rma3c_ray.theory: exact SAMG solver, appendix toy game, Thm 4.3 / 4.7 checks."""
import itertools
import json

import numpy as np
import pytest

from rma3c_ray.theory import (GameError, SAMG, check_adversary, check_policy, dominating_policy_exists,
                              format_toy_report, nash_counterexample_game, optimal_adversary, policy_gradient,
                              robust_agent_policy, stage_wise_conflict, state_values, toy_policies, toy_report,
                              truthful_adversary, two_state_game, uniform_policy, worst_case_value)

pytestmark = pytest.mark.unit

G = 0.99
EXACT = dict(rel=1e-12, abs=1e-10)


def random_game(rng, n_states=None, n_agents=2, n_act=2, gamma=None):
    S = n_states or int(rng.integers(2, 4))
    shape = (S,) + (n_act,) * n_agents
    P = rng.random(shape + (S,)) ** 3
    P /= P.sum(axis=-1, keepdims=True)
    R = rng.normal(size=shape)
    adm = []
    for _ in range(n_agents):
        m = rng.random((S, S)) < 0.5
        np.fill_diagonal(m, True)
        adm.append(m)
    return SAMG(P, R, adm, gamma if gamma is not None else float(rng.uniform(0.5, 0.95)), rng.dirichlet(np.ones(S)))


def random_policy(rng, game):
    return [rng.dirichlet(np.ones(k), size=game.n_states) for k in game.n_actions]


def random_adversary(rng, game):
    out = []
    for m in game.adm:
        c = rng.random(m.shape) * m
        out.append(c / c.sum(axis=1, keepdims=True))
    return out


def all_det_adversaries(game):
    per_agent = [list(itertools.product(*[game.admissible(i, s) for s in range(game.n_states)]))
                 for i in range(game.n_agents)]
    for combo in itertools.product(*per_agent):
        yield [np.eye(game.n_states)[list(c)] for c in combo]


# ------------------------------------------------------------------ appendix values
def test_toy_game_values_exact():
    g = two_state_game(G)
    pols = toy_policies()
    truthful = truthful_adversary(g)
    no_adv = pols["no-adversary optimum"]
    assert state_values(g, no_adv, truthful) == pytest.approx([100, 100], **EXACT)
    assert optimal_adversary(g, no_adv).value == pytest.approx([0, 0], abs=1e-10)
    for name in ("uniform stochastic",):
        assert state_values(g, pols[name], truthful) == pytest.approx([50, 50], **EXACT)
        assert worst_case_value(g, pols[name])[0] == pytest.approx([50, 50], **EXACT)
    assert optimal_adversary(g, pols["always differ"]).value == pytest.approx([0, 100], **EXACT)
    agree = [1 / (1 - G ** 2), G / (1 - G ** 2)]
    assert optimal_adversary(g, pols["always agree"]).value == pytest.approx(agree, **EXACT)
    assert state_values(g, pols["always agree"], truthful) == pytest.approx(agree, **EXACT)
    # the paper's adversary (swap both agents' observations) is optimal against it too
    swap = [np.array([[0.0, 1.0], [1.0, 0.0]])] * 2
    assert state_values(g, no_adv, swap) == pytest.approx([0, 0], abs=1e-10)
    assert worst_case_value(g, pols["always differ"], [0.0, 1.0])[1] == pytest.approx(100, rel=1e-12)


def test_robust_agent_policy_point_mass_s2():
    g = two_state_game(G)
    res = robust_agent_policy(g, [0.0, 1.0], restarts=2)
    assert res.value == pytest.approx(100, rel=1e-12)
    assert res.vbar[1] == pytest.approx(100, rel=1e-12)
    assert res.method == "exhaustive deterministic" and res.n_deterministic == 16
    assert res.best_deterministic_value == pytest.approx(100, rel=1e-12)
    assert res.best_stochastic_value <= 100 + 1e-9
    # always-differ behaviour: whatever either agent observes, the agents differ w.p. 1
    p1, p2 = res.policy
    for r1, r2 in itertools.product(range(2), repeat=2):
        assert p1[r1] @ p2[r2] == pytest.approx(0, abs=1e-12)


def test_robust_agent_policy_uniform_p0():
    g = two_state_game(G)
    res = robust_agent_policy(g, restarts=3, seed=1)
    # uniform and always-differ both give 50, so the robust value is at least 50
    assert res.value >= 50 - 1e-9
    assert res.best_deterministic_value >= 50 - 1e-9 and res.best_stochastic_value >= 50 - 1e-9
    assert res.value == pytest.approx(float(np.mean(optimal_adversary(g, res.policy).value)), rel=1e-12)
    assert res.method in ("exhaustive deterministic",) or res.method.startswith("supergradient ascent")
    # Upper bound 50 for every policy: an adversary reporting the same (rho1, rho2) in both
    # states makes Pr(agree) equal in s1 and s2, and then V(s1) + V(s2) = 1 / (1 - gamma).
    # So the robust value for uniform p0 is exactly 50 (attained by many policies).
    rng = np.random.default_rng(4)
    for _ in range(5):
        pi = random_policy(rng, g)
        const = [np.array([[0.0, 1.0], [0.0, 1.0]]), np.array([[1.0, 0.0], [1.0, 0.0]])]
        assert np.mean(state_values(g, pi, const)) == pytest.approx(50, rel=1e-12)
    assert res.value == pytest.approx(50, rel=1e-12)


# -------------------------------------------------------------------- solver checks
def test_optimal_adversary_matches_brute_force():
    rng = np.random.default_rng(0)
    for _ in range(20):
        g = random_game(rng)
        pi = random_policy(rng, g)
        brute = np.min([state_values(g, pi, chi) for chi in all_det_adversaries(g)], axis=0)
        adv = optimal_adversary(g, pi)
        assert np.max(np.abs(adv.value - brute)) < 1e-10
        assert np.max(np.abs(state_values(g, pi, adv.chi) - adv.value)) < 1e-10
        check_adversary(g, adv.chi)  # admissible
        # no stochastic adversary does better
        for _ in range(3):
            assert np.all(state_values(g, pi, random_adversary(rng, g)) >= adv.value - 1e-10)


def test_optimal_adversary_three_agents_unequal_actions():
    rng = np.random.default_rng(5)
    S, shape = 2, (2, 2, 3, 2)
    P = rng.random(shape + (S,))
    P /= P.sum(axis=-1, keepdims=True)
    adm = [np.ones((S, S), bool), np.eye(S, dtype=bool), np.array([[1, 1], [0, 1]], bool)]
    g = SAMG(P, rng.normal(size=shape), adm, 0.8)
    assert g.n == 3 and g.S == 2 and g.n_actions == (2, 3, 2)
    for _ in range(3):
        pi = random_policy(rng, g)
        brute = np.min([state_values(g, pi, chi) for chi in all_det_adversaries(g)], axis=0)
        adv = optimal_adversary(g, pi)
        assert np.max(np.abs(adv.value - brute)) < 1e-10
        assert np.max(np.abs(state_values(g, pi, adv.chi) - adv.value)) < 1e-10
        assert all(adv.chi[i][s, adv.joint[s, i]] == 1 for i in range(3) for s in range(S))


def test_state_values_against_power_series():
    rng = np.random.default_rng(1)
    g = random_game(rng, n_states=3, gamma=0.7)
    pi, chi = random_policy(rng, g), random_adversary(rng, g)
    S = g.n_states
    # explicit sums over rho and a (no factorisation), then sum_t gamma^t P^t r
    r = np.zeros(S)
    T = np.zeros((S, S))
    for s in range(S):
        for r1, r2 in itertools.product(range(S), repeat=2):
            w = chi[0][s, r1] * chi[1][s, r2]
            for a1, a2 in itertools.product(range(2), repeat=2):
                pa = w * pi[0][r1, a1] * pi[1][r2, a2]
                r[s] += pa * g.R[s, a1, a2]
                T[s] += pa * g.P[s, a1, a2]
    V, term = np.zeros(S), r.copy()
    for t in range(200):
        V += term
        term = g.gamma * T @ term
    assert np.max(np.abs(state_values(g, pi, chi) - V)) < 1e-12


@pytest.mark.parametrize("n_states, n_agents, n_act", [(3, 2, 2), (2, 3, 3)])
def test_policy_gradient_matches_finite_differences(n_states, n_agents, n_act):
    rng = np.random.default_rng(2)
    g = random_game(rng, n_states=n_states, n_agents=n_agents, n_act=n_act)
    pi, chi = random_policy(rng, g), random_adversary(rng, g)
    grads, J = policy_gradient(g, pi, chi)
    assert J == pytest.approx(float(g.p0 @ state_values(g, pi, chi)), rel=1e-12)

    def J_of(p):  # unconstrained coordinates: evaluate the Bellman solve directly
        from rma3c_ray.theory.solver import _evaluate_M, joint_action_distribution
        return float(g.p0 @ _evaluate_M(g, joint_action_distribution(g, p, chi))[0])

    h = 1e-6
    for i in range(g.n_agents):
        for idx in itertools.product(range(g.n_states), range(g.n_actions[i])):
            plus = [p.copy() for p in pi]
            minus = [p.copy() for p in pi]
            plus[i][idx] += h
            minus[i][idx] -= h
            fd = (J_of(plus) - J_of(minus)) / (2 * h)
            assert grads[i][idx] == pytest.approx(fd, rel=1e-5, abs=1e-7)
    # Danskin: at a generic pi the optimal adversary is unique, and the gradient along a
    # feasible direction matches the finite difference of F(pi) = p0^T Vbar_pi
    adv = optimal_adversary(g, pi)
    grads, _ = policy_gradient(g, pi, adv.chi)
    D = [rng.normal(size=p.shape) for p in pi]
    D = [d - d.mean(axis=1, keepdims=True) for d in D]  # rows sum to zero: stays on the simplex

    def F(t):
        return worst_case_value(g, [p + t * d for p, d in zip(pi, D)])[1]

    fd = (F(1e-6) - F(-1e-6)) / 2e-6
    assert sum(float((gr * d).sum()) for gr, d in zip(grads, D)) == pytest.approx(fd, rel=1e-5, abs=1e-7)


def test_robust_agent_policy_on_random_game_is_consistent():
    rng = np.random.default_rng(3)
    g = random_game(rng, n_states=2)
    res = robust_agent_policy(g, restarts=2, max_iter=30)
    check_policy(g, res.policy)
    assert res.value == pytest.approx(worst_case_value(g, res.policy)[1], rel=1e-12)
    assert res.value >= res.best_deterministic_value - 1e-12
    assert res.value >= worst_case_value(g, uniform_policy(g))[1] - 1e-12
    big = robust_agent_policy(g, restarts=0, max_deterministic=1, max_iter=5)
    assert big.best_deterministic_value is None and big.notes and big.method.startswith("supergradient ascent, 1")


# ----------------------------------------------------------------------- validation
def _toy_dict(**changes):
    d = two_state_game().to_dict()
    d.update(changes)
    return d


@pytest.mark.parametrize("changes, match", [
    (dict(P=[[0.5, 0.5], [0.5, 0.5]]), "P: expected shape"),
    (dict(R=[[1, 0], [0, 1]]), "R: expected shape"),
    (dict(gamma=1.0), "gamma"),
    (dict(gamma=-0.1), "gamma"),
    (dict(gamma="0.9"), "gamma"),
    (dict(p0=[0.5, 0.6]), "p0: .*sum to"),
    (dict(p0=[0.5]), "p0: expected shape"),
    (dict(adm=[[[True, True], [True, True]]]), "adm: expected a list of 2"),
    (dict(adm=[[[False, True], [True, True]], [[True, True], [True, True]]]), r"adm\[0\]: true state 0"),
    (dict(adm=[[[1, 1], [1, 1]], [[1, 1]]]), r"adm\[1\]: expected shape"),
    (dict(R=[[[1, 0], [0]], [[0, 1], [1, 0]]]), "R: ragged"),
    (dict(P="oops"), "P: expected a numeric array"),
])
def test_from_dict_errors(changes, match):
    with pytest.raises(GameError, match=match):
        SAMG.from_dict(_toy_dict(**changes))


def test_probability_errors_and_missing_keys():
    g = two_state_game()
    P = g.P.copy()
    P[0, 0, 0] = [0.7, 0.7]
    with pytest.raises(GameError, match="P: probabilities at index .* sum to 1.4"):
        SAMG(P, g.R, g.adm, 0.9)
    P[0, 0, 0] = [1.5, -0.5]
    with pytest.raises(GameError, match="P: negative probability"):
        SAMG(P, g.R, g.adm, 0.9)
    R = g.R.copy()
    R[0, 0, 0] = np.nan
    with pytest.raises(GameError, match="R: contains NaN"):
        SAMG(g.P, R, g.adm, 0.9)
    with pytest.raises(GameError, match="missing key"):
        SAMG.from_dict({"P": g.P.tolist()})
    assert isinstance(GameError("x"), ValueError)


def test_policy_and_adversary_validation():
    g = two_state_game()
    with pytest.raises(GameError, match=r"policy\[1\]: expected shape"):
        check_policy(g, [np.full((2, 2), 0.5), np.full((2, 3), 1 / 3)])
    with pytest.raises(GameError, match=r"policy\[0\]: .*sum to"):
        check_policy(g, [np.full((2, 2), 0.6), np.full((2, 2), 0.5)])
    with pytest.raises(GameError, match=r"policy\[0\]: negative"):
        check_policy(g, [np.array([[1.5, -0.5], [1, 0]]), np.full((2, 2), 0.5)])
    with pytest.raises(GameError, match="expected a list of 2"):
        check_policy(g, [np.full((2, 2), 0.5)])
    g2 = SAMG(g.P, g.R, [np.eye(2, dtype=bool), np.ones((2, 2), bool)], g.gamma)
    with pytest.raises(GameError, match=r"adversary\[0\]: reports state 1 in true state 0"):
        check_adversary(g2, [np.ones((2, 2)) / 2, np.ones((2, 2)) / 2])
    with pytest.raises(GameError, match=r"adversary\[1\]: .*sum to"):
        state_values(g2, uniform_policy(g2), [np.eye(2), np.full((2, 2), 0.6)])


def test_dict_round_trip_and_adm_shortcuts():
    g = nash_counterexample_game(0.9)
    d = json.loads(json.dumps(g.to_dict()))
    g2 = SAMG.from_dict(d)
    assert np.array_equal(g2.P, g.P) and np.array_equal(g2.R, g.R) and g2.gamma == 0.9
    assert all(np.array_equal(a, b) for a, b in zip(g2.adm, g.adm))
    none = SAMG.from_dict(dict(d, adm="none"))
    assert all(np.array_equal(m, np.eye(2, dtype=bool)) for m in none.adm)
    # with truthful observations the no-adversary optimum keeps its value 100 / (1 - ...) = 1/(1-gamma)
    g3 = SAMG.from_dict(dict(two_state_game().to_dict(), adm="none"))
    assert worst_case_value(g3, toy_policies()["no-adversary optimum"])[0] == pytest.approx([100, 100], rel=1e-12)


# ---------------------------------------------------------------- non-existence
def test_theorem_4_3_no_dominating_policy():
    g = two_state_game(G)
    out = dominating_policy_exists(g, toy_policies())
    assert out["dominating_candidates"] == [] and not out["exists_among_candidates"]
    assert out["nonexistence_proved"]
    arg = out["bound_argument"]
    assert arg["state"] == 1 and arg["all_deterministic"] and arg["n_attaining_policies_supports"] == 2
    # every policy with Vbar(s2) = 100 has Vbar(s1) = 0 (the two always-differ policies)
    assert all(v == pytest.approx([0, 100], **EXACT) for v in arg["attaining_vbar"])
    assert out["vbar"]["uniform stochastic"] == pytest.approx([50, 50], **EXACT)
    # default candidates: all 16 deterministic policies and the uniform one
    assert dominating_policy_exists(g)["nonexistence_proved"]


def test_theorem_4_7_stage_wise_conflict():
    out = stage_wise_conflict(nash_counterexample_game(G))
    assert out["conflict"]
    s1, s2 = out["with_adversary"]["per_state"]
    assert s1["bound"] == pytest.approx(100, rel=1e-12) and s1["bound_reachable"] and s2["bound_reachable"]
    assert s1["pr_agree_in_state"] == [1.0, 1.0]  # s1 requires agreeing w.p. 1
    assert s2["pr_agree_in_state"] == [0.0, 0.0]  # s2 requires differing w.p. 1
    assert out["with_adversary"]["n_supports_attaining_all_states"] == 0
    # without adversaries one policy (agree in s1, differ in s2) reaches 100 in both states
    assert out["without_adversary"]["n_supports_attaining_all_states"] > 0
    # the first toy game has no such conflict: 100 is not reachable from s1 there
    assert not stage_wise_conflict(two_state_game(G))["conflict"]


def test_toy_report_json_and_text():
    rep = toy_report(restarts=1)
    rep2 = json.loads(json.dumps(rep))
    assert rep2["policies"]["always differ"]["Vbar"] == pytest.approx([0, 100], **EXACT)
    assert rep2["robust_agent_policy"]["p0=s2"]["value"] == pytest.approx(100, rel=1e-12)
    assert rep2["robust_agent_policy"]["p0=uniform"]["value"] >= 50 - 1e-9
    assert rep2["thm_4_3"]["nonexistence_proved"] and rep2["thm_4_7"]["conflict"]
    text = format_toy_report(rep)
    assert "always agree" in text and "Thm 4.3" in text and "Thm 4.7" in text and "-0.0000" not in text
