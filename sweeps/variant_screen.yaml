# Issue #32, item 3: new RMA3C variants where the budget screen says the method is weak, screened like the last
# round (sweeps/screen.yaml: 8k episodes, gda_steps 5) under the robust threat model (informative / std) at the
# two budgets the screen's seed 0 leaves open, d = 0.1 and 0.25 std (docs/results/budget_screen/README.md). The
# reason for the variant: in the screen's seed 0 the critic attack (PGD on the policy's own critic) is the worst
# attack on the paper's RMA3C at every budget, 6 to 100 below its learned best response, so the adversary the
# actor trains against misses the strongest perturbations. critic_pgd_steps K makes the actor's attacked term play
# the critic's worst point of the ball instead (rma3c/robust.py:worst_critic_obs); with clean_anchor 0.8 beside it
# (the anchor that made anchor8pgd20 the screened variant) it keeps a clean term. Tested like the budget screen
# (400 x 1 per attack, one 1500-episode best response, the same trainer settings), so its figures compare with the
# screen's row for row; `report --merge` takes chunks of one sweep only, so the group `clean` trains the
# clean MADDPG (once per seed, shared by both budgets) that the margin over the mixture reads.
# Compute (bench_variants: 1.87x the paper's round at 5 GDA steps; anchor8pgd20, 1.98x, trains 8k in 19 min on
# one free core): about 18 min per training on a loaded core (criticpgd3's two seed-0 trainings and their tests
# took 11 min on 2 free cores), 4 per seed plus the clean MADDPG; about 1 h per seed on 2 cores; in chunks:
#   rma3c-ray sweep sweeps/variant_screen.yaml --seeds 1 --out sweeps_out/variant_s1 --num-cpus 2
#   rma3c-ray report sweeps_out/variant_s1/variant_screen --out docs/results/variant_screen/s1
# Status: seed 0 of criticpgd3 done at 87f85dd (docs/results/variant_screen/README.md); seed 0's clean and
# anchor8criticpgd3 groups and seeds 1-2 to run.
name: variant_screen
description: "issue #32 item 3: critic_pgd_steps variants on cn (informative/std), d 0.1 and 0.25, seeds 0-2, 8k episodes"
algorithms: [rma3c]
tasks: [cn]
seeds: [0, 1, 2]
train_modes: [none]
episodes: 8000
d: [0.1, 0.25]
settings: {perturb_scope: informative, d_units: std}
algo_settings: {rma3c: {gda_steps: 5}}
eval: {modes: [none, random-vertex, mad, critic, best-response], episodes: 400, runs: 1, br_episodes: 1500}
resources: {cpus_per_trial: 1, max_concurrent: 2}
checkpoint_every: 20
groups:
  - {name: clean, algorithms: [maddpg]}
  - {name: criticpgd3, algo_settings: {rma3c: {critic_pgd_steps: 3}}}
  - {name: anchor8criticpgd3, algo_settings: {rma3c: {clean_anchor: 0.8, critic_pgd_steps: 3}}}
