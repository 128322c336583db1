# The demo sweep (`rma3c-ray demo`, the README's main job): RMA3C and MADDPG on cooperative navigation (cn),
# 3 seeds, MADDPG trained w/ N and w/ chi* (RMA3C's adversary of the same seed), every policy tested clean,
# under N and under chi*. Sized to finish in a few minutes on 2 cores: 600 training episodes (the paper uses
# 100k+), 5 GDA steps (paper 20), 3 test runs x 200 episodes (paper 10 x 2000). It shows the pipeline and the
# report; the paper's numbers need sweeps/paper.yaml.
name: demo
description: RMA3C vs MADDPG on cn, 3 seeds, small budget
algorithms: [rma3c, maddpg]
tasks: [cn]
seeds: 3
train_modes: [noise, chi*]
episodes: 600
d: 0.5
settings:
  warmup_steps: 2048
  buffer_size: 100000
algo_settings:
  rma3c: {gda_steps: 5}
eval: {modes: [none, noise, chi*], episodes: 200, runs: 3}
resources: {cpus_per_trial: 1}
checkpoint_every: 10
