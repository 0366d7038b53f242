# cofine experiment cpu
#
# All four tables of §4 with the embedded Gemma 3 270M at the largest scale that fits in <= 120 min on
# a 2-core CPU. Costs measured here on 2026-12-12 (idle, compact prompts ~160 tokens, two sub-runs at a
# time with one torch thread each, runtime.parallel: 2): in the quick preset a training run of 120 steps
# took 6.5-6.8 min and scoring 1,580 prompts 3.0-3.3 min per model; the same sub-runs one at a time with
# 2 threads took about as long each, so two at a time nearly doubles throughput (quick: 12.8 vs 20.7 min).
# Budget (process minutes, then / ~1.8 for two at a time):
#   training: 11 runs (UA, UI, CoFine λ=0.1 x 3 seeds; λ=0.3, 0.5 x 1 seed) x (240 steps ≈ 9.5 min
#             + 3 δ on 30 M_cal scenarios ≈ 1.3 min + load) ≈ 11 x 11 min ≈ 121 min
#   scoring: 12 models x (100 cal + 100 val scenarios x ~8.5 steps + 80 OOD x ~5.6 ≈ 2,150 prompts
#            ≈ 3.6 min) ≈ 43 min
#   ≈ 164 process minutes ≈ 90 min wall clock (`cofine experiment cpu --plan` prints the estimate).
# Why these sizes: the 11 trained models are the paper's (3 seeds for the Table 1/2/4 methods; the λ
# ablation of Table 3 with one seed, methods.ablation_seeds), so the 120 min go first to them; 80 OOD
# scenarios as in the paper; eval sets of 100 scenarios (coverage in steps of 1%); 240 steps = 960
# training examples per run (the run of 2026-12-12 with 160 steps, one sub-run at a time, took 128 min).
# lr 2e-4 instead of the paper's 5e-5: with so few steps it reached 60.3% top-1 per step in 200 steps vs
# 56.8% at 5e-5 (the quick preset's data, UA; set size 4.665 vs 4.648 at 1−α = 0.95).
# Measured end to end on 2026-12-12, idle: 104 min 12 s wall clock (195 min summed over 28 sub-runs;
# training 11.1-13.5 min per run, scoring 3.8-5.2 min per model).
# On a machine shared with other jobs add runtime.parallel=1 runtime.threads=1 and expect it to take longer.
name: cpu
model: embedded
style: compact
data:
  seed: 0
  n_train: 400
  n_cal: 100
  n_val: 100
  n_ood: 80
  n_cal_train: 30
methods:
  pretrained: true
  ua: true
  ui: true
  cofine_lambdas: [0.1, 0.3, 0.5]
  main_lambda: 0.1
  seeds: [0, 1, 2]
  ablation_seeds: [0]
eval:
  coverage: 0.95
  table2_coverages: [0.85, 0.90, 0.96]
train:
  optim:
    lr: 2.0e-04
    batch_size: 4
    epochs: 8
    steps_per_epoch: 30
  conformal:
    K: 4  # δ at epochs 1 and 5, + the final δ
  curriculum:
    start_epochs: [1, 3, 5, 7]
    retain: [100, 100, 500, 1000]
runtime:
  score_batch_size: 16
  parallel: 2  # two sub-runs at a time, one torch thread each: keeps both cores busy
