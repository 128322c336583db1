# The authors' CN comparison (the paper's Tables 1-2) with the authors' protocol (docs/algorithms.md, "The
# authors' protocol"): every run uses the authors' preset (adversary lr 0.01, per-tensor clipping, Glorot init,
# noise std 1.0, "w/ N" noise in the updates only); the baselines "w/ chi*" train and test against a freshly
# initialised, frozen adversary (adversary:random:<seed>), what their script most likely gave them; RMA3C is
# tested as they report it: "w/ N" = noise then its own adversary, "w/ chi*" = its own adversary. Clean tests
# and the best response are added (the paper reports neither). 5 seeds x 30k episodes (the paper: 100k).
# Paper, CN: RMA3C w/ chi* -400.82, w/ N -390.20; MADDPG w/ chi* -537.56, w/ N -487.67.
# One group per algorithm, so a seed runs in chunks that fit a sitting (a MADDPG or M3DDPG group of one seed:
# 3 trainings, about 12-20 min on 2 cores), each reported on its own and merged:
#   rma3c-ray sweep sweeps/authors.yaml --seeds 1 --groups maddpg,m3ddpg --out sweeps_out/authors_s1
#   rma3c-ray report sweeps_out/authors_s1/authors --out docs/results/authors/s1
#   python docs/results/authors/paper_table.py      (the paper's CN numbers next to ours, per seed, with CIs)
# The rma3c group is the same training as sweeps/robust.yaml's authors group, with the two tests the paper's
# RMA3C rows use (noise+own, own); that group has run for seeds 0-4 (docs/results/robust/merged), and
# paper_table.py takes RMA3C's rows from there instead of training them again.
# Done: seeds 0-4 of the maddpg and m3ddpg groups (docs/results/authors/s0_maddpg, s0_m3ddpg, s1 ... s4, merged in
# docs/results/authors/merged; README, "The authors' CN comparison").
name: authors
description: the paper's CN table with the authors' protocol (preset authors, random chi* baselines)
algorithms: [rma3c, maddpg, m3ddpg]
tasks: [cn]
seeds: 5
train_modes: [none, noise, chi*-random]
episodes: 30000
d: 1.0
settings: {preset: authors}
eval:
  modes: [none, noise, own, noise+own, chi*-random, best-response]
  episodes: 2000
  runs: 10
  br_episodes: 5000
resources: {cpus_per_trial: 1}
checkpoint_every: 20
groups:
  - {name: maddpg, algorithms: [maddpg]}
  - {name: m3ddpg, algorithms: [m3ddpg]}
  - {name: rma3c, algorithms: [rma3c]}
