# cofine experiment cpu
#
# All four tables of §4 with the embedded Gemma 3 270M at the largest scale that fits in <= 120 min on
# a 2-core CPU. Measured on this 2-core AMX CPU (idle, 2 torch threads, compact prompts ~160 tokens):
# scoring ≈ 0.06 s/prompt, a LoRA step (batch 4) ≈ 1.0 s (1.35 s with one thread), δ inside training
# ≈ 0.07 s/prompt, model load ≈ 5 s. Budget:
#   training: 11 runs (UA, UI, CoFine λ=0.1 x 3 seeds; λ=0.3, 0.5 x 1 seed) x (250 steps ≈ 250 s
#             + 3 δ on 40 M_cal scenarios ≈ 72 s + load) ≈ 11 x 5.5 min ≈ 61 min
#   scoring: 12 models x (120 cal + 120 val x ~8.5 steps + 80 OOD x ~5.6 ≈ 2,490 prompts ≈ 2.5 min) ≈ 30 min
#   ≈ 91 min in all, leaving ~25% headroom. Why these sizes: 3 seeds for the Table 1/2/4 methods as in
#   the paper; λ ablation (Table 3) with one seed (methods.ablation_seeds); eval sets of 120 scenarios
#   (coverage steps of 0.8%); 80 OOD scenarios as in the paper; 250 steps = 1,000 training examples.
# On a machine shared with other jobs add runtime.threads=1 (steadier) and expect it to take longer.
name: cpu
model: embedded
style: compact
data:
  seed: 0
  n_train: 400
  n_cal: 120
  n_val: 120
  n_ood: 80
  n_cal_train: 40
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
    lr: 5.0e-05
    batch_size: 4
    epochs: 10
    steps_per_epoch: 25
  conformal:
    K: 5  # δ at epochs 1 and 6, + the final δ
  curriculum:
    start_epochs: [1, 3, 5, 7]
    retain: [100, 100, 500, 1000]
runtime:
  score_batch_size: 16
