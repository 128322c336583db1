# Issue #17's learning parity: the learner in bf16 (precision: bf16, fp32 master weights) against fp32 on cn,
# 3 seeds each: MADDPG 20k episodes; RMA3C 10k episodes at d = 0.25 and d = 1 (paper settings otherwise). Parity
# holds if bf16's final training returns lie within fp32's seed-to-seed spread (README, "bf16 learner"). It needs
# a machine with native bf16 units (avx512_bf16 or amx_bf16): elsewhere the file is refused in one line (every
# group is validated before anything runs). The bf16 groups come first, so an interrupted run has them.
#   rma3c-ray sweep sweeps/bf16_parity.yaml --out sweeps_out/bf16 --num-cpus 2
#   rma3c-ray report sweeps_out/bf16/bf16_parity --out sweeps_out/bf16/report
#   python docs/results/bf16_parity/parity.py sweeps_out/bf16/report     (README, "bf16 learner": the results)
name: bf16_parity
description: fp32 vs bf16 learner on cn, MADDPG 20k and RMA3C 10k (d = 0.25, 1) episodes, 3 seeds
algorithms: [maddpg]
tasks: [cn]
seeds: 3
train_modes: [none]
d: 1.0
eval: {modes: [none], episodes: 500, runs: 2}
resources: {cpus_per_trial: 1}
checkpoint_every: 20
groups:
  - {name: rma3c_bf16, algorithms: [rma3c], episodes: 10000, d: [0.25, 1.0], settings: {precision: bf16}}
  - {name: maddpg_bf16, algorithms: [maddpg], episodes: 20000, settings: {precision: bf16}}
  - {name: rma3c_fp32, algorithms: [rma3c], episodes: 10000, d: [0.25, 1.0]}
  - {name: maddpg_fp32, algorithms: [maddpg], episodes: 20000}
