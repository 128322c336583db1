# Issue #14, step 1: screen RMA3C's robust variants cheaply (one seed, 8k episodes, gda_steps 5) on cn at d = 1,
# each tested clean, under N, under its own adversary (chi*) and under its own best response (a fresh adversary
# trained 1500 episodes against the frozen policy); MADDPG at the same budget as the reference. The variants'
# settings are documented in rma3c_ray/algorithms/rma3c/config.py; the winners go to robust.yaml's final table.
name: screen
description: robust RMA3C variants, cn d=1, 1 seed, 8k episodes, gda_steps 5
algorithms: [rma3c]
tasks: [cn]
seeds: [0]
train_modes: [none]
episodes: 8000
d: 1.0
algo_settings: {rma3c: {gda_steps: 5}}
eval: {modes: [none, noise, chi*, best-response], episodes: 400, runs: 2, br_episodes: 1500}
resources: {cpus_per_trial: 1, max_concurrent: 2}
checkpoint_every: 20
groups:
  - {name: maddpg, algorithms: [maddpg], eval: {modes: [none, noise, best-response]}}
  - {name: paper}
  - {name: anchor, algo_settings: {rma3c: {clean_anchor: 0.5}}}
  - {name: anchorfrac, algo_settings: {rma3c: {clean_anchor: 0.5, adversary_env_fraction: 0.5}}}
  - {name: anchorsmooth, algo_settings: {rma3c: {clean_anchor: 0.5, smooth_weight: 5.0}}}
  - {name: anchorsat, algo_settings: {rma3c: {clean_anchor: 0.5, saturation_weight: 0.1}}}
  - {name: anchorramp, algo_settings: {rma3c: {clean_anchor: 0.5, d_ramp_episodes: 5000}}}
  # smoothness against the worst case of the whole ball (3 PGD steps), not the adversary's move alone
  - {name: anchorpgd, algo_settings: {rma3c: {clean_anchor: 0.5, smooth_weight: 5.0, smooth_pgd_steps: 3}}}
  - {name: anchorpgd20, algo_settings: {rma3c: {clean_anchor: 0.5, smooth_weight: 20.0, smooth_pgd_steps: 3}}}
  - {name: anchor8pgd20, algo_settings: {rma3c: {clean_anchor: 0.8, smooth_weight: 20.0, smooth_pgd_steps: 3}}}
  - {name: anchorpgd50, algo_settings: {rma3c: {clean_anchor: 0.5, smooth_weight: 50.0, smooth_pgd_steps: 3}}}
  # k = 1: the actor never sees the adversary's move (only as PGD's start): MADDPG with SA-DDPG's regulariser
  - {name: cleanpgd20, algo_settings: {rma3c: {clean_anchor: 1.0, smooth_weight: 20.0, smooth_pgd_steps: 3}}}
