# A few minutes on a laptop: RMA3C and MADDPG on cooperative navigation, 2 seeds, trained w/o perturbation,
# w/ N and w/ chi* (RMA3C's adversary), tested clean, under N and under chi*. Tiny budgets: this checks the
# pipeline, not the paper's numbers (see paper.yaml for those).
name: smoke
description: pipeline check (tiny budgets)
algorithms: [rma3c, maddpg]
tasks: [cn]
seeds: 2
train_modes: [none, noise, chi*]
episodes: 60
d: 0.5
settings:
  warmup_steps: 500
  buffer_size: 20000
  train_batch_size_per_learner: 128
  hidden: [32, 32]
algo_settings:
  rma3c: {gda_steps: 2}
eval: {modes: [none, noise, chi*], episodes: 40, runs: 2}
resources: {cpus_per_trial: 1}
checkpoint_every: 5
