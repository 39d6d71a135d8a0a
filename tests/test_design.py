"""Compositions: the paper's notation, the design vector and the assembly rules (SPEC §2)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from moirs_gym.design import Design, DesignError, Gene, check_complete, random_design
from moirs_gym.library import load_library

# (composition, conventional_only, expected rule, expected 1-based module index or None)
BAD_COMPOSITIONS = [
    ("", False, "syntax", None),
    ("   ", False, "syntax", None),
    ("garbage", False, "syntax", 1),
    ("H1((", False, "syntax", 1),
    ("H1-H1)", False, "syntax", 2),
    ("H1--H1", False, "syntax", 2),
    ("H1-H1(45,30)", False, "syntax", 2),
    ("H1-H3(45,S1,S2)", False, "syntax", 2),
    ("H1-H1(4.5)", False, "syntax", 2),
    ("X1-H1", False, "variant", 1),
    ("L1-H1", False, "first-variant", 1),
    ("L1-L1", False, "first-variant", 1),
    ("H1-L1-H1", False, "variant-order", 3),
    ("H1-H1-H1-H1", False, "max-count", 4),
    ("H1-H2-H1-H1", False, "max-count", 4),
    ("H1-L1-L1-L1-L1", False, "max-count", 5),
    ("H1-H1-H1-L1-L1-L1-L1", False, "dof", 7),
    ("H1", False, "dof", None),
    ("H3", False, "link", 1),
    ("H1-H4", False, "link", 2),
    ("H1(S1)-H1", False, "link", 1),
    ("H1-H2(15,C1)", False, "link", 2),
    ("H1-H3(X9)", False, "link", 2),
    ("H1-H1(20)", False, "twist", 2),
    ("H1-H1(105)", False, "twist", 2),
    ("H1-H1(-60)", False, "twist", 2),
    ("H5-H1", False, "unit", 1),
    ("H1-H0", False, "unit", 2),
    ("H1-H2(15)", True, "conventional-only", 2),
    ("H1(-45)-H2", True, "conventional-only", 1),
    ("H1-H3(90,S1)-L1", True, "conventional-only", 2),
]


@pytest.mark.parametrize(("text", "conventional", "rule", "index"), BAD_COMPOSITIONS)
def test_bad_composition_names_the_rule_and_module(text: str, conventional: bool, rule: str, index: int | None):
    with pytest.raises(DesignError) as err:
        Design.parse(text, conventional_only=conventional)
    assert err.value.rule == rule, str(err.value)
    assert err.value.index == index, str(err.value)
    assert f"[rule: {rule}]" in str(err.value)
    if index is not None:
        assert str(err.value).startswith(f"module {index}: ")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        # int(), \d and \w take other scripts' digits: the first two read as H1-H2(90) and H1-H2 before
        (
            "H1-H2(\u096f\u0966)",
            "module 2: cannot read argument '\u096f\u0966' of 'H2(\u096f\u0966)' (the notation is ASCII",
        ),
        ("H\u0967-H2", "module 1: cannot read 'H\u0967'"),
        ("H1-H3(S\u0661)", "module 2: cannot read argument 'S\u0661'"),
        # empty arguments were dropped: these read as H1-H2 and H1-H2(45)
        ("H1-H2()", "module 2: empty brackets in 'H2()'; leave them out when there is no twist or link [rule: syntax]"),
        ("H1-H2( )", "module 2: empty brackets in 'H2( )'"),
        ("H1-H2(45,)", "module 2: empty argument in 'H2(45,)' (a stray comma?) [rule: syntax]"),
        ("H1-H2(,45)", "module 2: empty argument in 'H2(,45)'"),
        ("H1-H3(45,,S1)", "module 2: empty argument in 'H3(45,,S1)'"),
    ],
)
def test_notation_is_ascii_and_has_no_empty_arguments(text: str, message: str):
    with pytest.raises(DesignError, match="^" + re.escape(message)) as err:
        Design.parse(text)
    assert err.value.rule == "syntax"


@pytest.mark.parametrize(
    ("text", "rule", "parsed"),
    [
        # int() raised ValueError past 4300 digits (a traceback from every command), leading zeros too
        ("H1-H2(" + "0" * 5000 + ")", None, "H1-H2"),
        ("H1-H2(-" + "0" * 5000 + "45)", None, "H1-H2(-45)"),
        ("H1-H2(" + "1" * 5000 + ")", "twist", None),
        ("H" + "1" * 5000 + "-H2", "unit", None),
        ("H1-H2-L" + "x" * 5000, "syntax", None),  # quoted whole before: a 5000-character error line
        ("H1-H2-" + "X" * 5000 + "1", "variant", None),
        ("H1-H2(S" + "1" * 5000 + ")", "link", None),
    ],
    ids=["zeros", "zeros-45", "twist", "unit", "syntax", "variant", "link"],
)
def test_a_very_long_module_is_read_or_refused_in_a_short_line(text: str, rule: str | None, parsed: str | None):
    if parsed is not None:
        assert Design.parse(text).format() == parsed
        return
    with pytest.raises(DesignError) as err:
        Design.parse(text)
    assert err.value.rule == rule
    assert len(str(err.value)) < 300, str(err.value)


def test_too_few_modules_is_said_in_good_english():
    with pytest.raises(DesignError, match=r"^1 module; DoF must be in 2\.\.6 \[rule: dof\]$"):
        Design.parse("H1")
    with pytest.raises(DesignError, match=r"^0 modules; DoF must be in 2\.\.6"):
        check_complete([])
    with pytest.raises(DesignError, match=r"^1 module; DoF must be in 2\.\.6"):
        random_design(np.random.default_rng(0), dof=1)


def test_parse_non_string_is_a_syntax_error():
    with pytest.raises(DesignError) as err:
        Design.parse(None)  # type: ignore[arg-type]
    assert err.value.rule == "syntax"


def test_last_variant_rule_on_complete_designs():
    """With more than 3 DoF the last module must be L (only reachable past the H count via check_complete)."""
    genes = [Gene("H", 1)] * 4
    with pytest.raises(DesignError) as err:
        check_complete(genes)
    assert (err.value.rule, err.value.index) == ("last-variant", 4)
    check_complete([Gene("H", 1)] * 3)  # 3 DoF, all H: allowed
    check_complete([Gene("H", 1)] * 3 + [Gene("L", 1)])


def test_parse_without_validation_keeps_a_rule_breaking_design():
    d = Design.parse("L1-H1", validate=False)
    assert d.format() == "L1-H1"
    assert not d.is_valid()


PAPER_COMPOSITIONS = [
    ("H1-H4(-45,S2)-H3(45,C2)", [("H", 1, 0, None), ("H", 4, -45, "S2"), ("H", 3, 45, "C2")]),
    (
        "H1-H2(15)-L2-L1(-45)-L2(60)",
        [("H", 1, 0, None), ("H", 2, 15, None), ("L", 2, 0, None), ("L", 1, -45, None), ("L", 2, 60, None)],
    ),
    ("H1-H2(45)-L3(45,S1)", [("H", 1, 0, None), ("H", 2, 45, None), ("L", 3, 45, "S1")]),
    (
        "H1-H1(45)-L2-L1(60)-L2(15)",
        [("H", 1, 0, None), ("H", 1, 45, None), ("L", 2, 0, None), ("L", 1, 60, None), ("L", 2, 15, None)],
    ),
    (
        "H1-H1(-30)-H2(75)-L3(75,S1)-L1(15)",
        [("H", 1, 0, None), ("H", 1, -30, None), ("H", 2, 75, None), ("L", 3, 75, "S1"), ("L", 1, 15, None)],
    ),
]


@pytest.mark.parametrize(("text", "genes"), PAPER_COMPOSITIONS)
def test_paper_compositions_parse(text: str, genes: list[tuple]):
    d = Design.parse(text)
    assert d.genes == tuple(Gene(*g) for g in genes)
    assert d.dof == len(genes)
    assert d.format() == text
    assert d.is_valid()


def test_conventional_paper_compositions_parse_conventional_only():
    for text in ("H1-H2-H4(S1)-L4(C2)-L1", "H1-H4(S2)-H2-L4(C1)-L1"):
        assert Design.parse(text, conventional_only=True).is_valid(conventional_only=True)


def test_notation_is_forgiving_about_case_spaces_and_argument_order():
    assert Design.parse(" h1 - h3(s1, 45) ").format() == "H1-H3(45,S1)"
    assert Design.parse("H1-H1(+30)").genes[1].twist == 30
    assert Design.parse("H1(0)-H1").format() == "H1-H1"


@pytest.mark.parametrize("seed", range(5))
def test_random_designs_round_trip(seed: int):
    rng = np.random.default_rng(seed)
    lib = load_library()
    for _ in range(200):
        d = random_design(rng)
        assert d.is_valid()
        assert Design.parse(d.format()) == d
        x = d.to_vector(lib)
        assert len(x) == 4 * d.dof + 1 and x[0] == d.dof
        assert Design.from_vector(x, lib) == d
        # Trailing inactive gene slots (a GA's fixed-length chromosome) are ignored.
        assert Design.from_vector(x + [0, 1, 0, 0] * 2, lib) == d
        with pytest.raises(DesignError, match="expected whole numbers, got 0.5"):  # ignored, but still numbers
            Design.from_vector(x + [0.5], lib)


@pytest.mark.parametrize("dof", [2, 3, 4, 5, 6])
def test_random_design_respects_dof_and_conventional(dof: int):
    rng = np.random.default_rng(dof)
    for _ in range(100):
        d = random_design(rng, dof=dof, conventional_only=True)
        assert d.dof == dof
        assert all(g.twist == 0 for g in d.genes)
        assert d.is_valid(conventional_only=True)


def test_random_design_covers_the_gene_space():
    rng = np.random.default_rng(0)
    designs = [random_design(rng) for _ in range(2000)]
    assert {d.dof for d in designs} == {2, 3, 4, 5, 6}
    genes = [g for d in designs for g in d.genes]
    assert {g.unit for g in genes} == {1, 2, 3, 4}
    assert {g.link for g in genes} == {None, "S1", "S2", "C1", "C2"}
    assert {g.twist for g in genes} == set(load_library().twist_angles_deg)
    assert {g.variant for g in genes} == {"H", "L"}


def test_paper_vector_example():
    d = Design.parse("H1-H4(-45,S2)-H3(45,C2)")
    assert d.to_vector() == [3, 0, 1, 0, 0, 0, 4, -45, 2, 0, 3, 45, 4]


BAD_VECTORS = [
    ([], "vector", None),
    ([7] + [0, 1, 0, 0] * 7, "vector", None),
    ([3, 0, 1, 0, 0], "vector", None),
    ([2, 0, 1, 0, 0, 2, 1, 0, 0], "vector", 2),
    ([2, 0, 1, 0, 0, 0, 3, 0, 9], "vector", 2),
    ([2, 1, 1, 0, 0, 0, 1, 0, 0], "first-variant", 1),
    ([2, 0, 1, 0, 0, 0, 1, 20, 0], "twist", 2),
]


@pytest.mark.parametrize(("x", "rule", "index"), BAD_VECTORS)
def test_bad_design_vector(x: list[int], rule: str, index: int | None):
    with pytest.raises(DesignError) as err:
        Design.from_vector(x)
    assert (err.value.rule, err.value.index) == (rule, index)


def test_a_design_from_another_process_is_the_same_cache_key(tmp_path):
    """Designs cache their hash; one pickled where str hashes differ (another PYTHONHASHSEED, as a
    spawned or Ray worker) must still find its entry in this process's dicts."""
    import os
    import pickle
    import subprocess
    import sys

    text = "H1-H4(-45,S2)-H3(45,C2)"
    dumped = tmp_path / "design.pickle"
    code = "import pickle; from moirs_gym.design import Design; "
    code += f"open({str(dumped)!r}, 'wb').write(pickle.dumps(Design.parse({text!r})))"
    for seed in ("1", "2"):
        subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "PYTHONHASHSEED": seed})
        theirs = pickle.loads(dumped.read_bytes())
        ours = Design.parse(text)
        assert theirs == ours and hash(theirs) == hash(ours) and {ours: 1}[theirs] == 1
        assert [hash(g) for g in theirs.genes] == [hash(g) for g in ours.genes]  # genes cache theirs too
