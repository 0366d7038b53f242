"""Write an experiment's Table 1 (and the paper's) into README.md's results block.

    python scripts/readme_results.py runs/experiments/cpu [README.md]

The numbers come from RUN/results.json as written by `cofine experiment`; nothing is typed in. The block
is short on purpose: the command, date and machine, and the run's Table 1 (with its paired bootstrap line)
with the paper's UA and Ours rows. The other tables and the comparison with the paper are in RUN/REPORT.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cofine.errors import CofineError
from cofine.experiments.analysis import Analysis
from cofine.experiments.paper_reference import PAPER_NOTE, paper_table1
from cofine.experiments.report import wall_clock
from cofine.experiments.tables import render_table
from cofine.io import atomic_write_text, read_json_object

README_BEGIN = "<!-- results:begin -->"
README_END = "<!-- results:end -->"


PAPER_ROWS = ("UA", "Ours (λ=0.1)")  # the paper's Table 1 rows appended to the run's, labelled "Paper: ..."


def with_paper_rows(table1: str) -> str:
    """``table1`` (``render_table``'s Markdown) with the paper's UA and Ours rows after its last row."""
    paper = {r.split("|")[1].strip(): r for r in paper_table1().splitlines()[2:]}
    rows = [paper[label].replace(f"| {label} |", f"| Paper: {label} |", 1) for label in PAPER_ROWS]
    lines = table1.rstrip("\n").splitlines()
    last = max(i for i, line in enumerate(lines) if line.startswith("| "))
    return "\n".join(lines[: last + 1] + rows + lines[last + 1 :])


def render_readme_results(results: dict, run_dir: str) -> str:
    """The README's results block: the run's command, date and machine, and its Table 1 with the paper's
    UA and Ours rows.

    Everything here comes from ``results`` (the run's results.json) or, for the paper rows, from
    ``cofine.experiments.paper_reference``, so the README never holds typed-in numbers;
    ``scripts/readme_results.py`` writes it between ``README_BEGIN`` and ``README_END``.
    """
    cfg, info = results["config"], results["run"]
    _, _, last_date = wall_clock(info)
    rebuilt = f"; tables rebuilt from its scores on {info['date']}" if info["date"] != last_date else ""
    table1 = render_table("table1", Analysis.from_json(results).tables["table1"], cfg["eval"]["coverage"],
                          cfg["data"]["n_val"])
    return "\n".join(
        [
            README_BEGIN,
            f"<!-- written by `python scripts/readme_results.py {run_dir}` from {run_dir}/results.json; "
            "do not edit by hand -->",
            f"- `{info['command']}`, {last_date}{rebuilt}; machine: {info['machine']}",
            "",
            with_paper_rows(table1),
            "",
            f"_Paper rows (relative change and bold against the paper's UA), not computed here: "
            f"{PAPER_NOTE[0].lower()}{PAPER_NOTE[1:]}_",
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
