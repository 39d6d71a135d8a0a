"""The paper reproduction's claims (moirs_gym.paper), checked with the real evaluator."""

from __future__ import annotations

from moirs_gym import paper
from moirs_gym.design import Design, all_designs
from moirs_gym.task import load_task


def test_all_designs_lists_every_valid_composition_once():
    designs = all_designs(3, conventional_only=True)
    # The first module H, H before L, units 1/2 bare, 3/4 with one of 4 links, twist 0: 3 splits x 10^3.
    assert len(designs) == len(set(designs)) == 3000
    assert all(d.is_valid(conventional_only=True) for d in designs)
    assert Design.parse("H1-H4(C2)-H4(S2)") in designs and Design.parse("H1-L4(C2)-L4(S2)") in designs


def test_conventional_claim_is_judged_on_every_composition():
    """A random sample of 2000 (~1,090 distinct) missed the 4 feasible arms; all 3,000 are evaluated."""
    conv = paper.conventional_arms(load_task("case-I-A"), workers=2)
    assert conv["compositions"] == 3000
    assert conv["feasible"] >= 1 and conv["reach_and_collision_free"] >= conv["feasible"]
    assert "H1-H4(C2)-H4(S2)" in conv["feasible_compositions"]  # FEASIBLE, 3.862 Nm (moirs-gym evaluate)
    claim = paper.conventional_claim(conv)
    assert not claim["holds"]
    assert f"{conv['reach_all']} of all 3000 conventional 3-DoF compositions reach all TSLs" in claim["ours"]
    assert f"; {conv['feasible']} feasible (the lightest {conv['lightest_feasible']}" in claim["ours"]
    assert "H1-H4(C2)-H4(S2)" in paper._conventional_line(conv)  # the docs' bullet names the feasible arms
