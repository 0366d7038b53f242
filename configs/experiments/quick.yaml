# cofine experiment quick
#
# The README's main job: the embedded Gemma 3 270M at a scale that finishes in <= 20 min on a 2-core CPU;
# prints Table 1 (REPORT.md has all four tables and the plots). One seed, UA vs CoFine(λ = 0.1), no UI.
# CPU recipe (issue 10, docs/training.md "CPU recipe", each lever measured there): prompt style `focus`
# (the mission's objects and the cell in front first), LoRA (r 16, α 128) on all seven linear layers of
# the top 4 of the 18 decoder layers only, so the 14 frozen layers below run once per prompt
# (data/prefix-train and the first scoring fill prefix-cache/, every training step and every later
# scoring runs the top 4 layers only); batch 8, lr 3e-4 with a 20-step warm-up and cosine decay, all
# families mixed from the start (curriculum off: one family per epoch was no better on the learning-curve
# set), δ every K = 3 epochs on 30 M_cal scenarios.
# 300 steps x 8 = 2,400 examples per model (the pre-issue-10 preset: 120 x 4 = 480).
# Measured on 2026-12-15 in a fresh clone (2-core CPU, two sub-runs at a time): 14 min 49 s (set-up 63 s
# before it); UA 68.3 % per-step top-1 on validation, help 98.4 % (docs/training.md, "CPU recipe").
name: quick
model: embedded
style: focus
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
  lora:
    top_layers: 4
    targets: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]
  optim:
    lr: 3.0e-04
    batch_size: 8
    epochs: 6
    steps_per_epoch: 50
    schedule: cosine
    warmup_steps: 20
  conformal:
    K: 3  # δ at epochs 1 and 4, + the final δ
  curriculum: null
runtime:
  score_batch_size: 16
  parallel: 2  # two sub-runs at a time, one torch thread each: keeps both cores busy
