# Issue #14's evidence on cn at the paper's budget d = 1: is RMA3C both good and robust? (README, "RMA3C at the paper's d = 1")
# Every row trains 30k episodes (the same budget for each; the paper trains 100k) over 5 seeds and is tested
# 2000 episodes x 10 runs: clean, under N, under its own adversary (RMA3C rows; with N first: the authors'
# "RMA3C w/ N"), under chi* = the adversary of the paper-RMA3C run of the same seed, and under its own
# best-response adversary (a fresh RMA3C adversary trained 5000 episodes against the frozen policy).
# Rows: MADDPG and RMA3C as in the paper (config defaults = the paper's table), RMA3C with the authors' preset,
# and the robust variant: the screens' most robust RMA3C row that still reads its observations
# (sweeps/screen.yaml + screen_seeds.yaml, "anchor8pgd20": clean_anchor 0.8, smooth_weight 20 against PGD's
# worst case of the ball; over 3 seeds at 8k episodes best response -674 against MADDPG's -953, clean -633
# against -539; README). Its learner round costs 2.28x the paper's (benchmarks/bench_variants.py).
# A seed of all groups takes about 3 h on 2 cores (an RMA3C training 75 min, its 6 tests + best response
# ~25 min): run the sweep in chunks, one per sitting, commit each chunk's report, and merge them:
#   rma3c-ray sweep sweeps/robust.yaml --seeds 2 --out sweeps_out/robust_s2
#   rma3c-ray report sweeps_out/robust_s2/robust --out docs/results/robust/s2
#   rma3c-ray report --merge docs/results/robust/s*/trials.json --out docs/results/robust/merged
# A chunk of some groups (--groups paper,authors) must hold the group of its chi* tests (paper), or take those
# adversaries from an earlier chunk's copies: commit them after a paper chunk,
#   mkdir -p docs/results/robust/chi && cp -r sweeps_out/robust_s2/robust/chi/* docs/results/robust/chi/
# and run a variant chunk on them (two seeds at once on 2 cores):
#   rma3c-ray sweep sweeps/robust.yaml --seeds 2,3 --groups variant --chi-from docs/results/robust/chi \
#     --out sweeps_out/robust_v23
# or, for seeds whose paper chunk kept no copy, train those RMA3C runs again for chi* alone (no tests, not reported):
#   rma3c-ray sweep sweeps/robust.yaml --seeds 0,1 --groups variant --train-chi --out sweeps_out/robust_v01
# Done so far: docs/results/robust/s0_paper_authors ... s4_paper_authors (seeds 0-4, groups paper and authors;
# merged in docs/results/robust/merged); chi* copies: docs/results/robust/chi/ (seeds 2, 3, 4 from their paper
# chunks; seeds 0 and 1 retrained with --train-chi); the variant row's seeds 2 and 3 (docs/results/robust/v23_variant,
# --seeds 2,3 --groups variant --chi-from docs/results/robust/chi; 95 min) and 4 and 0 (v40_variant, --seeds 4,0
# the same way; 122 min) and 1 (v1_variant, --seeds 1 --groups variant --train-chi --chi-from
# docs/results/robust/chi; 134 min; its retrained chi* copy added to docs/results/robust/chi). All 5 seeds of
# every row are in; merged in docs/results/robust/merged (README: the table and the frontier).
name: robust
description: MADDPG and RMA3C (paper, authors' preset, robust variant) on cn at d = 1, 5 seeds, 30k episodes
algorithms: [rma3c]
tasks: [cn]
seeds: 5
train_modes: [none]
episodes: 30000
d: 1.0
chi_group: paper
eval:
  modes: [none, noise, own, noise+own, chi*, best-response]
  episodes: 2000
  runs: 10
  br_episodes: 5000
resources: {cpus_per_trial: 1}
checkpoint_every: 20
groups:
  - {name: paper, algorithms: [maddpg, rma3c]}
  - {name: authors, settings: {preset: authors}}
  - {name: variant, algo_settings: {rma3c: {clean_anchor: 0.8, smooth_weight: 20.0, smooth_pgd_steps: 3}}}
