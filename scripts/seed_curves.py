"""Learning curves of several training seeds: mean and band per recipe, from each run's ``eval.csv``.

Each ``--runs LABEL=DIR[,DIR...]`` is one recipe trained with several seeds (``train.py`` folders);
the plot shows, per recipe, the mean over its seeds of a validation column (``--column``, default
``mean_reward``, the training reward on the validation tasks) against training steps, with the
band between the lowest and highest seed. Writes ``curves.png`` and ``curves.csv`` into ``--out``.

    python scripts/seed_curves.py --runs sets=runs/sets-s0,runs/sets-s1,runs/sets-s2 \
        --runs flatten=runs/flatten-s0,runs/flatten-s1,runs/flatten-s2 --out results/v1-curves
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym import limits  # noqa: E402
from moirs_gym.errors import InputError, run_main  # noqa: E402
from moirs_gym.files import read_csv_rows, write_atomic  # noqa: E402
from moirs_gym.outdir import claim_output, out_path  # noqa: E402

PROG = "seed_curves.py"


def read_curve(run: Path, column: str) -> dict[int, float]:
    """``timesteps -> column`` of a run's eval.csv (one row per held-out evaluation)."""
    path = run / "eval.csv"
    if not path.is_file():
        raise InputError(f"{run}: no eval.csv (not a train.py run folder?)")
    rows = read_csv_rows(path)
    if rows and column not in rows[0]:
        raise InputError(f"{path}: no column {column!r}; it has {', '.join(rows[0])}")
    curve = {}
    for i, r in enumerate(rows):
        if r[column] in ("", "nan"):
            continue
        for key, kind, what in (("timesteps", int, "an integer"), (column, float, "a number")):
            try:
                kind(r[key])
            except ValueError:  # not train.py's: an int(...) or float(...) traceback
                raise InputError(f"{path}: row {i + 1}: {key}: expected {what}, got {limits.shown(r[key])}") from None
        curve[int(r["timesteps"])] = float(r[column])
    return curve


def curves(recipes: dict[str, list[Path]], column: str) -> list[dict]:
    """Per recipe and step every seed has reached: mean, lowest and highest value over the seeds."""
    out = []
    for label, runs in recipes.items():
        per_run = [read_curve(r, column) for r in runs]
        common = sorted(set.intersection(*(set(c) for c in per_run)))
        for step in common:
            values = np.array([c[step] for c in per_run])
            out.append(
                {
                    "recipe": label,
                    "timesteps": step,
                    "seeds": len(values),
                    "mean": float(values.mean()),
                    "low": float(values.min()),
                    "high": float(values.max()),
                }
            )
    return out


def _recipe(text: str) -> tuple[str, list[Path]]:
    label, sep, dirs = text.partition("=")
    if not sep or not label or not dirs:
        raise argparse.ArgumentTypeError(f"expected LABEL=DIR[,DIR...], got {text!r}")
    return label, [Path(d) for d in dirs.split(",")]


def main(argv: list[str] | None = None) -> int:
    """Plot and tabulate the recipes' curves into --out; bad input is one error line and exit 2."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=_recipe, action="append", required=True, help="LABEL=DIR[,DIR...] (repeatable)")
    p.add_argument("--column", default="mean_reward", help="eval.csv column to plot (default mean_reward)")
    p.add_argument("--out", type=out_path, required=True, help="new output folder")
    p.add_argument("--overwrite", action="store_true", help="replace --out when it holds an earlier run")
    args = p.parse_args(argv)

    def check_recipes() -> None:
        """A label given twice lost its first --runs (a dict of them), a folder given twice was two seeds."""
        labels = [label for label, _ in args.runs]
        twice = next((label for i, label in enumerate(labels) if label in labels[:i]), None)
        if twice is not None:
            raise InputError(f"--runs: the label {twice!r} is given twice; one --runs LABEL=DIR,DIR,... per recipe")
        folders = [d.resolve() for _, dirs in args.runs for d in dirs]
        again = next((d for i, d in enumerate(folders) if d in folders[:i]), None)
        if again is not None:
            raise InputError(f"--runs: the run {again} is given twice; each run is one seed of one recipe")

    def body() -> int:
        check_recipes()
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        rows = curves(dict(args.runs), args.column)
        claim = claim_output(args.out, PROG, overwrite=args.overwrite)
        with claim, claim.staged() as stage:
            buf = io.StringIO()
            w = csv.DictWriter(buf, fieldnames=["recipe", "timesteps", "seeds", "mean", "low", "high"])
            w.writeheader()
            w.writerows(rows)
            write_atomic(stage / "curves.csv", buf.getvalue())
            fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
            for label, _ in args.runs:
                r = [x for x in rows if x["recipe"] == label]
                steps = [x["timesteps"] for x in r]
                seeds = r[0]["seeds"] if r else 0
                (line,) = ax.plot(steps, [x["mean"] for x in r], marker="o", label=f"{label} ({seeds} seeds)")
                low, high = [x["low"] for x in r], [x["high"] for x in r]
                ax.fill_between(steps, low, high, alpha=0.2, color=line.get_color())
            ax.set_xlabel("training steps")
            ax.set_ylabel(f"validation {args.column} (mean, band: min-max over seeds)")
            ax.grid(alpha=0.3)
            ax.legend()
            fig.tight_layout()
            fig.savefig(stage / "curves.png")
            plt.close(fig)
        for x in rows:
            print(f"{x['recipe']:>10} {x['timesteps']:>8} mean {x['mean']:.4f} [{x['low']:.4f}, {x['high']:.4f}]")
        print(f"wrote {args.out}/curves.csv and curves.png")
        return 0

    return run_main(PROG, body)


if __name__ == "__main__":
    sys.exit(main())
