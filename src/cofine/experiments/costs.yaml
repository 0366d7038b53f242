# The a-priori costs behind `cofine experiment --plan` and the estimate the run prints first.
#
# Each row: rough seconds per unit for one of two sub-runs at a time (one torch thread each) with the
# embedded 270M. Units:
#   prompt       one focus prompt through every layer (pre-trained scoring, the frozen-prefix pass)
#   prompt_top   one prompt through the top 4 layers over cached activations (fine-tuned scoring, δ)
#   example      one training example with LoRA in every layer
#   example_top  one training example with LoRA on the top 4 layers over cached activations
#   scenario     one generated scenario
# `sweep.a_priori_row` picks the row: the device, on a CPU the dtype `auto` resolves to, and in fp32
# whether torch's CPU kernels use AVX-512. `provenance` says where each row's figures come from (and
# `checked`, where a later run tested the row, is printed with the estimate); the runs themselves are
# written up in docs/results/. The sweep's own ETA is measured, never these.
rows:
  cpu-bf16:
    prompt: 0.13
    prompt_top: 0.04
    example: 0.5
    example_top: 0.2
    scenario: 0.005
    provenance:
      cpu: Intel Xeon with AMX (amx_bf16), 2 cores; bf16
      date: "2026-12-15"
      run: "cofine experiment quick in a fresh clone (docs/results/quick-bf16-amx.md)"
      measured: >-
        pre-trained scoring 0.145 s and frozen prefix 0.109 s per prompt, top 4 layers 0.038 s;
        4.4-5.3 examples/s on the top 4 layers, ~2 examples/s with LoRA in every layer
  cpu-fp32:
    prompt: 0.73
    prompt_top: 0.165
    example: 2.2
    example_top: 0.48
    scenario: 0.005
    provenance:
      cpu: 2-core VM with AVX-512 (avx512f) but no native bf16; fp32
      date: "2026-12-17"
      run: "the GoTo + PickUp 3-seed run (docs/results/goto-pickup-3-seeds.md)"
      measured: >-
        frozen prefix 0.674 s and pre-trained scoring 0.788 s per prompt, δ on 178 prompts 29.4 s
        (0.165 s each), 2.05-2.16 examples/s on the top 4 layers; LoRA in every layer 4.68x slower
        than the top 4 (bench/bench_training.py on the same VM)
  cpu-fp32-avx2:
    prompt: 1.17
    prompt_top: 0.4
    example: 4.7
    example_top: 1.0
    scenario: 0.005
    provenance:
      cpu: AMD EPYC (family 23), 2 cores, AVX2 without AVX-512; fp32
      date: "2026-12-17"
      run: "the GoTo + PickUp λ = 0.3 run (docs/results/goto-pickup-lambda-0.3.md), fitted to its sub-runs"
      measured: >-
        frozen prefix 1.045 s and pre-trained scoring 1.306 s per prompt, δ on 178 prompts 46-87 s
        (0.26-0.49 s each), fine-tuned scoring 0.33-0.42 s per prompt, 0.79-1.36 examples/s per epoch
        on the top 4 layers; LoRA in every layer 4.65x slower than the top 4 (bench/bench_training.py
        --style focus --threads 1 on that CPU: 0.27 against 1.26 examples/s)
      checked: >-
        AVX2 CPUs differ 2x or more: quick took 1 h 51 min on a family-23 EPYC (2026-12-17,
        docs/results/quick-fp32-avx2.md), where --plan said ~88 min, and 33 min with shared prefixes
        on an idle family-25 EPYC (2026-12-18, docs/results/quick-fp32-zen3-shared.md), where --plan
        said ~79 min and --plan --measure ~32
  cuda:
    prompt: 0.01
    prompt_top: 0.005
    example: 0.04
    example_top: 0.02
    scenario: 0.005
    provenance:
      cpu: any, with a CUDA GPU
      date: "2026-12-16"
      run: none
      measured: not measured (no timed GPU run of cofine is recorded); an order-of-magnitude guess
  tiny:
    prompt: 0.004
    prompt_top: 0.004
    example: 0.0125
    example_top: 0.0125
    scenario: 0.005
    provenance:
      cpu: any (the tiny random-weight test model)
      date: "2026-12-16"
      run: none recorded
      measured: >-
        not from a recorded measurement; with it `smoke --plan` says ~1 min, and smoke took 107 s in the
        fresh-clone test suite on the fp32 VM (2026-12-16)
# TextWorld (data.distribution: textworld) on top of a row: its prompts are longer than the focus prompts the
# rows were measured on, so prompt and example costs are scaled; a game not in the game cache costs
# `game` seconds of CPU to make (a cached one `cached_game`).
textworld:
  prompt_scale: 2.0
  game: 12.0
  cached_game: 0.4
  provenance:
    cpu: 2-core VM without AVX-512 or native bf16, shared with other jobs
    date: "2026-12-18"
    measured: >-
      365 Gemma tokens per step on average (cooking 377, simple 430, treasure 181; 28 steps of 6
      validation games) against ~185 for a focus prompt; tw-make + compile 6.5 s (treasure hunter) to
      13-27 s (cooking, simple) per game on one core, replaying a cached game ~0.3 s
# share_prefix: true (a batch's shared first tokens run once): the factors on the rows' prompt costs
share_prefix:
  prompt_scale: 0.77
  prompt_top_scale: 0.9
  provenance:
    cpu: AMD EPYC (family 23), 2 cores, AVX2 without AVX-512; fp32, shared with other jobs
    date: "2026-12-18"
    measured: >-
      bench/bench_scoring.py, 49 focus prompts of 5 val scenarios: the frozen layers 1.30-1.32x faster
      with shared prefixes in three runs, the top layers over cached states 1.01-1.20x, whole-model
      scoring 1.07-1.27x; 15-24 % fewer tokens run (docs/results/bench-scoring-fp32.md)
