# cofine experiment textworld
#
# The larger TextWorld run (a domain the paper did not test): 200 / 80 / 80 games + 40 larger OOD games,
# UA, UI and CoFine (λ = 0.1, 0.3, 0.5) with three seeds, each from a per-seed cross-entropy warm start
# (as the `cpu` preset). Several hours on a 2-core CPU; `cofine experiment textworld --plan` estimates it.
include: base/cpu-recipe.yaml
name: textworld
data:
  distribution: textworld
  seed: 0
  n_train: 200
  n_cal: 80
  n_val: 80
  n_ood: 40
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
warm_start:
  enabled: true
  train:
    optim:
      epochs: 6
train:
  optim:
    epochs: 2
  conformal:
    K: 2
