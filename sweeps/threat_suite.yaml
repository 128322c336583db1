# Issue #31, "Done when": MADDPG and the screened variant anchor8pgd20 on cn at the screen's budget (8k episodes,
# gda_steps 5, as sweeps/screen.yaml) under the whole attack suite, at the paper's threat model (d = 1, all
# coordinates, absolute) and at d = 0.1 and 0.25 in per-coordinate std units with the dead communication
# channel left out (informative / std: rma3c_ray/envs/threat.py). Each group trains and tests under its own
# threat model (the variant's own adversary and its smoothness PGD use the same scaled box); MADDPG trains clean,
# so its three groups differ only in their tests: the sweep trains it once per seed (spec.share_trainings; the
# seed-0 chunk, from before that, trained it three times, to the same clean return -542.2). Test protocol of the screen (400 episodes x 2 runs per attack,
# best response 1500 episodes, one restart: the budget curve that would justify more is not measured yet).
# Seeds 0-4 in chunks, e.g.:
#   rma3c-ray sweep sweeps/threat_suite.yaml --seeds 0 --out sweeps_out/threat_s0 --num-cpus 2
#   rma3c-ray report sweeps_out/threat_s0/threat_suite --out docs/results/threat_suite/s0
# and the chunks merged with rma3c-ray report --merge docs/results/threat_suite/s*/trials.json --out
# docs/results/threat_suite/merged (the margin over the MADDPG / stand-still mixture is in table7_robustness).
# Done: seed 0 (commit 979768e, 75 min on 2 cores beside other work; docs/results/threat_suite/s0). To do: 1-4.
name: threat_suite
description: "issue #31: MADDPG vs anchor8pgd20, cn, 8k episodes, whole suite at d=1 all/abs and d=0.1, 0.25 informative/std"
algorithms: [maddpg, rma3c]
tasks: [cn]
seeds: [0, 1, 2, 3, 4]
train_modes: [none]
episodes: 8000
algo_settings: {rma3c: {gda_steps: 5, clean_anchor: 0.8, smooth_weight: 20.0, smooth_pgd_steps: 3}}
eval: {modes: [none, noise, random-vertex, mad, critic, best-response], episodes: 400, runs: 2, br_episodes: 1500}
resources: {cpus_per_trial: 1, max_concurrent: 2}
checkpoint_every: 20
groups:
  - {name: abs1, d: 1.0}
  - {name: std025, d: 0.25, settings: {perturb_scope: informative, d_units: std}}
  - {name: std01, d: 0.1, settings: {perturb_scope: informative, d_units: std}}
