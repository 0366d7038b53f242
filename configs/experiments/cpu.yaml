# cofine experiment cpu
#
# All four tables of §4 with the embedded Gemma 3 270M at the largest scale that fits in <= 120 min on
# a 2-core CPU (two sub-runs at a time, one torch thread each). CPU recipe of issue 10 (docs/training.md
# "CPU recipe", each lever measured there; the paper preset keeps Appendix B):
#   - prompt style `focus` (the mission's objects and the cell in front first);
#   - LoRA (r 16, α 128) on all seven linear layers of the top 4 of the 18 decoder layers only: the 14
#     frozen layers below run once per prompt (data/prefix-train, the pre-trained scoring) and every
#     training step and every later scoring runs the top 4 layers on the cached activations;
#   - batch 8, lr 3e-4 with a 20-step warm-up and cosine decay, all families mixed (curriculum off: one
#     family per epoch was no better on the learning-curve set);
#   - warm_start: one cross-entropy (UA) run per seed, 600 steps x 8 = 4,800 examples, from which UA,
#     UI and every CoFine λ of that seed branch with equal steps (100 x 8 = 800 examples each, δ at
#     epochs 1 and 2 + the final δ on 30 M_cal scenarios). The CPU budget goes to learning the scenes
#     once per seed instead of once per model; the paper preset trains every model from the base.
# Before issue 10 this preset trained each of the 11 models for 240 steps x 4 = 960 examples from the
# base with attention LoRA in every layer (104 min) and every model learned only the action prior.
# Measured on 2026-12-15 in a fresh clone: 61 min 10 s wall clock in two invocations (stopped once on
# purpose after the first warm starts and resumed); UA 80.7 % per-step top-1, help 94.0 %, CoFine 92.0 %
# (docs/training.md, "CPU recipe").
name: cpu
model: embedded
style: focus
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
  lora:
    top_layers: 4
    targets: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]
  optim:
    lr: 3.0e-04
    batch_size: 8
    epochs: 2
    steps_per_epoch: 50
    schedule: cosine
    warmup_steps: 20
  conformal:
    K: 1  # δ at epochs 1 and 2, + the final δ
  curriculum: null
warm_start:
  enabled: true
  train:
    optim:
      epochs: 8
      steps_per_epoch: 75
    conformal:
      K: 8  # δ at epoch 1, + the final δ
runtime:
  score_batch_size: 16
  parallel: 2  # two sub-runs at a time, one torch thread each: keeps both cores busy
