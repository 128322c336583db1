# Issue #31, "Done when": MADDPG and the screened variant anchor8pgd20 on cn at the screen's budget (8k episodes,
# gda_steps 5, as sweeps/screen.yaml) under the whole attack suite, at the paper's threat model (d = 1, all
# coordinates, absolute) and at d = 0.1 and 0.25 in per-coordinate std units with the dead communication
# channel left out (informative / std: rma3c_ray/envs/threat.py). Each group trains and tests under its own
# threat model (the variant's own adversary and its smoothness PGD use the same scaled box); MADDPG trains clean,
# so its three groups differ only in their tests: the sweep trains it once per seed (spec.share_trainings; the
# seed-0 chunk, from before that, trained it three times, to the same clean return -542.2). Tests: 400 episodes
# x 2 runs per attack, and one best response of 20000 episodes. Why 20000 and one restart: the budget curve
# (docs/results/br_budget/README.md, std025_20k) still falls from 10k to 20k against MADDPG (strongest -663.0 ->
# -686.3), and its 3 restarts spread by 25 at 10k but by 10 at 20k; one 20k restart (-676.5 to -686.3) is
# stronger than the best of three 10k ones (-663.0), for less CPU. Against anchor8pgd20 the curve is flat from
# 10k. A best response is still a lower bound on the worst case. Its trainer runs 5 adversary steps per update
# round, not RMA3C's 20: at 20k one such restart per policy lies inside the 20-step restarts' spread (MADDPG
# -682.1, anchor8pgd20 -632.9; docs/results/br_budget/README.md) for 0.41 of the CPU per episode.
# Compute (measured, AMD EPYC, one free core): a 20k best response about 9 CPU-min plus its test; an 8k training
# MADDPG 6, anchor8pgd20 19; per-state attacks about 6 per trial. Per seed (1 MADDPG + 3 anchor8pgd20 trainings,
# 6 trials) about 160 CPU-min, 1.4 h on 2 cores; seeds 0-4 about 7 h, one seed per chunk:
#   rma3c-ray sweep sweeps/threat_suite.yaml --seeds 1 --out sweeps_out/threat_s1 --num-cpus 2
#   rma3c-ray report sweeps_out/threat_s1/threat_suite --out docs/results/threat_suite/s1
# and the chunks merged with rma3c-ray report --merge docs/results/threat_suite/s*/trials.json --out
# docs/results/threat_suite/merged (the margin over the MADDPG / stand-still mixture is in table7_robustness).
# Status: seed 0 ran at 979768e with a 1500-episode best response and the critic attack of then
# (docs/results/threat_suite/s0): it is to be rerun at this protocol. To do: seeds 0-4.
name: threat_suite
description: "issue #31: MADDPG vs anchor8pgd20, cn, 8k episodes, whole suite at d=1 all/abs and d=0.1, 0.25 informative/std"
algorithms: [maddpg, rma3c]
tasks: [cn]
seeds: [0, 1, 2, 3, 4]
train_modes: [none]
episodes: 8000
algo_settings: {rma3c: {gda_steps: 5, clean_anchor: 0.8, smooth_weight: 20.0, smooth_pgd_steps: 3}}
eval: {modes: [none, noise, random-vertex, mad, critic, best-response], episodes: 400, runs: 2, br_episodes: 20000,
       br_restarts: 1, br_settings: {gda_steps: 5}}
resources: {cpus_per_trial: 1, max_concurrent: 2}
checkpoint_every: 20
groups:
  - {name: abs1, d: 1.0}
  - {name: std025, d: 0.25, settings: {perturb_scope: informative, d_units: std}}
  - {name: std01, d: 0.1, settings: {perturb_scope: informative, d_units: std}}
