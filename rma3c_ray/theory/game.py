"""Finite state-adversarial Markov games (SAMGs), paper section 3.

A SAMG G = (N, S, A, r, P_s, p, gamma, Pr(s0)): n agents share a reward r(s, a); agent i
acts on a perturbed state rho^i chosen by its adversary chi^i inside the admissible set
P^i_s (Def. 3.1, which always contains s).  The true state drives rewards and transitions.

Array conventions used throughout ``rma3c_ray.theory``:

* ``P``  shape (S, A_1, ..., A_n, S): p(s' | s, a);
* ``R``  shape (S, A_1, ..., A_n): r(s, a);
* ``adm`` list of n bool arrays (S, S): ``adm[i][s, rho]`` is True iff rho is in P^i_s;
* agent policy ``pi``: list of n arrays ``pi[i][rho, a_i]`` = pi^i(a_i | rho) (rows are
  indexed by the perturbed state agent i observes);
* adversary ``chi``: list of n arrays ``chi[i][s, rho]`` = chi^i(rho | s), support in adm[i].
"""
from __future__ import annotations

import itertools
import math
from typing import Any, Iterator, Sequence

import numpy as np

from rma3c_ray.errors import UserError

TOL = 1e-9  # tolerance for "sums to one"


class GameError(UserError):
    """Invalid game, policy or adversary; the message is one line, fit for a CLI."""


def _as_array(x: Any, what: str, dtype=float) -> np.ndarray:
    if isinstance(x, (str, bytes)):
        raise GameError(f"{what}: expected a numeric array, got a string")
    try:
        arr = np.asarray(x, dtype=dtype)
    except (ValueError, TypeError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if "inhomogeneous" in msg or "sequence" in msg:
            raise GameError(f"{what}: ragged nested list (rows of unequal length or depth)") from None
        raise GameError(f"{what}: not a numeric array ({msg})") from None
    return arr


def _check_simplex_rows(arr: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(arr)):
        raise GameError(f"{what}: contains NaN or infinite values")
    if np.any(arr < 0):
        idx = tuple(int(i) for i in np.argwhere(arr < 0)[0])
        raise GameError(f"{what}: negative probability {arr[idx]:g} at index {idx}")
    sums = arr.sum(axis=-1)
    bad = np.abs(sums - 1.0) > TOL
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise GameError(f"{what}: probabilities at index {idx} sum to {float(sums[idx]):.12g}, not 1")


class SAMG:
    """A finite state-adversarial Markov game (paper section 3, Def. 3.1).

    Parameters
    ----------
    P : array (S, A_1, ..., A_n, S), transition probabilities p(s'|s, a).
    R : array (S, A_1, ..., A_n), shared reward r(s, a).
    adm : sequence of n bool arrays (S, S); adm[i][s, rho] True iff rho in P^i_s.
        Def. 3.1 requires s in P^i_s, so adm[i][s, s] must be True.
    gamma : discount factor in [0, 1).
    p0 : initial distribution Pr(s0), shape (S,); uniform if omitted.
    name : optional label.

    Attributes ``n_agents``, ``n_states``, ``n_actions`` (tuple) are derived from ``P``.
    Raises :class:`GameError` on any inconsistency.
    """

    def __init__(self, P, R, adm, gamma, p0=None, name: str = ""):
        P = _as_array(P, "P")
        if P.ndim < 3:
            raise GameError(f"P: expected shape (S, A_1, ..., A_n, S) with n >= 1, got ndim {P.ndim}")
        S = P.shape[0]
        if S < 1 or P.shape[-1] != S:
            raise GameError(f"P: first and last dimensions must both be the number of states, got shape {P.shape}")
        if any(k < 1 for k in P.shape):
            raise GameError(f"P: empty dimension in shape {P.shape}")
        _check_simplex_rows(P, "P")
        n_actions = tuple(int(k) for k in P.shape[1:-1])
        n = len(n_actions)

        R = _as_array(R, "R")
        if R.shape != P.shape[:-1]:
            raise GameError(f"R: expected shape {P.shape[:-1]} (S, A_1, ..., A_n), got {R.shape}")
        if not np.all(np.isfinite(R)):
            raise GameError("R: contains NaN or infinite values")

        if isinstance(adm, np.ndarray) and adm.ndim == 3:
            adm = list(adm)
        if not isinstance(adm, (list, tuple)) or len(adm) != n:
            got = len(adm) if isinstance(adm, (list, tuple)) else type(adm).__name__
            raise GameError(f"adm: expected a list of {n} (S, S) masks, one per agent, got {got}")
        masks = []
        for i, m in enumerate(adm):
            m = _as_array(m, f"adm[{i}]")
            if m.shape != (S, S):
                raise GameError(f"adm[{i}]: expected shape {(S, S)}, got {m.shape}")
            if not np.all((m == 0) | (m == 1)):
                raise GameError(f"adm[{i}]: entries must be booleans (true/false or 0/1)")
            m = m.astype(bool)
            if not np.all(np.diag(m)):
                s = int(np.flatnonzero(~np.diag(m))[0])
                raise GameError(f"adm[{i}]: true state {s} must be admissible for itself (adm[{i}][{s},{s}] is False)")
            m.setflags(write=False)
            masks.append(m)

        if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.integer, np.floating)):
            raise GameError(f"gamma: expected a number in [0, 1), got {gamma!r}")
        gamma = float(gamma)
        if not (0.0 <= gamma < 1.0):
            raise GameError(f"gamma: must be in [0, 1), got {gamma!r}")

        if p0 is None:
            p0 = np.full(S, 1.0 / S)
        p0 = _as_array(p0, "p0")
        if p0.shape != (S,):
            raise GameError(f"p0: expected shape {(S,)}, got {p0.shape}")
        _check_simplex_rows(p0, "p0")

        for a in (P, R, p0):
            a.setflags(write=False)
        self.P, self.R, self.adm, self.gamma, self.p0 = P, R, masks, gamma, p0
        self.name = str(name)
        self.n_states, self.n_actions, self.n_agents = S, n_actions, n

    # ------------------------------------------------------------------ helpers
    @property
    def n(self) -> int:
        """Number of agents (alias of n_agents)."""
        return self.n_agents

    @property
    def S(self) -> int:
        """Number of states (alias of n_states)."""
        return self.n_states

    @property
    def n_joint_actions(self) -> int:
        return int(np.prod(self.n_actions))

    def P_flat(self) -> np.ndarray:
        """P reshaped to (S, |A|, S) with joint actions in C order."""
        return self.P.reshape(self.n_states, self.n_joint_actions, self.n_states)

    def R_flat(self) -> np.ndarray:
        """R reshaped to (S, |A|)."""
        return self.R.reshape(self.n_states, self.n_joint_actions)

    def admissible(self, i: int, s: int) -> np.ndarray:
        """Indices of P^i_s."""
        return np.flatnonzero(self.adm[i][s])

    def point_mass(self, s: int) -> np.ndarray:
        p = np.zeros(self.n_states)
        p[s] = 1.0
        return p

    def __repr__(self) -> str:
        return (f"SAMG(name={self.name!r}, n_agents={self.n_agents}, n_states={self.n_states}, "
                f"n_actions={self.n_actions}, gamma={self.gamma})")

    # --------------------------------------------------------------- (de)serialise
    def to_dict(self) -> dict:
        """JSON-friendly dict (nested lists); inverse of :meth:`from_dict`."""
        d = {"gamma": self.gamma, "P": self.P.tolist(), "R": self.R.tolist(),
             "adm": [m.tolist() for m in self.adm], "p0": self.p0.tolist()}
        if self.name:
            d["name"] = self.name
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SAMG":
        """Build a game from a dict with keys P, R, adm, gamma and optional p0, name, description.

        ``adm`` may also be the string "all" (every state admissible for every agent) or
        "none" (truthful observations only).
        """
        if not isinstance(d, dict):
            raise GameError(f"game: expected a JSON object, got {type(d).__name__}")
        missing = [k for k in ("P", "R", "adm", "gamma") if k not in d]
        if missing:
            raise GameError(f"game: missing key(s) {', '.join(missing)}")
        unknown = sorted(set(d) - {"P", "R", "adm", "gamma", "p0", "name", "description"})
        if unknown:
            raise GameError(f"game: unknown key(s) {', '.join(unknown)}")
        adm = d["adm"]
        if isinstance(adm, str):
            P = _as_array(d["P"], "P")
            if P.ndim < 3:
                raise GameError(f"P: expected shape (S, A_1, ..., A_n, S) with n >= 1, got ndim {P.ndim}")
            S, n = P.shape[0], P.ndim - 2
            if adm == "all":
                adm = [np.ones((S, S), bool) for _ in range(n)]
            elif adm == "none":
                adm = [np.eye(S, dtype=bool) for _ in range(n)]
            else:
                raise GameError(f"adm: expected a list of masks, 'all' or 'none', got {adm!r}")
        return cls(d["P"], d["R"], adm, d["gamma"], d.get("p0"), d.get("name", ""))


# ---------------------------------------------------------------------- policies
def check_policy(game: SAMG, pi: Sequence) -> list[np.ndarray]:
    """Validate an agent policy pi[i][rho, a_i]; return it as a list of float arrays."""
    if not isinstance(pi, (list, tuple)) or len(pi) != game.n_agents:
        raise GameError(f"policy: expected a list of {game.n_agents} arrays, one per agent")
    out = []
    for i, p in enumerate(pi):
        p = _as_array(p, f"policy[{i}]")
        shape = (game.n_states, game.n_actions[i])
        if p.shape != shape:
            raise GameError(f"policy[{i}]: expected shape {shape} (perturbed state, action), got {p.shape}")
        _check_simplex_rows(p, f"policy[{i}]")
        out.append(p)
    return out


def check_adversary(game: SAMG, chi: Sequence) -> list[np.ndarray]:
    """Validate an adversary chi[i][s, rho] (row-stochastic, support inside adm[i])."""
    if not isinstance(chi, (list, tuple)) or len(chi) != game.n_agents:
        raise GameError(f"adversary: expected a list of {game.n_agents} arrays, one per agent")
    out = []
    S = game.n_states
    for i, c in enumerate(chi):
        c = _as_array(c, f"adversary[{i}]")
        if c.shape != (S, S):
            raise GameError(f"adversary[{i}]: expected shape {(S, S)} (true state, perturbed state), got {c.shape}")
        _check_simplex_rows(c, f"adversary[{i}]")
        bad = (c > 0) & ~game.adm[i]
        if np.any(bad):
            s, r = (int(k) for k in np.argwhere(bad)[0])
            raise GameError(f"adversary[{i}]: reports state {r} in true state {s}, which is not admissible")
        out.append(c)
    return out


def uniform_policy(game: SAMG) -> list[np.ndarray]:
    return [np.full((game.n_states, k), 1.0 / k) for k in game.n_actions]


def truthful_adversary(game: SAMG) -> list[np.ndarray]:
    """chi^i(s|s) = 1: no perturbation (always admissible)."""
    return [np.eye(game.n_states) for _ in range(game.n_agents)]


def deterministic_policy(game: SAMG, choice: Sequence[Sequence[int]]) -> list[np.ndarray]:
    """One-hot policy: choice[i][rho] is agent i's action when it observes rho."""
    out = []
    for i, k in enumerate(game.n_actions):
        p = np.zeros((game.n_states, k))
        p[np.arange(game.n_states), np.asarray(choice[i], int)] = 1.0
        out.append(p)
    return out


def n_deterministic_policies(game: SAMG) -> int:
    return math.prod(k ** game.n_states for k in game.n_actions)


def deterministic_policies(game: SAMG) -> Iterator[list[np.ndarray]]:
    """All prod_i |A_i|^|S| deterministic joint agent policies."""
    per_agent = [list(itertools.product(range(k), repeat=game.n_states)) for k in game.n_actions]
    for choice in itertools.product(*per_agent):
        yield deterministic_policy(game, choice)


def policy_to_lists(pi: Sequence[np.ndarray]) -> list:
    return [np.asarray(p, float).tolist() for p in pi]
