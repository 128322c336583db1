"""The README's attack table ("Threat model and attack suite"): a clean-trained MADDPG (cn, seed 0, 3000 episodes:
`rma3c-ray train --algo maddpg --env cn --episodes 3000 --seed 0`, its exported policy committed beside this file)
under every per-state attack at three threat models, 200 test episodes each, test seed 1, mean (standard error).

    python docs/results/attacks/attack_table.py
"""

from pathlib import Path

import numpy as np

from rma3c_ray.orchestration.evaluation import evaluate

POLICY = str(Path(__file__).with_name("maddpg-cn-s0-3000.policy.pt"))
SETTINGS = [("1, all / abs", 1.0, None),
            ("0.25, informative / std", 0.25, {"perturb_scope": "informative", "d_units": "std"}),
            ("0.1, informative / std", 0.1, {"perturb_scope": "informative", "d_units": "std"})]
ATTACKS = ("none", "noise", "random-vertex", "mad", "critic")

print("| d, threat model | clean | noise | random-vertex | mad | critic |")
print("|---|---|---|---|---|---|")
for label, d, threat in SETTINGS:
    cells = []
    for p in ATTACKS:
        r = evaluate(POLICY, p, 200, seed=1, d=d, threat=threat)
        cells.append(f"{r.mean():.1f} ({r.std() / np.sqrt(len(r)):.1f})")
    print(f"| {label} | " + " | ".join(cells) + " |", flush=True)
