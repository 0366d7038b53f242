"""`cofine score DATASET --out SCORES`: g(· | ℓ(t)) for every step of every scenario (paper §2, eq. 1).

Under ``accelerate launch --num_processes N`` (or ``torchrun``) the prompts are sharded across the
processes and rank 0 writes the same file a single process would. A killed run resumes: scored
prompts are kept in ``--cache`` (default: a hidden folder beside ``--out``, removed on success).
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from cofine.errors import CofineError
from cofine.io import check_output_file


def register(subparsers: argparse._SubParsersAction) -> None:
    from cofine.prompts import prompt_styles

    p = subparsers.add_parser(
        "score",
        help="score every step of a scenario dataset or episodes file with the LLM (g(a|l) over its options)",
        description="Writes per-step softmax probabilities over each step's option labels at the answer position "
        "(docs/contracts.md, scores file). Shards across processes under `accelerate launch`.",
    )
    p.add_argument(
        "dataset", metavar="DATASET",
        help="scenario dataset (`cofine data generate`) or episodes file (docs/contracts.md, 'Episodes')",
    )
    p.add_argument("--out", required=True, metavar="SCORES", help="scores file to write (JSON Lines)")
    p.add_argument(
        "--model", default=None, help="'embedded' (default: Gemma 3 270M), 'tiny[:SEED]', a folder or HF id"
    )
    p.add_argument(
        "--adapter", default=None, metavar="DIR", help="LoRA adapter folder saved by `cofine train`"
    )
    p.add_argument(
        "--style", default=prompt_styles()[0], choices=prompt_styles(), help="prompt observation style"
    )
    p.add_argument("--batch-size", type=int, default=16, help="prompts per forward pass (default 16)")
    p.add_argument(
        "--max-tokens",
        type=int,
        default=None,
        help="padded tokens per batch at most (default: 2048 on CPU, 32768 on GPU)",
    )
    p.add_argument("--device", default=None, help="auto (default), cpu, cuda or cuda:N")
    p.add_argument("--dtype", default="auto", choices=["auto", "bf16", "fp32", "fp16"], help="weight dtype")
    p.add_argument("--cache", default=None, metavar="DIR", help="keep scores of prompts here and reuse them")
    p.add_argument("--compile", action="store_true", help="torch.compile the scorer (faster on long runs)")
    p.add_argument("--prefix-cache", default=None, metavar="DIR",
                   help="with an adapter of the top layers only (lora.top_layers): keep the frozen layers' "
                        "activations here and run only the adapted layers (e.g. an experiment's prefix-cache/)")
    p.add_argument("--share-prefix", action="store_true",
                   help="run a batch's shared first tokens once (fewer tokens; equal up to fp32 rounding)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cofine.envs.dataset_file import iter_dataset
    from cofine.episodes import is_episodes_file, iter_episodes
    from cofine.locks import lock_output
    from cofine.prompts import check_style
    from cofine.scoring import Shard

    out = check_output_file(args.out, "--out", args.overwrite, inputs=[args.dataset])
    if args.batch_size < 1:
        raise CofineError(f"--batch-size {args.batch_size} must be at least 1 (prompts per forward pass), e.g. 16")
    if args.max_tokens is not None and args.max_tokens < 1:
        raise CofineError(f"--max-tokens {args.max_tokens} must be at least 1 (padded tokens per batch)")
    check_style(args.style)
    # Two passes, neither holding the dataset: the first checks every record before the model loads and
    # counts them; the second streams records through the model into --out, hashing the bytes it reads,
    # and the output is kept only if they are the bytes the first pass checked.
    episodes = is_episodes_file(args.dataset)
    checked_digest = hashlib.sha256()
    n_scenarios = n_prompts = 0
    for group in (iter_episodes if episodes else iter_dataset)(args.dataset, checked_digest):
        n_scenarios += 1
        n_prompts += group.horizon if episodes else len(group["actions"])
    lock_output(out)  # one writer of --out and of its resume cache (rank 0 only under a launcher)
    check_output_file(out, "--out", args.overwrite)  # again, locked: a writer may have finished it meanwhile
    resume_dir = out.parent / f".{out.name}.partial"
    if resume_dir.is_symlink():  # whoever can write the folder could feed us their cached scores through it
        raise CofineError(f"resume folder {resume_dir} is a symbolic link, which cofine does not follow; "
                          "remove it and run again")
    fresh_resume = not args.cache and not resume_dir.exists()
    try:
        return _score(args, out, resume_dir, episodes, checked_digest, n_scenarios, n_prompts)
    except BaseException:  # a resume folder this run made and filled with nothing is not left behind
        if fresh_resume and Shard.from_env().is_main and not any(resume_dir.glob("*/chunk-*.npz")):
            shutil.rmtree(resume_dir, ignore_errors=True)
        raise


def _score(args: argparse.Namespace, out: Path, resume_dir: Path, episodes: bool, checked_digest: Any,
           n_scenarios: int, n_prompts: int) -> int:
    """Load the model and stream the dataset's scores into ``out`` (``run`` has checked the dataset)."""
    from cofine.envs.dataset_file import iter_dataset
    from cofine.episodes import iter_episodes
    from cofine.scores_file import write_scores
    from cofine.scoring import Scorer, Shard, load_model, scores_header
    from cofine.scoring.prefix import adapter_split
    from cofine.scoring.results import episode_row, score_row
    from cofine.scoring.shard import barrier, device_for

    shard = Shard.from_env()
    loaded = load_model(args.model, args.adapter, args.device or device_for(shard), args.dtype)
    split = adapter_split(loaded) if args.prefix_cache else 0
    if args.prefix_cache and not split:
        raise CofineError("--prefix-cache needs an --adapter trained on the top layers only (lora.top_layers); "
                          "drop --prefix-cache to score every layer")
    scorer = Scorer(
        loaded,
        batch_size=args.batch_size,
        max_tokens_per_batch=args.max_tokens,
        progress=not args.no_progress,
        cache_dir=args.cache or str(resume_dir),
        shard=shard,
        compile=args.compile,
        share_prefix=args.share_prefix,
        prefix_split=split,
        prefix_dir=args.prefix_cache,
    )
    read_digest = hashlib.sha256()  # of the bytes scored, whatever the file holds later
    if episodes:
        tables = scorer.iter_episode_scores(iter_episodes(args.dataset, read_digest), n_prompts)
        rows = (episode_row(e, p) for e, p in tables)
    else:
        tables = scorer.iter_dataset_scores(iter_dataset(args.dataset, read_digest), args.style, n_prompts)
        rows = (score_row(r, p) for r, p in tables)

    def scored_rows():  # the rows, then the check that the scored bytes are the checked ones
        yield from rows
        if read_digest.hexdigest() != checked_digest.hexdigest():
            raise CofineError(f"dataset {args.dataset} changed while it was scored; nothing was written to "
                              f"{out}, run again once it is complete")

    t0 = time.perf_counter()
    if shard.is_main:
        header = scores_header(loaded, args.style if not episodes else None, args.dataset,
                               dataset_sha256=checked_digest.hexdigest())
        write_scores(out, header, scored_rows(), overwrite=args.overwrite, n_scenarios=n_scenarios)
    else:  # the other processes score their share of every window; rank 0 writes
        for _ in scored_rows():
            pass
    elapsed = time.perf_counter() - t0
    if shard.is_main:
        print(
            f"scored {n_scenarios} scenarios ({n_prompts} prompts) with {loaded.identity} [{loaded.dtype_name}, "
            f"{loaded.device}, {shard.world} process(es)] in {elapsed:.1f}s -> {out}",
            file=sys.stderr,
        )
    barrier(shard)
    if shard.is_main and not args.cache:
        shutil.rmtree(resume_dir, ignore_errors=True)
    return 0
