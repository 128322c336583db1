# Issue #14, step 2: the screen's best-response leader among the variants (anchorsmooth: clean_anchor 0.5 +
# smooth_weight 5) against MADDPG on two more seeds, same budget as sweeps/screen.yaml (8k episodes,
# gda_steps 5, tested 400 episodes x 2 runs, best response 1500 episodes). Seed 0 is screen.yaml's. (The paper's
# RMA3C is left out here for time: add {name: paper} to the groups to repeat it too.)
name: screen_seeds
description: screen.yaml's leaders on seeds 1 and 2
algorithms: [rma3c]
tasks: [cn]
seeds: [1, 2]
train_modes: [none]
episodes: 8000
d: 1.0
algo_settings: {rma3c: {gda_steps: 5}}
eval: {modes: [none, noise, chi*, best-response], episodes: 400, runs: 2, br_episodes: 1500}
resources: {cpus_per_trial: 1, max_concurrent: 2}
checkpoint_every: 20
groups:
  - {name: anchorsmooth, algo_settings: {rma3c: {clean_anchor: 0.5, smooth_weight: 5.0}}}
  - {name: maddpg, algorithms: [maddpg], eval: {modes: [none, noise, best-response]}}
  # the second screen's leaders (smoothness against PGD's worst case of the ball; README):
  #   --groups anchorpgd50, --groups anchor8pgd20
  - {name: anchorpgd50, algo_settings: {rma3c: {clean_anchor: 0.5, smooth_weight: 50.0, smooth_pgd_steps: 3}}}
  - {name: anchor8pgd20, algo_settings: {rma3c: {clean_anchor: 0.8, smooth_weight: 20.0, smooth_pgd_steps: 3}}}
