# cofine experiment quick
#
# The README's main job: the embedded Gemma 3 270M on the CPU recipe (base/cpu-recipe.yaml), one seed,
# pre-trained vs UA vs CoFine (λ = 0.1), no UI; 300 steps x 8 = 2,400 class-balanced examples per model.
# Prints Table 1; REPORT.md has all four tables and the plots. `cofine experiment quick --plan` estimates
# its time on this machine; measured runs: docs/results/.
include: base/cpu-recipe.yaml
name: quick
data:
  seed: 0
  n_train: 200
  n_cal: 80
  n_val: 80
  n_ood: 40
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
    epochs: 6
    # every expert action equally likely in each mini-batch: over three training seeds, help -4.5 pts
    # [-8.2, -0.6] (UA) and -4.8 [-9.9, -0.2] (CoFine), sets 1.6-1.7 actions smaller than with uniform
    # passes, and "pick up" learned (docs/results/balanced-sampling.md); the cpu preset's warm starts
    # keep uniform passes until measured
    sampling: balanced
  conformal:
    K: 3  # δ at epochs 1 and 4, + the final δ
