"""A small exact solver for finite state-adversarial Markov games (SAMGs).

Pure numpy implementation of the paper's solution concepts: exact values V_{pi,chi},
the optimal adversary of Prop. 4.1, the worst-case value Vbar_pi, the robust agent policy
of Def. 4.9, and computational checks of the non-existence results Thm. 4.3 and Thm. 4.7
on the appendix's two-agent two-state games.
"""
from .game import (GameError, SAMG, check_adversary, check_policy, deterministic_policies,
                   deterministic_policy, n_deterministic_policies, truthful_adversary, uniform_policy)
from .solver import (AdversaryResult, RobustPolicyResult, joint_action_distribution, optimal_adversary,
                     policy_gradient, robust_agent_policy, state_values, worst_case_value)
from .existence import (bound_attaining_supports, dominating_policy_exists, reaches_bound,
                        stage_wise_conflict, upper_bound)
from .toy import format_toy_report, nash_counterexample_game, toy_policies, toy_report, two_state_game

__all__ = [
    "GameError", "SAMG", "check_adversary", "check_policy", "deterministic_policies", "deterministic_policy",
    "n_deterministic_policies", "truthful_adversary", "uniform_policy",
    "AdversaryResult", "RobustPolicyResult", "joint_action_distribution", "optimal_adversary",
    "policy_gradient", "robust_agent_policy", "state_values", "worst_case_value",
    "bound_attaining_supports", "dominating_policy_exists", "reaches_bound", "stage_wise_conflict", "upper_bound",
    "format_toy_report", "nash_counterexample_game", "toy_policies", "toy_report", "two_state_game",
]
