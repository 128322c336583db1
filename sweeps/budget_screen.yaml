# Issue #32, item 1: the budget screen. On cn with the robust threat model (informative / std: the dead comm
# channel left out, d in units of each coordinate's std), at d in {0.05, 0.1, 0.25, 0.5}: MADDPG, MADDPG w/ N,
# M3DDPG, MAPPO, RMA3C (the paper's, gda_steps 5) and the screened variant anchor8pgd20, seeds 0-2, the screen's
# budget (8k episodes, gda_steps 5), tested under the suite's per-state attacks plus one 1500-episode best
# response. Read off: the budget(s) where MADDPG's worst case loses a third or more of its clean margin over the
# random policy (-678.1 on cn); the headline (sweeps/frontier.yaml, to write) runs there.
#
# Compute plan (measured on 2 cores, two jobs at once): an 8k training takes MADDPG 6 min, anchor8pgd20 19 min
# (M3DDPG and the paper's RMA3C at gda_steps 5 between the two; MAPPO below MADDPG); the threat suite's seed-0
# chunk (6 trials, modes none, noise, random-vertex, mad, critic, best-response at 400 x 2) spent about 30 of
# its 75 min on tests, about 10 CPU-min per trial. What is cut, and why:
# - each clean baseline (MADDPG, M3DDPG, MAPPO under none) is trained once per seed, not once per budget: it
#   reads no budget (the sweep shares it, spec.share_trainings): 15 trainings per seed instead of 24;
# - the screen tests 400 x 1 episodes per attack (the headline: 2000 x 10) and leaves out uniform noise
#   (random-vertex, the corners of the same box, is the stronger random attack): it only has to find where
#   attacks matter;
# - the best response is one restart of 1500 episodes, as the issue asks of the screen. The budget curve
#   (docs/results/br_budget) says that is weak: the replay warm-up takes 1024 of them, and against MADDPG at
#   d = 0.25 std it reached -569.9 (threat suite, seed 0) where 20k episodes reach -686.3. A 20k one costs
#   about 21 CPU-min, and 24 trials per seed would add 8 h per seed. So the screen's worst case is mostly its
#   per-state attacks (critic, mad), which at 0.1-0.25 std were the worst case in the threat suite; the
#   headline uses the curve's 20k (sweeps/threat_suite.yaml).
# Estimate: per seed about 200 CPU-min of training and 24 trials x ~6 CPU-min of tests, about 3 h on 2 cores;
# the three seeds about 9 h in three chunks (--seeds 0, 1, 2), each run in the background with --resume:
#   rma3c-ray sweep sweeps/budget_screen.yaml --seeds 0 --out sweeps_out/screen_s0 --num-cpus 2
#   rma3c-ray report sweeps_out/screen_s0/budget_screen --out docs/results/budget_screen/s0
#   rma3c-ray report --merge docs/results/budget_screen/s*/trials.json --out docs/results/budget_screen/merged
# Status: not started.
name: budget_screen
description: "issue #32: where attacks matter on cn (informative/std), d in 0.05-0.5, six methods, seeds 0-2, 8k episodes"
tasks: [cn]
seeds: [0, 1, 2]
episodes: 8000
d: [0.05, 0.1, 0.25, 0.5]
settings: {perturb_scope: informative, d_units: std}
algo_settings: {rma3c: {gda_steps: 5}}
eval: {modes: [none, random-vertex, mad, critic, best-response], episodes: 400, runs: 1, br_episodes: 1500}
resources: {cpus_per_trial: 1, max_concurrent: 2}
checkpoint_every: 20
groups:
  - {name: clean, algorithms: [maddpg, m3ddpg, mappo], train_modes: [none]}
  - {name: noise, algorithms: [maddpg], train_modes: [noise]}
  - {name: paper, algorithms: [rma3c]}
  - name: anchor8pgd20
    algorithms: [rma3c]
    algo_settings: {rma3c: {clean_anchor: 0.8, smooth_weight: 20.0, smooth_pgd_steps: 3}}
