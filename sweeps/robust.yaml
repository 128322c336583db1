# Issue #14's evidence on cn at the paper's budget d = 1: is RMA3C both good and robust? (README, "RMA3C at the paper's d = 1")
# Every row trains 30k episodes (the same budget for each; the paper trains 100k) over 5 seeds, is tested
# 2000 episodes x 10 runs clean, under N, under chi* (for RMA3C: its own co-trained adversary; for MADDPG: the
# paper-RMA3C adversary of the same seed) and under its own best-response adversary (a fresh RMA3C adversary
# trained 5000 episodes against the frozen policy).
# Rows that need no new code: MADDPG and RMA3C as in the paper (config defaults = the paper's table).
# Rows still to add (issue #14): RMA3C with the authors' preset, the robust variants.
name: robust
description: RMA3C vs MADDPG on cn at d = 1, 5 seeds, 30k episodes, best response
algorithms: [maddpg, rma3c]
tasks: [cn]
seeds: 5
train_modes: [none]
episodes: 30000
d: 1.0
eval:
  modes: [none, noise, chi*, best-response]
  episodes: 2000
  runs: 10
  br_episodes: 5000
resources: {cpus_per_trial: 1}
checkpoint_every: 20
