# cofine experiment cpu
#
# All four tables of §4 with the embedded Gemma 3 270M on the CPU recipe (base/cpu-recipe.yaml), 3 seeds,
# UA, UI and CoFine λ = 0.1 (λ = 0.3 / 0.5 on seed 0 for Table 3). Warm starts: one cross-entropy (UA)
# run per seed, 600 steps x 8 = 4,800 examples, from which UA, UI and every CoFine λ of that seed branch
# with equal steps (100 x 8 = 800 examples each), so the scenes are learned once per seed instead of once
# per model; the paper preset trains every model from the base. `cofine experiment cpu --plan` estimates
# its time on this machine; measured runs: docs/results/.
include: base/cpu-recipe.yaml
name: cpu
data:
  seed: 0
  n_train: 400
  n_cal: 100
  n_val: 100
  n_ood: 80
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
    epochs: 2
  conformal:
    K: 1  # δ at epochs 1 and 2, + the final δ
warm_start:
  enabled: true
  train:
    optim:
      epochs: 8
      steps_per_epoch: 75
    conformal:
      K: 8  # δ at epoch 1, + the final δ
