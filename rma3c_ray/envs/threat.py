"""The threat model: which observation coordinates an attacker may move, and by how much.

The paper (Def. 3.1) lets agent i's adversary report any rho_i with ||rho_i - o_i||_inf <= d on every coordinate.
Two settings refine that, each declared by every config and logged with every run and test:

- ``perturb_scope``: ``all`` (the paper's: every real coordinate) or ``informative`` (leaves out the
  coordinates that carry no information in the task, ``TaskSpec.uninformative``: e.g. cn's communication
  channel of silent agents, exactly 0 in every state; moving it only tells a policy it is attacked, or feeds
  a clean-trained one an input it never saw);
- ``d_units``: ``abs`` (the paper's d) or ``std`` (coordinate j's radius is d * std_j, std_j its standard
  deviation over a uniformly random team's states, ``REFERENCE_STD_FILE``: the single-agent robust-RL
  convention of SA-DDPG / SA-PPO / ATLA, budgets of 0.05-0.15 std).

Both are folded into one per-agent, per-coordinate scale b_i (0 where the attacker may not move): the admissible
set becomes {rho : |rho_ij - o_ij| <= d b_ij}. The paper's protocol is ``all`` + ``abs`` (b = 1); the robust
protocol is ``informative`` + ``std``. ``attacked_agents`` (indices; the setting's "all" is None here) zeroes the
other agents' rows.

The reference std file is made by ``python -m rma3c_ray.envs.threat --write`` (1000 episodes of a uniformly
random team per task, seed 0) and committed.
"""

from __future__ import annotations

import argparse
import json
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import numpy as np

from rma3c_ray.envs.rollout import random_team_observations
from rma3c_ray.envs.tasks import TASKS, get_task
from rma3c_ray.errors import UserError

PERTURB_SCOPES = ("all", "informative")
D_UNITS = ("abs", "std")
REFERENCE_STD_FILE = Path(__file__).with_name("reference_std.json")
REFERENCE_EPISODES = 1000


def check_threat_model(scope, units, attacked_agents=None, n_agents: int | None = None) -> None:
    """One validation of the three settings (every layer calls this); a bad value is a one-line UserError."""
    if scope not in PERTURB_SCOPES:
        raise UserError(f"perturb_scope must be one of {', '.join(PERTURB_SCOPES)}, got {scope!r}")
    if units not in D_UNITS:
        raise UserError(f"d_units must be one of {', '.join(D_UNITS)}, got {units!r}")
    if attacked_agents is None:
        return
    if (not isinstance(attacked_agents, (list, tuple)) or not attacked_agents
            or any(not isinstance(i, int) or isinstance(i, bool) or i < 0 for i in attacked_agents)
            or len(set(attacked_agents)) != len(attacked_agents)):
        raise UserError(f"attacked_agents must be all or a non-empty list of distinct agent indices >= 0, "
                        f"got {attacked_agents!r}")
    if n_agents is not None and max(attacked_agents) >= n_agents:
        raise UserError(f"attacked_agents {list(attacked_agents)}: the task has agents 0..{n_agents - 1}")


def parse_agent_list(text: str) -> list[int]:
    """``0`` / ``0,2`` (the command line's ``--attacked-agents``) -> [0] / [0, 2]."""
    try:
        out = [int(x) for x in str(text).split(",")]
    except ValueError:
        raise UserError(f"--attacked-agents takes agent indices like 0 or 0,2, got {text!r}") from None
    check_threat_model("all", "abs", out)
    return out


def uninformative_coords(task: str, agents: Sequence[str]) -> list[list[int]]:
    """Per agent, the coordinates ``TaskSpec.uninformative`` declares (tested against rollouts per task)."""
    spec = get_task(task)
    return [list(spec.uninformative(a, len(agents))) for a in agents]


@lru_cache(maxsize=None)
def _reference_table() -> dict:
    if not REFERENCE_STD_FILE.is_file():
        return {}
    return json.loads(REFERENCE_STD_FILE.read_text())["tasks"]


def reference_std(task: str, agents: Sequence[str], obs_dims: Sequence[int]) -> list[np.ndarray]:
    """Per agent, each coordinate's std over a random team's states (the committed file); a task (or agent
    count) the file does not hold is a UserError that names the command that makes it."""
    table = _reference_table().get(task)
    if table is None or list(table) != list(agents) or [len(v) for v in table.values()] != list(obs_dims):
        raise UserError(f"no reference std for task {task!r} with agents {list(agents)} in {REFERENCE_STD_FILE.name} "
                        f"(d_units std needs it): run python -m rma3c_ray.envs.threat --write")
    return [np.asarray(table[a], np.float64) for a in agents]


def budget_scale(task: str, agents: Sequence[str], obs_dims: Sequence[int], scope: str = "all",
                 units: str = "abs", attacked_agents: Sequence[int] | None = None) -> list[np.ndarray]:
    """b_i per agent (length obs_dims[i]): the admissible radius of coordinate j is d * b_ij (module doc)."""
    check_threat_model(scope, units, None if attacked_agents is None else list(attacked_agents), len(agents))
    scale = (reference_std(task, agents, obs_dims) if units == "std"
             else [np.ones(k) for k in obs_dims])
    if scope == "informative":
        for b, dead in zip(scale, uninformative_coords(task, agents)):
            b[dead] = 0.0
    if attacked_agents is not None:
        for i in range(len(agents)):
            if i not in attacked_agents:
                scale[i][:] = 0.0
    return scale


def is_default(scope: str, units: str, attacked_agents) -> bool:
    """The paper's threat model (b = 1 everywhere): nothing to scale."""
    return scope == "all" and units == "abs" and attacked_agents is None


def measure_reference_std(task: str, episodes: int = REFERENCE_EPISODES, seed: int = 0) -> dict[str, list[float]]:
    """Each agent's per-coordinate std over all states of ``episodes`` episodes of a uniformly random team (the
    reference of ``d_units: std``). Coordinates the task declares uninformative are written as exactly 0 (their
    float32 std is rounding noise of a constant)."""
    seen = random_team_observations(task, episodes, seed)
    agents = list(seen)
    out = {}
    for a, dead in zip(agents, uninformative_coords(task, agents)):
        std = seen[a].std(axis=0)
        std[dead] = 0.0
        out[a] = [round(float(v), 6) for v in std]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="per-coordinate observation std of a random team (d_units: std)")
    p.add_argument("--write", action="store_true", help=f"write {REFERENCE_STD_FILE.name} (else print it)")
    p.add_argument("--episodes", type=int, default=REFERENCE_EPISODES)
    a = p.parse_args(argv)
    doc = {"made_by": f"python -m rma3c_ray.envs.threat --write (episodes {a.episodes}, seed 0, uniformly random "
                      f"team, paper rewards, 25-step episodes)",
           "tasks": {t: measure_reference_std(t, a.episodes) for t in TASKS}}
    text = json.dumps(doc, indent=1)
    if a.write:
        REFERENCE_STD_FILE.write_text(text + "\n")
        print(f"wrote {REFERENCE_STD_FILE}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
