# Paper hyper-parameters (Appendix B) for CoFineLLM fine-tuning (Algorithm 2).
#   cofine train configs/train/default.yaml --method cofine --lambda 0.1 \
#       --train data/babyai-train.jsonl --cal data/babyai-cal.jsonl --out runs/cofine-l0.1
# UA baseline: --method ua (λ = 0); UI baseline (ConfTr): --method ui.
# The paper fine-tunes Gemma3-1B on a GPU; model.name: null is the embedded Gemma 3 270M
# (pass --model google/gemma-3-1b-it or a local folder to use the paper's model).
model:
  name: null
  dtype: auto
  device: null
data:
  train: null
  cal: null
  style: paper
lora:
  r: 16
  alpha: 128          # "LoRA scaling 128" (peft lora_alpha)
  dropout: 0.0
  targets: [q_proj, k_proj, v_proj, o_proj]
optim:
  lr: 5.0e-5
  batch_size: 4
  epochs: 30          # not stated in the paper ("until convergence"); the last phase starts at epoch 21
  steps_per_epoch: null   # one pass over the current phase's pool
  seed: 0
  max_grad_norm: null
method:
  name: cofine
  lam: null          # λ; null = 0.1 for cofine and ui, 0 for ua
  psi: hard           # Appendix B: hard indicator 1(p_y >= delta)
  temperature: 50.0   # only for psi: sigmoid
  beta: 0.1           # ConfTr sharpness (UI)
conformal:
  alpha: 0.05         # 1 - alpha = 0.95
  K: 10               # recompute delta every K epochs
  batch_size: 16
curriculum:
  enabled: true
  start_epochs: [1, 6, 11, 21]
  families: [GoTo, PickUp, PickUpThenGoTo, PutNext]
  retain: [100, 100, 500, 1000]
