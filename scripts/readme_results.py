"""Write an experiment's Table 1 (and the paper's) into README.md's results block.

    python scripts/readme_results.py runs/experiments/cpu [README.md]

The numbers come from RUN/results.json as written by `cofine experiment`; nothing is typed in.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cofine.errors import CofineError
from cofine.experiments.analysis import Analysis
from cofine.experiments.paper_reference import PAPER_NOTE, paper_table1
from cofine.experiments.report import wall_clock
from cofine.experiments.tables import render_table
from cofine.experiments.verdict import render_comparison
from cofine.io import atomic_write_text, read_json_object

README_BEGIN = "<!-- results:begin -->"
README_END = "<!-- results:end -->"


def render_readme_results(results: dict, run_dir: str) -> str:
    """The README's results block: the run's Table 1 with its provenance, next to the paper's Table 1.

    Everything here comes from ``results`` (the run's results.json) so the README never holds typed-in
    numbers; ``scripts/readme_results.py`` writes it between ``README_BEGIN`` and ``README_END``.
    """
    cfg, info = results["config"], results["run"]
    d = cfg["data"]
    total_s = sum(v["elapsed_s"] for v in info["subruns"].values())
    wall_s, ran, last_date = wall_clock(info)
    rebuilt = f"; tables rebuilt from its scores on {info['date']}" if info["date"] != last_date else ""
    return "\n".join(
        [
            README_BEGIN,
            f"<!-- written by `python scripts/readme_results.py {run_dir}` from {run_dir}/results.json; "
            "do not edit by hand -->",
            "",
            f"- command: `{info['command']}`",
            f"- date: {last_date}{rebuilt}; machine: {info['machine']}",
            f"- model: `{info['model_identity']}`; prompt style `{cfg['style']}`; D train {d['n_train']} / cal "
            f"{d['n_cal']} / val {d['n_val']} scenarios, D′ {d['n_ood']}; seeds {cfg['methods']['seeds']}",
            f"- compute: {total_s / 60:.0f} min summed over {info['n_subruns']} sub-runs, "
            f"{cfg.get('runtime', {}).get('parallel', 1)} at a time; {wall_s / 60:.0f} min wall clock over the "
            f"{ran} invocation(s) that ran sub-runs; all four tables, plots and per-family numbers in "
            f"`{run_dir}/REPORT.md`",
            "",
            render_table("table1", Analysis.from_json(results).tables["table1"], cfg["eval"]["coverage"], d["n_val"]),
            "The paper's Table 1 (published numbers, not computed here):",
            "",
            paper_table1(),
            "",
            f"_{PAPER_NOTE}_",
            "",
            render_comparison(results),
            README_END,
        ]
    )


def replace_readme_block(readme: str, block: str) -> str:
    """``readme`` with the text between the results markers (markers included) replaced by ``block``."""
    i, j = readme.find(README_BEGIN), readme.find(README_END)
    if i < 0 or j < i:
        raise CofineError(
            f"the README has no results block: add a line {README_BEGIN} and a later line {README_END} "
            "where the results should go"
        )
    return readme[:i] + block + readme[j + len(README_END) :]


def main(argv: list[str]) -> int:
    if not argv or len(argv) > 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    run_dir = argv[0].rstrip("/")
    readme = Path(argv[1] if len(argv) > 1 else "README.md")
    res_path = Path(run_dir) / "results.json"
    try:
        if not res_path.is_file():
            raise CofineError(f"{res_path} not found: run `cofine experiment ...` with --out {run_dir} first")
        results = read_json_object(res_path, "experiment results", f"run `cofine experiment ...` with --out {run_dir}")
        text = replace_readme_block(readme.read_text(), render_readme_results(results, run_dir))
    except CofineError as e:
        print(f"readme_results: error: {e}", file=sys.stderr)
        return 2
    atomic_write_text(readme, text)
    print(f"wrote the results block of {readme} from {res_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
