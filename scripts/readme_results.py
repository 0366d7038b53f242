"""Write an experiment's Table 1 (and the paper's) into README.md's results block.

    python scripts/readme_results.py runs/experiments/cpu [README.md]

The numbers come from RUN/results.json as written by `cofine experiment`; nothing is typed in.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from cofine.errors import CofineError
from cofine.experiments.report import render_readme_results, replace_readme_block
from cofine.io import atomic_write_text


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
        results = json.loads(res_path.read_text())
        text = replace_readme_block(readme.read_text(), render_readme_results(results, run_dir))
    except CofineError as e:
        print(f"readme_results: error: {e}", file=sys.stderr)
        return 2
    atomic_write_text(readme, text)
    print(f"wrote the results block of {readme} from {res_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
