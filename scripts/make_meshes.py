"""Write the visual meshes of the library's parts to ``assets/meshes/{part}.stl`` (binary STL).

The meshes are the union of each part's primitives (:func:`moirs_gym.geometry.part_mesh`), in the
part's own frame, so a URDF visual needs no origin. Run again whenever the library's dimensions change.
"""

from __future__ import annotations

import argparse
from pathlib import Path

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=MESH_DIR, help="output folder (default: assets/meshes)")
    for path in make_meshes(parser.parse_args().out):
        print(path)


if __name__ == "__main__":
    main()
