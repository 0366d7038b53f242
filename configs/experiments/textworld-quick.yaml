# cofine experiment textworld-quick
#
# TextWorld, a domain the paper did not test (cofine.textworld): games of the cooking, treasure and simple
# challenges, the admissible commands as options (K varies per step, at most 26), TextWorld's expert plan.
# The embedded Gemma 3 270M on the CPU recipe (base/cpu-recipe.yaml), one seed: pre-trained vs UA vs CoFine
# (λ = 0.1), no UI; 60 steps x 8 = 480 examples per model. Table 4's OOD split holds larger games of the
# same challenges. Needs the textworld extra (scripts/setup.sh). Measured: docs/results/textworld-quick.md.
include: base/cpu-recipe.yaml
name: textworld-quick
data:
  distribution: textworld
  seed: 0
  n_train: 30
  n_cal: 30  # the smallest M_cal with k <= n at 1−α = 0.96 is 24
  n_val: 30
  n_ood: 9
  n_cal_train: 20  # >= 19: k <= D at 1−α = 0.95 for δ inside fine-tuning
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
    epochs: 3
    steps_per_epoch: 20
    warmup_steps: 10
  conformal:
    K: 2  # δ at epochs 1 and 3, + the final δ
