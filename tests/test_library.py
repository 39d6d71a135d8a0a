"""A user's own library: a copy of assets/library.yaml with parts added, removed or changed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from moirs_gym import cli, design, geometry, jit, kinematics, library, urdf
from moirs_gym.agents import ga, policy_file, random_search
from moirs_gym.agents.policy_file import PolicyFileError
from moirs_gym.agents.surrogate import LibraryMismatch, Surrogate
from moirs_gym.data import DENSE_SURROGATE, MESH_DIR, SHIPPED_POLICY
from moirs_gym.env import DesignEnv
from moirs_gym.library import LIBRARY_FILE, SHIPPED_FINGERPRINT, Library, fingerprint, load_library
from moirs_gym.task import load_task

RAW = yaml.safe_load(LIBRARY_FILE.read_text())


def edited_library(tmp_path: Path, **changes: object) -> Library:
    """The shipped library with top-level sections replaced (``twist_angles_deg=[...]``), from a temporary copy."""
    path = tmp_path / "library.yaml"
    path.write_text(yaml.safe_dump({**RAW, **changes}, sort_keys=False))  # the order of links and units counts
    return load_library(path)


THREE_VARIANTS = {
    "variants": {**RAW["variants"], "M": {**RAW["variants"]["L"], "torque_nominal": 7.0}},
    "rules": {**RAW["rules"], "order": ["H", "M", "L"]},
}


@pytest.mark.parametrize(
    "changes",
    [{"twist_angles_deg": [-30, -15, 0, 15, 30, 45, 60, 75, 90]}, THREE_VARIANTS],  # a fixed -45 was refused
)
def test_warm_up_evaluates_a_design_of_the_library_in_use(tmp_path, monkeypatch, changes):
    lib = edited_library(tmp_path, **changes)
    monkeypatch.setattr(design, "load_library", lambda: lib)
    jit.warm_up.__wrapped__()


def test_random_search_and_the_ga_refuse_a_third_variant_they_would_never_draw(tmp_path, monkeypatch):
    lib = edited_library(tmp_path, **THREE_VARIANTS)
    assert any(g.variant == "M" for g in design.all_genes(library=lib))  # the env's actions have it
    monkeypatch.setattr(random_search, "load_library", lambda: lib)
    with pytest.raises(library.LibraryError, match=r"rules.order \['H', 'M', 'L'\]: random search draws two"):
        random_search.run_random(load_task("case-I-A"), budget=10)  # random_design draws only H and L
    with pytest.raises(library.LibraryError, match=r"rules.order \['H', 'M', 'L'\]: the GA's encoding takes two"):
        ga.repair(np.zeros(ga.chromosome_length(lib), dtype=int), library=lib)


def test_the_shipped_library_is_the_one_the_shipped_policies_and_surrogate_were_made_for():
    # Files without a fingerprint are taken as made for SHIPPED_FINGERPRINT: a change to
    # assets/library.yaml must come with new policies and surrogate (and this constant).
    assert fingerprint() == SHIPPED_FINGERPRINT


@pytest.mark.parametrize(
    ("changes", "named"),
    [
        ({"twist_angles_deg": [-30, -15, 0, 15, 30, 45, 60, 75, 90, 105]}, "twist_angles_deg changed"),  # same spaces
        ({"links": {**RAW["links"], "S3": {**RAW["links"]["S2"], "port": [0.3, 0.0, -0.015]}}}, "links.S3 added"),
        ({"variants": {**RAW["variants"], "L": {**RAW["variants"]["L"], "torque_nominal": 5.0}}}, "variants.L changed"),
    ],
)
def test_shipped_policy_and_surrogate_are_refused_with_another_library(tmp_path, changes, named):
    lib = edited_library(tmp_path, **changes)
    env = DesignEnv()
    description = policy_file.read_description(SHIPPED_POLICY)
    with pytest.raises(PolicyFileError, match=f"made for another module library than this one \\(.*{named}"):
        policy_file.check_layout(SHIPPED_POLICY, description, env.observation_space, env.action_space, lib)
    with pytest.raises(LibraryMismatch, match=f"made for another module library than this one \\(.*{named}"):
        Surrogate.load(DENSE_SURROGATE, lib)
    policy_file.check_layout(SHIPPED_POLICY, description, env.observation_space, env.action_space)
    Surrogate.load(DENSE_SURROGATE)


def test_design_runs_the_plain_ga_when_the_default_screen_was_made_for_another_library(tmp_path, monkeypatch, capsys):
    lib = edited_library(tmp_path, twist_angles_deg=[-30, -15, 0, 15, 30, 45, 60, 75, 90, 105])
    monkeypatch.setattr(library, "load_library", lambda: lib)  # the library in use
    assert cli._design_screen("ga", None, False, None) is None
    assert "the plain GA, unscreened: surrogate file" in capsys.readouterr().err
    with pytest.raises(LibraryMismatch):  # given explicitly, it is refused
        Surrogate.load(DENSE_SURROGATE)


@pytest.fixture
def in_use(monkeypatch):
    """Make a library the one the chain, geometry and URDF read (their caches emptied before and after)."""
    caches = (geometry.part_mesh, geometry.part_inertial, kinematics._module, kinematics.build_chain, urdf._mesh_file)

    def use(lib: Library) -> None:
        for module in (design, geometry, kinematics, urdf):
            monkeypatch.setattr(module, "load_library", lambda *_: lib)
        for cache in caches:
            cache.cache_clear()

    yield use
    for cache in caches:
        cache.cache_clear()


def test_urdf_writes_the_mesh_of_a_new_link_and_of_a_resized_one(tmp_path, in_use):
    s2 = RAW["links"]["S2"]
    links = {**RAW["links"], "S2": {**s2, "port": [0.5, 0.0, -0.015]}, "S3": {**s2, "port": [0.3, 0.0, -0.015]}}
    in_use(edited_library(tmp_path, links=links))
    written = urdf.write_urdf("H1-H4(-45,S3)-H3(45,S2)", tmp_path / "robot")
    for name, length in (("S3", 0.3), ("S2", 0.5)):  # no shipped S3.stl; the shipped S2.stl is 0.4 m long
        bounds = urdf.stl_bounds((written.parent / "meshes" / f"{name}.stl").read_bytes())
        assert bounds[1, 0] == pytest.approx(length, abs=1e-6)
    shipped = (MESH_DIR / "C2.stl").read_bytes()  # a part the edit left as it was keeps its shipped mesh
    assert urdf.mesh_files(urdf.as_chain("H1-H3(C2)"))["C2.stl"] == shipped


def test_pareto_png_spans_the_dof_of_the_library(tmp_path, monkeypatch):
    import matplotlib.figure

    from moirs_gym import design_run
    from moirs_gym.agents.common import DesignResult
    from moirs_gym.evaluator import evaluate

    lib = edited_library(tmp_path, rules={**RAW["rules"], "dof_min": 3, "dof_max": 5})
    monkeypatch.setattr(design_run, "load_library", lambda: lib)
    arm = design.Design.parse("H1-H4(-45,S2)-H3(45,C2)")
    result = DesignResult("ga", arm, evaluate(arm, "case-I-A"), [], 1, 1, 0, 0.0)
    saved = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, *a, **k: saved.append(fig))
    design_run.plot_pareto(result, [], None, tmp_path / "pareto.png", "t")
    assert list(saved[0].axes[0].get_xticks()) == [3, 4, 5]


def test_shipped_references_do_not_score_designs_of_another_library(tmp_path, monkeypatch):
    from moirs_gym.references import REFERENCE_FILE, ReferenceLibraryError, load_references, reference_for

    task = load_task("case-I-A")
    assert reference_for(task) is not None
    lib = edited_library(tmp_path, variants={**RAW["variants"], "L": {**RAW["variants"]["L"], "torque_nominal": 5.0}})
    monkeypatch.setattr(library, "load_library", lambda: lib)
    with pytest.raises(ReferenceLibraryError, match=r"another module library than this one \(variants.L changed\)"):
        load_references.__wrapped__(REFERENCE_FILE)
    load_references.cache_clear()
    assert reference_for(task) is None  # the env gives no score rather than one against another library's best
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1]))  # evaluate.py is a top-level script
    import evaluate

    row = {"task_key": task.key(), "feasible": True, "objective": 1.0}
    assert evaluate.scored([row])[0]["score"] is None  # a study's table too
    load_references.cache_clear()


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"units": {**RAW["units"], 3: {"port": "IP1", "link": True}}}, "units.3.port 'IP1' is none of ports"),
        ({"links": {**RAW["links"], "S2": {**RAW["links"]["S2"], "kind": "Straight"}}}, "links.S2.kind 'Straight'"),
        ({"rules": {**RAW["rules"], "first_variant": "M"}}, "rules.first_variant 'M' is none of variants"),
        ({"rules": {**RAW["rules"], "order": ["H"]}}, "rules.order \\['H'\\] must list each of"),
        ({"twist_angles_deg": [-45, 45, 90]}, "twist_angles_deg \\[-45, 45, 90\\] must hold 0"),
    ],
)
def test_a_library_whose_parts_name_each_other_wrongly_is_refused(tmp_path, changes, message):
    with pytest.raises(library.LibraryError, match=message):
        edited_library(tmp_path, **changes)


def test_the_command_line_says_a_bad_library_in_one_line(tmp_path, monkeypatch, capsys):
    links = {**RAW["links"], "S2": {**RAW["links"]["S2"], "kind": "Straight"}}
    with pytest.raises(library.LibraryError) as refused:
        edited_library(tmp_path, links=links)

    def bad(*_: object) -> Library:
        raise refused.value

    monkeypatch.setattr(cli, "load_library", bad)
    assert cli.main(["evaluate", "H1-H3(S2)", "--task", "case-I-A"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"moirs-gym: error: {refused.value}"]


def test_ppo_ga_refuses_its_shipped_policy_with_another_library_before_any_work(tmp_path, monkeypatch, capsys):
    lib = edited_library(tmp_path, twist_angles_deg=[-30, -15, 0, 15, 30, 45, 60, 75, 90, 105])
    monkeypatch.setattr(library, "load_library", lambda: lib)  # the library in use
    out = tmp_path / "out"
    assert cli.main(["design", "--task", "case-I-A", "--agent", "ppo-ga", "--no-verify", "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()  # no "the plain GA, unscreened" note first
    assert "ppo_dense_v1.policy.zip: made for another module library than this one (twist_angles_deg changed)" in line
    assert not out.exists()


def test_ga_results_tables_the_dof_of_the_library(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "scripts"))
    import ga_results

    lib = edited_library(tmp_path, rules={**RAW["rules"], "dof_min": 3, "dof_max": 5})
    monkeypatch.setattr(ga_results, "load_library", lambda: lib)
    paper = {"feasible": True, "objective": 1.0, "failing": [], "reached": 4, "tsls": 4}
    papers = {case: {**paper, "worst_position_error": 0.0, "worst_penetration": 0.0} for case in ga_results.CASES}
    assert "| case | 3 DoF | 4 DoF | 5 DoF |\n|---|---|---|---|\n" in ga_results.table([], papers, 100, 1, 1)


def test_design_study_names_the_libraries_nominal_torques(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "scripts"))
    import design_study

    assert "(12 Nm for H, 3.6 Nm for L)" in design_study.tables(tmp_path, [], [0], {})  # the shipped library's
    lib = edited_library(tmp_path, variants={**RAW["variants"], "L": {**RAW["variants"]["L"], "torque_nominal": 5.0}})
    monkeypatch.setattr(design_study, "load_library", lambda: lib)
    assert "(12 Nm for H, 5 Nm for L)" in design_study.tables(tmp_path, [], [0], {})
