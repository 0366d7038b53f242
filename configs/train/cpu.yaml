# CPU-scale fine-tuning of the embedded Gemma 3 270M (measured on a 2-core AMX CPU: ~1.4-1.8 s per
# LoRA step at batch 4 x ~160 tokens with one torch thread; ~15 min per run). Paper hyper-parameters
# (Appendix B) except: compact prompts, 8 "epochs" of 50 mini-batches (400 steps, 1,600 step pairs),
# the curriculum's phases every 2 epochs, delta recomputed every K = 3 epochs.
#   cofine data generate --distribution babyai --split train --n 400 --out data/cpu/train.jsonl
#   cofine data generate --distribution babyai --split cal --n 200 --out data/cpu/cal.jsonl
#   cofine train configs/train/cpu.yaml --method cofine --lambda 0.1 \
#       --train data/cpu/train.jsonl --cal data/cpu/cal.jsonl --out runs/cpu-cofine --threads 1
#   cofine train configs/train/cpu.yaml --method ua \
#       --train data/cpu/train.jsonl --cal data/cpu/cal.jsonl --out runs/cpu-ua --threads 1
model:
  name: null          # embedded Gemma 3 270M
  dtype: auto         # bf16 base weights + bf16 autocast where the CPU has AMX/AVX512-BF16
data:
  style: compact      # ~160 tokens per prompt instead of ~520 for the paper style
lora:
  r: 16
  alpha: 128
  dropout: 0.0
  targets: [q_proj, k_proj, v_proj, o_proj]
optim:
  lr: 5.0e-5
  batch_size: 4
  epochs: 8
  steps_per_epoch: 50
  seed: 0
method:
  name: cofine
  lam: null           # 0.1 for cofine/ui, 0 for ua
  psi: hard
conformal:
  alpha: 0.05
  K: 3                # delta at epochs 1, 4, 7 (+ a final calibration)
  batch_size: 16
curriculum:
  enabled: true
  start_epochs: [1, 3, 5, 7]
  families: [GoTo, PickUp, PickUpThenGoTo, PutNext]
  retain: [100, 100, 500, 1000]
