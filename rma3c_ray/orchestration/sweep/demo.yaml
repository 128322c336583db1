# The demo sweep (`rma3c-ray demo`, the README's main job): RMA3C and MADDPG on cooperative navigation (cn),
# 3 seeds, MADDPG trained w/ N and w/ chi* (RMA3C's adversary of the same seed), every policy tested clean,
# under N and under chi*. Sized to finish in about 6 minutes on 2 cores (336 s measured) and still learn: 3000
# training episodes (the paper uses 100k+; the first 1024 fill the replay buffer), the paper's settings
# otherwise except budget d = 0.25 (paper 1) and 5 GDA steps (paper 20), 3 test runs x 100 episodes (paper
# 10 x 2000). Every method ends 55-90 above the random policy, each by more than 2 standard errors (the
# report's "Compared with a uniformly random policy"); the paper's numbers need sweeps/paper.yaml. The
# learning tests (tests/test_learning.py) assert thresholds on these very trainings.
name: demo
description: RMA3C vs MADDPG on cn, 3 seeds, 3000 episodes at d = 0.25
algorithms: [rma3c, maddpg]
tasks: [cn]
seeds: 3
train_modes: [noise, chi*]
episodes: 3000
d: 0.25
settings:
  buffer_size: 100000   # holds all 3000 x 25 transitions: the paper's 1e6 would only reserve memory
algo_settings:
  rma3c: {gda_steps: 5}
eval: {modes: [none, noise, chi*], episodes: 100, runs: 3}
resources: {cpus_per_trial: 1}
checkpoint_every: 25
