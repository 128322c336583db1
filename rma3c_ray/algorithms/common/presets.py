"""Named bundles of settings (``preset``): one name that puts a run in a documented regime, recorded on the run
(the ``preset`` param) next to the settings it set.

``authors``: the settings of the authors' code (songyanghan/RMA3C, reviewed in docs/algorithms.md, "The authors'
protocol"), where they differ from the paper's table, which stays the default:
  * adversary_lr 0.01: their single ``--lr`` trains critic, actor and adversary (the paper's table: 0.001);
  * grad_clip_per "tensor": ``U.minimize_and_clip`` clips each variable's gradient to norm 0.5 on its own;
  * init "glorot": TF's glorot-uniform weights and zero biases for actors, critics and adversaries;
  * noise_std 1.0: their ``--noise-std`` default (the paper's lambda: 0.5), times d, truncated to [-1, 1];
  * noise_in_rollouts false: their MADDPG "w/ N" perturbs the updates (target actions, policy-gradient input)
    and acts on clean observations.
A setting given next to the preset wins over it."""

from __future__ import annotations

PRESETS: dict[str, dict] = {
    "none": {},
    "authors": {"adversary_lr": 0.01, "grad_clip_per": "tensor", "init": "glorot", "noise_std": 1.0,
                "noise_in_rollouts": False},
}
