"""Fit the GA's learned screen (``moirs_gym.agents.surrogate``) on GA runs over Design-v1 pool cells.

    python scripts/make_surrogate.py --out results/surrogate    # all 8192 pool cells: ~45 min on one core, with the fit
    python scripts/make_surrogate.py --cells 200 --epochs 2 --out results/surrogate-small

For each of the first ``--cells`` cells of the suite's ``random-dense`` training pool (never a test
or validation cell): the cell's generating design and one GA run at ``--budget`` (200) unique
evaluations (GA seed = the cell's index), every evaluated design recorded with "feasible or not"
and its objective.
Each cell's record is journalled in ``OUT/records.partial.jsonl`` as it finishes, so rerunning the
same command after a crash collects only the missing cells. Then the network is fitted
(``--epochs``, ``--seed``) with the last 10 % of the cells held out, and written to
``OUT/dense_v1.surrogate.npz`` (copy it to ``assets/policies/`` to ship it); the held-out figures
(the share of the held-out cells' feasible designs that it ranks in its top quarter of each cell,
0.25 being blind, and the share of those cells whose lightest feasible design it ranks there) are
printed and stored in the file's ``meta``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym import backends, limits  # noqa: E402
from moirs_gym.data import DENSE_SURROGATE  # noqa: E402
from moirs_gym.errors import run_main  # noqa: E402
from moirs_gym.files import append_lines, read_journal_lines  # noqa: E402
from moirs_gym.outdir import out_path  # noqa: E402

PROG = "make_surrogate.py"
JOURNAL = "records.partial.jsonl"
OUTPUT = DENSE_SURROGATE.name  # the shipped screen's name: copied to assets/policies/ it replaces that one
FAMILY, SPLIT = "random-dense", "train"


def main(argv: list[str] | None = None) -> int:
    """Collect the cells not journalled yet, fit the screen and write it; bad input is one error line."""
    from moirs_gym.suite import SUITE_SIZES

    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--out", type=out_path, required=True, help="output folder (journal and the surrogate file)")
    p.add_argument(
        "--cells",
        type=limits.int_range(2, SUITE_SIZES["train"]),
        default=SUITE_SIZES["train"],
        help=f"pool cells (default: all {SUITE_SIZES['train']})",
    )
    p.add_argument("--budget", type=limits.int_range(1, 100_000), default=200, help="GA evaluations per cell (200)")
    p.add_argument("--epochs", type=limits.int_range(1, 1000), default=4, help="passes over the data (default 4)")
    p.add_argument("--seed", type=limits.seed, default=0, help="seed of the fit (default 0)")
    workers = limits.int_range(1, limits.MAX_FORCED_WORKERS)
    p.add_argument("--workers", type=workers, default=1, help="GA runs at a time (default 1)")
    limits.add_force_workers(p, "--workers")
    limits.add_backend(p, "the GA runs")
    args = p.parse_args(argv)

    def body() -> int:
        from tqdm import tqdm

        from moirs_gym.agents.surrogate import collect_cell, fit
        from moirs_gym.distributions import task_by_index
        from moirs_gym.outdir import claim_output

        backend = backends.get(args.backend)
        backend.check_workers(args.workers, "--workers", args.force_workers)
        with claim_output(args.out, PROG, staged=False, resume=True, owns=[JOURNAL, OUTPUT]) as claim:
            journal = claim.path / JOURNAL
            rows = [r for r in read_journal_lines(journal) if r.get("budget") == args.budget]
            done = {r["index"] for r in rows}
            jobs = [(FAMILY, SPLIT, i, args.budget) for i in range(args.cells) if i not in done]
            with backend.pool(args.workers) as pool, append_lines(journal) as log:
                for _, row in tqdm(pool.as_completed(collect_cell, jobs), total=len(jobs), desc="cells", unit="cell"):
                    row["budget"] = args.budget
                    log(json.dumps(row))
                    rows.append(row)
            rows = sorted((r for r in rows if r["index"] < args.cells), key=lambda r: r["index"])
            tasks = [task_by_index(FAMILY, SPLIT, r["index"]) for r in rows]

            def report(epoch: int, figures: dict) -> None:
                share, lightest = figures["feasible_in_top_quarter"], figures["lightest_in_top_quarter"]
                print(
                    f"epoch {epoch}: held out, feasible designs ranked in the top quarter {share:.3f}, "
                    f"cells whose lightest feasible design is there {lightest:.3f}"
                )

            surrogate = fit(rows, tasks, epochs=args.epochs, seed=args.seed, progress=report)
            surrogate.meta["trained_on"].update(family=FAMILY, split=SPLIT, budget=args.budget)
            surrogate.meta["command"] = " ".join(["python", "scripts/make_surrogate.py", *sys.argv[1:]])
            claim.check_unchanged([OUTPUT], kept=journal, what="cells")  # a file the user put there meanwhile
            out = surrogate.save(claim.path / OUTPUT)
            print(f"{len(rows)} cells, {surrogate.meta['trained_on']['examples']} examples; surrogate in {out}")
        return 0

    return run_main(PROG, body)


if __name__ == "__main__":
    sys.exit(main())
