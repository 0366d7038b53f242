# cofine experiment smoke
#
# The whole §4 pipeline (data, pre-trained, UA/UI/CoFine x seeds, Tables 1-4, REPORT.md, plots) on the
# tiny random-weight model and a handful of scenarios, in well under 2 minutes on 2 CPU cores. The test
# suite runs it (tests/experiments/test_experiment_smoke.py). Its numbers say nothing about the method.
name: smoke
model: tiny
style: compact
data:
  seed: 0
  n_train: 8
  n_cal: 24  # the smallest M_cal with k <= D at every 1−α of Tables 1-4 (0.96: k = 24)
  n_val: 12
  n_ood: 8
methods:
  seeds: [0, 1, 2]
  cofine_lambdas: [0.1, 0.3, 0.5]
  main_lambda: 0.1
eval:
  coverage: 0.95
  table2_coverages: [0.85, 0.90, 0.96]
  curve_step: 0.01
train:
  optim:
    lr: 1.0e-3
    epochs: 2
    steps_per_epoch: 2
  curriculum: null
runtime:
  score_batch_size: 32
  threads: 1  # the tiny model gains nothing from more; robust on a busy machine
