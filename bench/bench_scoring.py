"""Scoring benchmark: cofine's Scorer vs a naive transformers loop, same prompts, one run.

Naive baseline: one prompt at a time, fp32 weights, ``model(...).logits`` (full-vocabulary logits at
every position), softmax over the six option tokens at the last position. cofine: length-sorted
batches, decoder body once, option rows of the LM head at the answer position only, bf16 weights
(where the CPU has native bf16), inference mode. Both run on the embedded Gemma 3 270M, interleaved
batch by batch so a change in machine load hits both alike. Also prints this machine's measured
bf16 matmul throughput and the roofline it implies for the scorer.

    python bench/bench_scoring.py --n 64     # --no-compile skips the torch.compile'd scorer (compiling: minutes)
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # idle OpenMP threads sleep (shared CPU); both sides

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def matmul_tflops(dtype: torch.dtype, device: torch.device, n: int = 2048, reps: int = 5) -> float:
    a, b = torch.randn(n, n, dtype=dtype, device=device), torch.randn(n, n, dtype=dtype, device=device)
    a @ b  # warm-up
    sync(device)
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        sync(device)
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e12


def bench_prompts(n: int, style: str, seed: int) -> list[str]:
    from cofine.envs import generate_dataset
    from cofine.prompts import scenario_prompts

    prompts: list[str] = []
    k = max(2, n // 6)
    while len(prompts) < n:
        records, _ = generate_dataset("babyai", "val", k, seed=seed, workers=1, progress=False)
        prompts = [p for r in records for p in scenario_prompts(r, style)]
        k *= 2
    return prompts[:n]


def naive_scores(model, tokenizer, prompts: list[str], option_ids: torch.Tensor) -> np.ndarray:
    """The baseline: per prompt a full forward with full-vocabulary logits at every position."""
    rows = []
    with torch.no_grad():
        for p in prompts:
            enc = tokenizer(p + " ", return_tensors="pt").to(model.device)
            logits = model(**enc).logits  # (1, T, V) — every position, all 262,144 tokens
            rows.append(torch.softmax(logits[0, -1, option_ids].float(), dim=-1).cpu().numpy())
    return np.stack(rows)  # (N, 6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=64, help="prompts (default 64)")
    ap.add_argument("--style", default="paper", help="prompt style (default paper)")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    ap.add_argument(
        "--no-compile", action="store_true", help="skip the torch.compile'd scorer (saves minutes)"
    )
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from transformers import AutoModelForCausalLM

    from cofine.scoring import Scorer, cpu_supports_bf16, embedded_dir, encode_prompts, load_model

    loaded = load_model()  # cofine default policy (bf16 weights on this CPU)
    dev = loaded.device
    bf16_peak, fp32_peak = matmul_tflops(torch.bfloat16, dev), matmul_tflops(torch.float32, dev)
    print(
        f"machine: {dev}, {torch.get_num_threads()} torch threads, native bf16: {cpu_supports_bf16()}, "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}, load avg {os.getloadavg()[0]:.1f}"
    )
    print(f"matmul 2048^3: bf16 {bf16_peak:.2f} TFLOP/s, fp32 {fp32_peak:.2f} TFLOP/s")

    prompts = bench_prompts(args.n, args.style, args.seed)
    exact = load_model(dtype="fp32")  # cofine's path with the baseline's fp32 weights: same numbers?
    naive = AutoModelForCausalLM.from_pretrained(str(embedded_dir()), dtype=torch.float32).to(dev).eval()
    tok, option_ids = loaded.tokenizer, loaded.option_ids
    lengths = [len(s) for s in encode_prompts(tok, prompts, " ")]
    n_tok = sum(lengths)
    print(
        f"{len(prompts)} {args.style} prompts, {n_tok} tokens (mean {n_tok / len(prompts):.0f}, max {max(lengths)}); "
        f"model {loaded.identity}"
    )

    contenders = {
        "cofine": Scorer(loaded, args.batch_size, progress=False),
        "cofine-fp32": Scorer(exact, args.batch_size, progress=False),
    }
    if not args.no_compile:
        # its own copy: compile=True compiles the decoder layers in place
        contenders["cofine-compiled"] = Scorer(load_model(), args.batch_size, progress=False, compile=True)
    for name, sc in contenders.items():  # warm-up (one-time allocation; compilation for --compile)
        t = time.perf_counter()
        sc.score_prompts(prompts[: args.batch_size])
        print(f"warm-up {name}: {time.perf_counter() - t:.1f}s")
    naive_scores(naive, tok, prompts[:1], option_ids)

    times = {"naive": 0.0, **{k: 0.0 for k in contenders}}
    probs: dict[str, list[np.ndarray]] = {k: [] for k in times}
    order = sorted(range(len(prompts)), key=lambda i: -lengths[i])  # what the scorer would batch together
    for start in range(0, len(order), args.batch_size):
        chunk = [prompts[i] for i in order[start : start + args.batch_size]]
        for name, fn in [
            ("naive", lambda c: naive_scores(naive, tok, c, option_ids)),
            *[(k, sc.score_prompts) for k, sc in contenders.items()],
        ]:
            sync(dev)
            t = time.perf_counter()
            probs[name].append(fn(chunk))
            sync(dev)
            times[name] += time.perf_counter() - t
    ref = np.concatenate(probs["naive"])  # (N, 6)

    params = sum(p.numel() for n_, p in loaded.model.named_parameters() if "embed_tokens" not in n_)
    flops = 2 * params * n_tok  # matmul FLOPs of the decoder body (attention scores excluded)
    print(f"\n{'':16s}{'prompts/s':>10s}{'tokens/s':>10s}{'speed-up':>10s}{'max|dp|':>10s}")
    for name, sec in times.items():
        dp = np.abs(np.concatenate(probs[name]) - ref).max()
        print(
            f"{name:16s}{len(prompts) / sec:10.2f}{n_tok / sec:10.0f}{times['naive'] / sec:9.1f}x{dp:10.2g}"
        )
    print(
        f"\nroofline: {flops / 1e12:.2f} TFLOP of decoder matmuls ({params / 1e6:.0f}M params x {n_tok} tokens) "
        f"-> {flops / bf16_peak / 1e12:.1f}s at the measured bf16 peak of {bf16_peak:.2f} TFLOP/s"
    )
    for name in (k for k in contenders if k != "cofine-fp32"):
        rate = flops / times[name] / 1e12
        print(f"  {name} reached {rate:.2f} TFLOP/s = {100 * rate / bf16_peak:.0f}% of that roofline")
    for name in (k for k in contenders if k != "cofine-fp32"):
        ratio = times["naive"] / times[name]
        print(f"target >= 8x the naive baseline: {name} {'MET' if ratio >= 8 else 'NOT met'} ({ratio:.1f}x)")


if __name__ == "__main__":
    main()
