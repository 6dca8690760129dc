"""LIBERO's 30 BDDL files of LIBERO-Spatial, -Object and -Goal, read by ``envs.tabletop.bddl``:
every file parses into names that exist, the instruction is the file's own text, and
facts read off three files by hand hold. Parsing is plain Python: no JAX here."""

from __future__ import annotations

import math
import re

import pytest

from envs.tabletop import bddl

ALL = [(s, t) for s in bddl.SUITES for t in bddl.SUITE_TASKS[s]]


def test_each_suite_has_its_ten_files_and_no_others():
    for suite in bddl.SUITES:
        on_disk = sorted(p.stem for p in (bddl.BDDL_DIR / suite).glob("*.bddl"))
        assert len(on_disk) == 10
        assert sorted(bddl.SUITE_TASKS[suite]) == on_disk
        assert len(bddl.load_suite(suite)) == 10
    assert (bddl.BDDL_DIR / "LICENSE").read_text().count("MIT License") == 1


@pytest.mark.parametrize("suite,task", ALL, ids=[t for _, t in ALL])
def test_file_parses_and_refers_only_to_what_it_declares(suite, task):
    p = bddl.load(suite, task)
    text = (bddl.BDDL_DIR / suite / f"{task}.bddl").read_text()
    (language,) = re.findall(r"\(:language ([^)]*)\)", text)
    assert p.language == language.strip() and p.language
    assert p.domain == "robosuite"
    assert p.problem_name == (
        "LIBERO_Floor_Manipulation" if suite == "libero_object" else "LIBERO_Tabletop_Manipulation"
    )
    assert p.workspace == ("floor" if suite == "libero_object" else "main_table")
    instances = {e.name for e in p.fixtures + p.objects}
    live_regions = {r.name for r in p.regions} - p.orphan_regions()
    for atom in p.init + p.goal.atoms():
        for arg in atom.args:
            assert arg in instances | live_regions, (atom, arg)
    # Every object and fixture but the workspace is placed by one init atom (LIBERO's
    # samplers place what ``:init`` places and nothing else).
    placed = [a.args[0] for a in p.init if a.predicate in ("On", "In")]
    assert sorted(placed) == sorted(instances - {p.workspace})
    assert 1 <= len(p.goal.atoms()) and isinstance(p.goal, bddl.And)
    for r in p.regions:
        if r.target == p.workspace:
            assert len(r.ranges) == 1
            x0, y0, x1, y1 = r.ranges[0]
            assert x0 <= x1 and y0 <= y1 and max(map(abs, r.ranges[0])) < 0.5
        assert r.name == f"{r.target}_{r.local_name}"
        assert r.yaw_rotation[0] <= r.yaw_rotation[1]
    # The benchmark's instruction is the file name's words.
    assert p.benchmark_language == task.replace("_", " ")


def test_goal_drawer_task_by_hand():
    """libero_goal/open_the_middle_drawer_of_the_cabinet.bddl, read by hand."""
    p = bddl.load("libero_goal", "open_the_middle_drawer_of_the_cabinet")
    assert p.language == "Open the middle layer of the drawer"
    assert p.goal == bddl.And((bddl.Atom("Open", ("wooden_cabinet_1_middle_region",)),))
    assert p.fixtures == (
        bddl.Entity("main_table", "table"),
        bddl.Entity("wooden_cabinet_1", "wooden_cabinet"),
        bddl.Entity("flat_stove_1", "flat_stove"),
        bddl.Entity("wine_rack_1", "wine_rack"),
    )
    assert [o.name for o in p.objects] == [
        "akita_black_bowl_1",
        "cream_cheese_1",
        "wine_bottle_1",
        "plate_1",
    ]
    cab = p.region("main_table_cabinet_region")
    assert cab.target == "main_table" and cab.ranges == ((0.02, -0.25, 0.04, -0.23),)
    assert cab.yaw_rotation == (math.pi, math.pi)
    assert p.region("main_table_stove_region").yaw_rotation == (0.0, 0.0)  # LIBERO's default
    assert p.region("wooden_cabinet_1_middle_region").ranges == ()
    # Two fixtures each declare a ``top_region``: the full names keep them apart.
    assert p.region("wine_rack_1_top_region").target == "wine_rack_1"
    assert p.region("wooden_cabinet_1_top_region").target == "wooden_cabinet_1"
    # Regions of a bowl drainer that the scene does not hold.
    assert p.orphan_regions() == {"bowl_drainer_1_right_region", "bowl_drainer_1_left_region"}
    assert bddl.Atom("On", ("wooden_cabinet_1", "main_table_cabinet_region")) in p.init
    assert p.obj_of_interest == ("wooden_cabinet_1_middle_region",)
    # Goal "open the top drawer and put the bowl inside": only the In atom.
    q = bddl.load("libero_goal", "open_the_top_drawer_and_put_the_bowl_inside")
    assert q.goal.atoms() == (
        bddl.Atom("In", ("akita_black_bowl_1", "wooden_cabinet_1_top_region")),
    )
    t = bddl.load("libero_goal", "turn_on_the_stove")
    assert t.goal.atoms() == (bddl.Atom("Turnon", ("flat_stove_1",)),)


def test_spatial_drawer_task_by_hand():
    """libero_spatial/pick_up_the_black_bowl_in_the_top_drawer_of_the_wooden_cabinet_...bddl."""
    p = bddl.load("libero_spatial", bddl.SUITE_TASKS["libero_spatial"][4])
    assert p.task.startswith("pick_up_the_black_bowl_in_the_top_drawer")
    assert p.language == (
        "Pick the akita black bowl in the top layer of the wooden cabinet and place it on the plate"
    )
    assert p.benchmark_language == (
        "pick up the black bowl in the top drawer of the wooden cabinet and place it on the plate"
    )
    # ``akita_black_bowl_1 akita_black_bowl_2 - akita_black_bowl``: two of one category.
    assert (
        p.category("akita_black_bowl_1") == p.category("akita_black_bowl_2") == "akita_black_bowl"
    )
    assert p.category("cookies_1") == "cookies"
    assert p.init[:3] == (
        bddl.Atom("In", ("akita_black_bowl_1", "wooden_cabinet_1_top_region")),
        bddl.Atom("On", ("akita_black_bowl_2", "wooden_cabinet_1_top_side")),
        bddl.Atom("Open", ("wooden_cabinet_1_top_region",)),
    )
    cab = p.region("main_table_cabinet_region")
    assert cab.ranges == ((0.02, -0.28, 0.04, -0.26),)
    assert cab.yaw_rotation == (2.6613777765410678, 2.7242096296128633)
    assert p.goal.atoms() == (bddl.Atom("On", ("akita_black_bowl_1", "plate_1")),)
    assert p.obj_of_interest == ("akita_black_bowl_1", "plate_1")


def test_object_task_by_hand():
    """libero_object/pick_up_the_milk_and_place_it_in_the_basket.bddl: on the floor, the
    basket an object, five other groceries."""
    p = bddl.load("libero_object", "pick_up_the_milk_and_place_it_in_the_basket")
    assert p.problem_name == "LIBERO_Floor_Manipulation"
    assert p.fixtures == (bddl.Entity("floor", "floor"),)
    assert len(p.objects) == 7 and p.category("basket_1") == "basket"
    assert not p.is_fixture("basket_1")
    assert p.goal.atoms() == (bddl.Atom("In", ("milk_1", "basket_1_contain_region")),)
    assert p.region("floor_bin_region").ranges == ((-0.01, 0.25, 0.01, 0.27),)
    assert p.region("basket_1_contain_region").target == "basket_1"
    assert bddl.Atom("On", ("milk_1", "floor_target_object_region")) in p.init


def test_suite_order_is_libero_s():
    assert bddl.SUITE_TASKS["libero_goal"][0] == "open_the_middle_drawer_of_the_cabinet"
    assert bddl.SUITE_TASKS["libero_goal"][7] == "turn_on_the_stove"
    assert (
        bddl.SUITE_TASKS["libero_object"][0]
        == "pick_up_the_alphabet_soup_and_place_it_in_the_basket"
    )


MINIMAL = """(define (problem P) (:domain robosuite) (:language Do it)
  (:regions (r (:target main_table) (:ranges ((0 0 0.1 0.1)))))
  (:fixtures main_table - table) (:objects a_1 - a)
  (:obj_of_interest a_1)
  (:init (On a_1 main_table_r))
  (:goal GOAL))"""


def test_parse_rejects_what_it_cannot_read():
    ok = bddl.parse(MINIMAL.replace("GOAL", "(On a_1 main_table_r)"))
    assert ok.goal.atoms() == (bddl.Atom("On", ("a_1", "main_table_r")),)
    assert ok.language == "Do it"
    for goal, msg in [
        ("(Or (On a_1 main_table_r))", "unknown predicate"),
        ("(And (Not (On a_1 main_table_r)))", "unknown predicate"),
        ("(And (On a_1 b_1))", "not declared"),
        ("(And (Open a_1 main_table_r))", "takes 1"),
    ]:
        with pytest.raises(bddl.BDDLError, match=msg):
            bddl.parse(MINIMAL.replace("GOAL", goal))
    with pytest.raises(bddl.BDDLError, match="unbalanced"):
        bddl.parse(MINIMAL.replace("GOAL", "(And (On a_1 main_table_r)"))
    with pytest.raises(bddl.BDDLError, match="not min, max"):
        bddl.parse(
            MINIMAL.replace("0 0 0.1 0.1", "0.1 0 0 0.1").replace("GOAL", "(On a_1 main_table_r)")
        )
