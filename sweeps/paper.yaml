# The paper's full protocol (TMLR 2024, Sec. 5 and Appendix E): RMA3C vs MADDPG, M3DDPG and MAPPO, 10 seeds.
# - main: CN, ET, KA, PD. Baselines trained w/o perturbation, w/ N (truncated normal, lambda 0.5, bounds
#   [-1, 1], scaled by d) and w/ chi* (the RMA3C adversary of the same task and seed); every policy tested
#   clean, under N and under chi* (2000 episodes x 10 test runs), plus each policy's own best-response
#   adversary. MAPPO runs on the cooperative tasks only (CN, ET), as in the paper.
# - cn-scaling: CN with 4 and 6 agents.
# - budget: RMA3C and the baselines on CN at other budgets d (the paper's Fig. 5(b); these values
#   are ours: the paper does not list them).
# Budget: 100k training episodes, the paper's text (its hyperparameter table says 10k); d = 1.0 (table).
# Hyperparameters: each algorithm's config defaults, which are the paper's table (see rma3c-ray train --help).
# Size: 4 algorithms x 4 tasks (MAPPO on 2) x 10 seeds x 3 modes + groups: a cluster job (cluster/README.md).
name: paper
description: the paper's comparison, CN scaling and budget study, 10 seeds
algorithms: [rma3c, maddpg, m3ddpg, mappo]
seeds: 10
train_modes: [none, noise, chi*]
episodes: 100000
d: 1.0
eval:
  modes: [none, noise, chi*, best-response]
  episodes: 2000
  runs: 10
  br_episodes: 10000
resources: {cpus_per_trial: 1}
checkpoint_every: 50
groups:
  - name: main
    tasks: [cn, et, ka, pd]
  - name: cnscale
    tasks: [cn4, cn6]
  - name: budget
    tasks: [cn]
    d: [0.1, 0.5, 2.0]
    train_modes: [none, noise]
    eval: {modes: [none, noise, chi*], episodes: 2000, runs: 10}
