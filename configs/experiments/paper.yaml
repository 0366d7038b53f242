# cofine experiment paper
#
# The paper's §4 at its own sizes (4,000 / 400 / 400 scenarios from D, 80 from D′; Appendix B
# hyper-parameters: Adam lr 5e-5, batch 4, LoRA r16 / scaling 128, 1−α = 0.95, δ every K = 10 epochs,
# curriculum phases at epochs [1, 6, 11, 21] retaining [100, 100, 500, 1000]) for a GPU.
# Model: Gemma3-1B when its weights are at hand, else the embedded Gemma 3 270M:
#   - a local folder:            cofine experiment paper model=/path/to/gemma-3-1b-it
#   - in the Hugging Face cache: huggingface-cli download google/gemma-3-1b-it   (gated: accept the licence)
#   - neither: falls back to `fallback_model` (embedded) and says so; fallback_model=null makes it an error.
name: paper
model: google/gemma-3-1b-it
fallback_model: embedded
style: paper
data:
  seed: 0
  n_train: 4000
  n_cal: 400
  n_val: 400
  n_ood: 80
methods:
  pretrained: true
  ua: true
  ui: true
  cofine_lambdas: [0.1, 0.3, 0.5]
  main_lambda: 0.1
  seeds: [0, 1, 2]
eval:
  coverage: 0.95
  table2_coverages: [0.85, 0.90, 0.96]
train:
  optim:
    lr: 5.0e-05
    batch_size: 4
    epochs: 30
  conformal:
    K: 10
  curriculum:
    start_epochs: [1, 6, 11, 21]
    retain: [100, 100, 500, 1000]
runtime:
  score_batch_size: 32
