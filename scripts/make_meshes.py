"""Write the visual meshes of the library's parts as binary STL files, ``{part}.stl``.

The meshes are the union of each part's primitives (:func:`moirs_gym.geometry.part_mesh`), in the
part's own frame, so a URDF visual needs no origin. ``--out DIR`` writes them into a new folder
(:mod:`moirs_gym.outdir`); ``--update-assets`` (for maintainers, whenever the library's dimensions
change) rewrites the checkout's ``assets/meshes/``.

    python scripts/make_meshes.py --out results/meshes
    python scripts/make_meshes.py --update-assets
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moirs_gym.errors import run_main  # noqa: E402
from moirs_gym.files import write_atomic  # noqa: E402
from moirs_gym.geometry import part_mesh, part_names  # noqa: E402
from moirs_gym.outdir import claim_output, out_path  # noqa: E402
from moirs_gym.urdf import MESH_DIR  # noqa: E402

PROG = "make_meshes.py"


def make_meshes(out_dir: Path) -> list[Path]:
    """Export every part's mesh into ``out_dir`` (each file atomically); return the paths written."""
    return [write_atomic(out_dir / f"{name}.stl", part_mesh(name).export(file_type="stl")) for name in part_names()]


def run(args: argparse.Namespace) -> int:
    """Write the meshes into a new --out folder (staged, so no half-written one) or assets/meshes/; print the paths."""
    if args.update_assets:
        paths = make_meshes(MESH_DIR)
    else:
        with claim_output(args.out, PROG, overwrite=args.overwrite) as claim:
            with claim.staged() as stage:
                names = [p.name for p in make_meshes(stage)]
            paths = [claim.path / n for n in names]
    for path in paths:
        print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Parse the command line and run; bad input (an InputError or OSError about a path) is one error line."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", type=out_path, help="a new folder for the meshes")
    where.add_argument("--update-assets", action="store_true", help="maintainers: rewrite assets/meshes/")
    parser.add_argument("--overwrite", action="store_true", help="replace --out when it holds earlier meshes")
    return run_main(PROG, lambda: run(parser.parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
