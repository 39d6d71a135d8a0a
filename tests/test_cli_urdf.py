"""The ``moirs-gym urdf`` and ``render`` commands: files written, and bad input reported in one line."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml
from PIL import Image

from moirs_gym.cli import main

PAPER = "H1-H4(-45,S2)-H3(45,C2)"


def _error_lines(capsys) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.splitlines() if line.startswith("moirs-gym: error:")]


def test_urdf_writes_robot_and_meshes(tmp_path, capsys):
    assert main(["urdf", PAPER, "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "robot.urdf")
    assert (tmp_path / "robot.urdf").is_file()
    assert sorted(p.name for p in (tmp_path / "meshes").iterdir()) == [
        "C2.stl",
        "S2.stl",
        "casing.stl",
        "twist_unit.stl",
    ]


def test_urdf_ros_package_layout(tmp_path, capsys):
    assert main(["urdf", PAPER, "--out", str(tmp_path), "--ros-package", "paper_arm"]) == 0
    urdf = tmp_path / "urdf" / "paper_arm.urdf"
    assert capsys.readouterr().out.strip() == str(urdf)
    for name in ("package.xml", "CMakeLists.txt", "meshes/S2.stl"):
        assert (tmp_path / name).is_file(), name
    assert "package://paper_arm/meshes/S2.stl" in urdf.read_text()
    assert "<name>paper_arm</name>" in (tmp_path / "package.xml").read_text()


def test_render_writes_a_picture(tmp_path, capsys):
    task = tmp_path / "task.yaml"
    task.write_text(
        yaml.safe_dump(
            {
                "name": "cli-test",
                "tsls": [
                    {"position": [0.1, 0.6, 0.5]},
                    {"position": [0.3, 0, 0.55], "rpy_deg": [0, 90, 0], "mode": "axis"},
                ],
                "obstacles": [{"type": "box", "center": [0.3, 0.3, 0.05], "size": [0.1, 0.1, 0.1]}]
                + [{"type": "sphere", "center": [0.5, 0.05 * k, 0.4], "radius": 0.02} for k in range(20)],
            }
        )
    )
    out = tmp_path / "pic.png"
    argv = ["render", PAPER, "--task", str(task), "--q", "0,0.5,-0.5", "--q=-1,0,1", "--out", str(out)]
    argv += ["--width", "320", "--height", "240"]
    assert main(argv) == 0
    assert capsys.readouterr().out.strip() == str(out)
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (240, 320, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize(
    "argv",
    [
        ["urdf", "L1-H2", "--out", "{tmp}"],
        ["urdf", "H1-X9", "--out", "{tmp}"],
        ["urdf", "H1-H3", "--out", "{tmp}"],  # unit 3 needs a link
        ["urdf", "H1-H2", "--out", "{tmp}", "--ros-package", "Not-A-Name"],
        ["urdf", "H1-H2", "--out", "{tmp}", "--ros-package", "a"],  # REP 144: 2 characters at least,
        ["urdf", "H1-H2", "--out", "{tmp}", "--ros-package", "moirs_arm_"],  # no trailing _,
        ["urdf", "H1-H2", "--out", "{tmp}", "--ros-package", "moirs__arm"],  # no double _
        ["render", "H1-H2", "--q", "1,2,3", "--out", "{tmp}/x.png"],
        ["render", "H1-H2", "--q", "1,a", "--out", "{tmp}/x.png"],
        ["render", "H1-H2", "--task", "{tmp}/missing.yaml", "--out", "{tmp}/x.png"],
        ["render", "H1-H2", "--task", "{tmp}/bad.yaml", "--out", "{tmp}/x.png"],
        ["render", "H1-H2(45)", "--task", "case-III", "--out", "{tmp}/x.png"],  # its cell allows no twist
    ],
)
def test_bad_input_is_one_error_line_and_exit_2(argv, tmp_path, capsys):
    (tmp_path / "bad.yaml").write_text("name: t\ntsls: [{position: [0, 0]}]\nbogus: 1\n")
    assert main([a.format(tmp=tmp_path) for a in argv]) == 2
    assert len(_error_lines(capsys)) == 1


def test_render_refuses_joint_angles_in_degrees(tmp_path, capsys):
    """--q takes radians; 90,45 (degrees) was drawn as 90 rad and 45 rad wrapped, a wrong picture without a word."""
    out = tmp_path / "x.png"
    assert main(["render", "H1-H2", "--q", "90,45", "--out", str(out)]) == 2
    assert _error_lines(capsys) == [
        "moirs-gym: error: --q '90.0,45.0': joint 1 at 90 rad is beyond its limit of ±3.14159 rad (±180°); "
        "--q takes radians"
    ]
    assert not out.exists()
    assert main(["render", "H1-H2", "--q=-3.1416,3.1416", "--out", str(out)]) == 0  # pi, rounded


def test_bad_ros_package_name_names_the_flag(tmp_path, capsys):
    assert main(["urdf", "H1-H2", "--out", str(tmp_path / "o"), "--ros-package", "MyRobot"]) == 2
    assert _error_lines(capsys) == [
        "moirs-gym: error: --ros-package: ROS package name 'MyRobot' must be lower-case letters, digits and "
        "single _, at least 2 characters, from a letter and not ending in _ (REP 144)"
    ]


def test_a_ros_package_name_too_long_for_a_file_name_is_refused_before_writing(tmp_path, capsys):
    """urdf/NAME.urdf of 300 characters failed as the write's OSError, naming --out rather than the name."""
    out = tmp_path / "o"
    assert main(["urdf", "H1-H2", "--out", str(out), "--ros-package", "a" * 300]) == 2
    assert _error_lines(capsys) == [
        f"moirs-gym: error: --ros-package: ROS package name '{'a' * 37}...{'a' * 38}' has 300 characters; at most 200"
    ]
    assert not out.exists()


def test_console_script_exit_status(tmp_path):
    """A fresh process: exit status 2 and exactly one error line on stderr, no traceback."""
    argv = [sys.executable, "-m", "moirs_gym.cli", "urdf", "H1-L2-H1", "--out", str(tmp_path)]
    result = subprocess.run(argv, capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [result.stderr.strip()]
    assert result.stderr.startswith("moirs-gym: error: module 3: H may not follow L")
