# cofine experiment quick
#
# The README's main job: the embedded Gemma 3 270M, a scale that finishes in <= 20 min on a 2-core CPU,
# prints Table 1 (REPORT.md has all four tables and the plots). One seed, UA vs CoFine(λ = 0.1), no UI.
# Sizes from costs measured here on 2026-12-12 (idle, 2 torch threads, compact prompts ~160 tokens):
# scoring ≈ 0.08 s/prompt, a LoRA step at batch 4 ≈ 1.9 s.
#   scoring: 3 models x (80 cal + 80 val scenarios x ~8.5 steps + 40 OOD x ~5.6) ≈ 3 x 1,580 prompts ≈ 6.3 min
#   training: 2 runs x (120 steps ≈ 230 s + 3 δ on 30 M_cal scenarios ≈ 70 s + load) ≈ 2 x 5.2 min
#   + data (< 5 s) + first-use conversion of the embedded GGUF (≈ 50 s, once) ≈ 17-18 min in all.
# lr 2e-4 (the paper's GPU value is 5e-5): at 200 steps it gave 60.3% top-1 per step vs 56.8%.
# runtime.parallel: 2 runs two sub-runs at a time with one torch thread each (a 2-thread process kept the
# 2 cores only ~60% busy; a 1-thread training run is about as fast as a 2-thread one).
# Measured end to end on 2026-12-12 in fresh clones, idle: 12 min 47 s and 13 min 32 s (one sub-run at a
# time with 2 threads: 20 min 42 s).
# On a machine shared with other jobs add runtime.parallel=1 runtime.threads=1 and expect it to take longer.
name: quick
model: embedded
style: compact
data:
  seed: 0
  n_train: 200
  n_cal: 80
  n_val: 80
  n_ood: 40
  n_cal_train: 30
methods:
  pretrained: true
  ua: true
  ui: false
  cofine_lambdas: [0.1]
  main_lambda: 0.1
  seeds: [0]
eval:
  coverage: 0.95
  table2_coverages: [0.85, 0.90, 0.96]
train:
  optim:
    lr: 2.0e-04
    batch_size: 4
    epochs: 6
    steps_per_epoch: 20
  conformal:
    K: 3  # δ at epochs 1 and 4, + the final δ
  curriculum:
    start_epochs: [1, 2, 4, 5]
    retain: [100, 100, 500, 1000]
runtime:
  score_batch_size: 16
  parallel: 2  # two sub-runs at a time, one torch thread each: keeps both cores busy
