# The CPU recipe that the `quick` and `cpu` presets include (`include: base/cpu-recipe.yaml`); a preset's
# own keys override these. Why each choice: docs/training.md, "CPU recipe"; the measurements behind
# them: docs/results/cpu-recipe-ablations.md.
#   - the embedded Gemma 3 270M with `focus` prompts (the mission's objects and the cell in front first);
#   - LoRA (r 16, α 128) on all seven linear layers of the top 4 of the 18 decoder layers only: the 14
#     frozen layers below run once per prompt (data/prefix-train, the pre-trained scoring), every training
#     step and every later scoring runs the top 4 layers on the cached activations;
#   - batch 8, lr 3e-4 with a 20-step warm-up and cosine decay, 50 steps per epoch, all families mixed from
#     the start (curriculum off);
#   - δ inside fine-tuning on the first 30 M_cal scenarios;
#   - shared prefixes: every forward runs a batch's shared first tokens (a scenario's header, mission and
#     start of the observation) once; equal to the plain path up to fp32 rounding, and `quick`'s Table 1
#     did not move (docs/results/share-prefix-quick.md);
#   - two sub-runs at a time with one torch thread each, which keeps two cores busy.
model: embedded
style: focus
share_prefix: true
data:
  n_cal_train: 30
train:
  lora:
    top_layers: 4
    targets: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]
  optim:
    lr: 3.0e-04
    batch_size: 8
    steps_per_epoch: 50
    schedule: cosine
    warmup_steps: 20
  curriculum: null
runtime:
  score_batch_size: 16
  parallel: 2
