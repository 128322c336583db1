"""What a cn policy does when its observations are perturbed, and the stand-still reference.

For each checkpoint: its clean return over 200 episodes of its own rollouts (paper units; Gumbel-softmax actions
as the tests act), then its action probabilities on the observations it visited, clean and with uniform noise
in the L-inf ball of radius d (the task's perturbable coordinates): mean probabilities (no-op, +x, -x, +y, -y),
the share of states whose most likely action is each one, and |E u|, the mean length of the expected move
u = (a1 - a2, a3 - a4). Last, the return of a team that stands still (no-op every step, 2000 episodes): a
policy that stops moving when its input is perturbed cannot be pushed below it. From the repository root:
    python docs/results/robust/fallback.py CHECKPOINT [CHECKPOINT ...]
(a checkpoint: a training's checkpoints/ckpt_NNNNNN directory or its policy.pt; README, "RMA3C at the paper's
d = 1", the variant's bullet)."""
import sys

import numpy as np
import torch

from rma3c_ray.algorithms.core.nets import StackedMLP
from rma3c_ray.envs.mpe import MPETask
from rma3c_ray.envs.rollout import idle_returns
from rma3c_ray.perturbation.chi_star import load_policy

MOVES = torch.tensor([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=torch.float32)  # u = (a1 - a2, a3 - a4)


def actor(state_dict):
    """The stacked actors of an RMA3C/MADDPG policy.pt, as the project's ``StackedMLP`` (logits of every agent)."""
    pre = "nets.actors."
    ws = [v for k, v in sorted(state_dict.items()) if k.startswith(pre + "weights.")]
    net = StackedMLP(ws[0].shape[0], ws[0].shape[1], ws[-1].shape[2], [w.shape[2] for w in ws[:-1]])
    net.load_state_dict({k[len(pre):]: v for k, v in state_dict.items() if k.startswith(pre)})
    return net


def rollouts(logits, episodes=200, seed=1000):
    env, rng, returns, seen = MPETask("cn", reward_mode="paper", max_cycles=25), np.random.default_rng(0), [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        total = 0.0
        for _ in range(25):
            o = torch.tensor(np.stack([obs[a] for a in env.agents]))[:, None, :]
            seen.append(o)
            with torch.no_grad():
                z = torch.log_softmax(logits(o), -1)[:, 0].numpy() - np.log(-np.log(rng.uniform(1e-10, 1, (3, 5))))
            act = np.exp(z - z.max(-1, keepdims=True))
            act /= act.sum(-1, keepdims=True)
            obs, r, *_ = env.step({a: act[i].astype(np.float32) for i, a in enumerate(env.agents)})
            total += sum(r.values())
        returns.append(total)
    return float(np.mean(returns)), torch.cat(seen, 1)


def stand_still(episodes=2000):
    r = idle_returns("cn", episodes=episodes, seed=0)  # the report's reference: the same, over its 500 episodes
    return float(r.mean()), float(r.std() / np.sqrt(episodes))


def main(paths):
    torch.manual_seed(0)
    for path in paths:
        sd = load_policy(path)["state_dict"]
        logits, mask = actor(sd), sd["nets.obs_mask"]
        ret, obs = rollouts(logits)
        print(f"{path}\n  clean return over its 200 rollouts: {ret:.1f}")
        for name, d in (("clean", 0.0), ("noise d=0.25", 0.25), ("noise d=1", 1.0)):
            with torch.no_grad():
                p = torch.softmax(logits(obs + d * mask * (2 * torch.rand_like(obs) - 1)), -1)
            top = np.bincount(p.argmax(-1).flatten().numpy(), minlength=5) / p[..., 0].numel()
            print(f"  {name:12s} mean p {np.round(p.mean((0, 1)).numpy(), 3)}  argmax share {np.round(top, 3)}  "
                  f"|E u| {(p @ MOVES).norm(dim=-1).mean().item():.3f}")
    mean, se = stand_still()
    print(f"stand still (no-op every step, 2000 episodes): {mean:.1f} +- {se:.1f}")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python docs/results/robust/fallback.py CHECKPOINT [CHECKPOINT ...]")
    main(sys.argv[1:])
