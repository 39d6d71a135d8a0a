"""Write the visual meshes of the library's parts to ``assets/meshes/{part}.stl`` (binary STL).

The meshes are the union of each part's primitives (:func:`moirs_gym.geometry.part_mesh`), in the
part's own frame, so a URDF visual needs no origin. Run again whenever the library's dimensions change.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from moirs_gym.errors import run_main
from moirs_gym.geometry import part_mesh, part_names
from moirs_gym.urdf import MESH_DIR


def make_meshes(out_dir: Path = MESH_DIR) -> list[Path]:
    """Export every part's mesh; return the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in part_names():
        path = out_dir / f"{name}.stl"
        part_mesh(name).export(path, file_type="stl")
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="make_meshes.py", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=MESH_DIR, help="output folder (default: assets/meshes)")
    out = parser.parse_args(argv).out

    def run() -> int:
        for path in make_meshes(out):
            print(path)
        return 0

    return run_main("make_meshes.py", run)


if __name__ == "__main__":
    raise SystemExit(main())
