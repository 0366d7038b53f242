# cofine experiment quick
#
# The README's main job: the embedded Gemma 3 270M, a scale that finishes in <= 20 min on a 2-core CPU,
# prints Table 1 (REPORT.md has all four tables and the plots). One seed, UA vs CoFine(λ = 0.1), no UI.
# Sizes from measured timings on this 2-core AMX CPU (idle, 2 torch threads, compact prompts ~160 tokens):
# scoring ≈ 0.06 s/prompt, a LoRA step (batch 4) ≈ 1.0 s, δ inside training ≈ 0.07 s/prompt.
#   scoring: 3 models x (100 cal + 100 val scenarios x ~8.5 steps + 40 OOD x ~5.6) ≈ 3 x 1,920 prompts ≈ 6 min
#   training: 2 runs x (200 steps + 3 δ on 40 M_cal scenarios) ≈ 2 x 4.7 min ≈ 9.5 min
#   + data (< 5 s) + first-use conversion of the embedded GGUF (≈ 45 s, once) ≈ 16 min in all.
# On a machine shared with other jobs add runtime.threads=1 (steadier) and expect it to take longer:
# measured here with ~5 other jobs running (load 5-9, runtime.threads=1) it took 56 min (scoring
# 6.5-9.7 min per model, training 14-18 min per run); top-1 step accuracy went 11% -> 57%.
name: quick
model: embedded
style: compact
data:
  seed: 0
  n_train: 200
  n_cal: 100
  n_val: 100
  n_ood: 40
  n_cal_train: 40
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
    lr: 5.0e-05
    batch_size: 4
    epochs: 8
    steps_per_epoch: 25
  conformal:
    K: 4  # δ at epochs 1 and 5, + the final δ
  curriculum:
    start_epochs: [1, 3, 5, 7]
    retain: [100, 100, 500, 1000]
runtime:
  score_batch_size: 16
