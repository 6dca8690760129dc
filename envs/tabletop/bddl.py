"""A reader for LIBERO's BDDL task files: one file into one frozen ``Problem``.

LIBERO (Liu et al., NeurIPS 2023 Datasets and Benchmarks) defines each task in a
BDDL file (``libero/libero/bddl_files/<suite>/<task>.bddl``): the language
instruction, the fixtures and objects with their categories, the placement regions
(a target, rectangles of ``(x_min, y_min, x_max, y_max)``, a yaw range), the
initial predicates and the goal. The three suites that DisDP evaluates
(LIBERO-Spatial, -Object and -Goal) are kept as data in ``envs/tabletop/libero_bddl``
(from the ``hf-libero`` 0.1.6 wheel, MIT licence: see the LICENSE file there).

This module is our own reader, not the ``bddl`` package: it follows LIBERO's
``robosuite_parse_problem`` and ``get_regions`` (``libero/libero/envs/bddl_utils.py``)
in what it keeps, with three choices of ours:

* a region's full name is ``<target>_<name>`` as LIBERO's ``get_regions`` builds it
  (``main_table_plate_region``, ``wooden_cabinet_1_top_region``): predicates name
  regions that way, and two fixtures may each declare a ``top_region``;
* the instruction keeps the file's capitals (``bddl.parsing.scan_tokens`` lowercases
  the whole file); predicate names are case-insensitive and stored canonical
  (``On``, ``In``, ``Open``, ``Close``, ``Turnon``, ``Turnoff``);
* the goal is a tree, ``And`` of atoms, the only form LIBERO's
  ``_check_success`` evaluates (it ands the goal's atoms); any other connective is
  an error here rather than a goal that is silently read otherwise.

``SUITE_TASKS`` is LIBERO's task order per suite (``libero_suite_task_map.py``), so
task ``i`` of a suite here is LIBERO's task ``i``; ``benchmark_language`` is the
instruction LIBERO's benchmark gives policies (``grab_language_from_filename``: the
file name with spaces), which is not the file's ``:language`` text.
"""

from __future__ import annotations

import dataclasses
import pathlib
import re

BDDL_DIR = pathlib.Path(__file__).parent / "libero_bddl"
SUITES = ("libero_spatial", "libero_object", "libero_goal")

# LIBERO's task order (libero/libero/benchmark/libero_suite_task_map.py).
SUITE_TASKS: dict[str, tuple[str, ...]] = {
    "libero_spatial": (
        "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate",
        "pick_up_the_black_bowl_next_to_the_ramekin_and_place_it_on_the_plate",
        "pick_up_the_black_bowl_from_table_center_and_place_it_on_the_plate",
        "pick_up_the_black_bowl_on_the_cookie_box_and_place_it_on_the_plate",
        "pick_up_the_black_bowl_in_the_top_drawer_of_the_wooden_cabinet_and_place_it_on_the_plate",
        "pick_up_the_black_bowl_on_the_ramekin_and_place_it_on_the_plate",
        "pick_up_the_black_bowl_next_to_the_cookie_box_and_place_it_on_the_plate",
        "pick_up_the_black_bowl_on_the_stove_and_place_it_on_the_plate",
        "pick_up_the_black_bowl_next_to_the_plate_and_place_it_on_the_plate",
        "pick_up_the_black_bowl_on_the_wooden_cabinet_and_place_it_on_the_plate",
    ),
    "libero_object": (
        "pick_up_the_alphabet_soup_and_place_it_in_the_basket",
        "pick_up_the_cream_cheese_and_place_it_in_the_basket",
        "pick_up_the_salad_dressing_and_place_it_in_the_basket",
        "pick_up_the_bbq_sauce_and_place_it_in_the_basket",
        "pick_up_the_ketchup_and_place_it_in_the_basket",
        "pick_up_the_tomato_sauce_and_place_it_in_the_basket",
        "pick_up_the_butter_and_place_it_in_the_basket",
        "pick_up_the_milk_and_place_it_in_the_basket",
        "pick_up_the_chocolate_pudding_and_place_it_in_the_basket",
        "pick_up_the_orange_juice_and_place_it_in_the_basket",
    ),
    "libero_goal": (
        "open_the_middle_drawer_of_the_cabinet",
        "put_the_bowl_on_the_stove",
        "put_the_wine_bottle_on_top_of_the_cabinet",
        "open_the_top_drawer_and_put_the_bowl_inside",
        "put_the_bowl_on_top_of_the_cabinet",
        "push_the_plate_to_the_front_of_the_stove",
        "put_the_cream_cheese_in_the_bowl",
        "turn_on_the_stove",
        "put_the_bowl_on_the_plate",
        "put_the_wine_bottle_on_the_rack",
    ),
}

# Predicate name (lowercase, as LIBERO's VALIDATE_PREDICATE_FN_DICT keys it) -> (canonical
# name, arity). LIBERO's "up", "true", "false" and "printjointstate" appear in none of
# the three suites and are not read.
PREDICATES: dict[str, tuple[str, int]] = {
    "on": ("On", 2),
    "in": ("In", 2),
    "open": ("Open", 1),
    "close": ("Close", 1),
    "turnon": ("Turnon", 1),
    "turnoff": ("Turnoff", 1),
}
WORKSPACES = ("table", "floor")  # the categories of the fixture regions are drawn on
DEFAULT_RGBA = (0.0, 0.0, 1.0, 0.0)  # get_regions' default


class BDDLError(ValueError):
    """A file that is not a LIBERO problem this reader understands."""


@dataclasses.dataclass(frozen=True)
class Entity:
    """A fixture or object instance.

    Attributes:
      name: instance name (``wooden_cabinet_1``).
      category: LIBERO's object category (``wooden_cabinet``), the key of its
        ``OBJECTS_DICT``.
    """

    name: str
    category: str


@dataclasses.dataclass(frozen=True)
class Region:
    """A placement or goal region.

    Attributes:
      name: full name as predicates refer to it, ``<target>_<local_name>``.
      local_name: the name as declared in ``:regions``.
      target: what it lies on: the workspace (``main_table``, ``floor``) or a fixture
        or object instance, whose own site of ``local_name`` then gives its box.
      ranges: rectangles ``(x_min, y_min, x_max, y_max)``, metres, in the workspace
        frame (the table top's centre); empty for a region on a fixture or object.
      yaw_rotation: ``(low, high)`` radians; LIBERO's default ``(0, 0)``.
      rgba: display colour; LIBERO's default ``(0, 0, 1, 0)``.
    """

    name: str
    local_name: str
    target: str
    ranges: tuple[tuple[float, float, float, float], ...]
    yaw_rotation: tuple[float, float]
    rgba: tuple[float, float, float, float]


@dataclasses.dataclass(frozen=True)
class Atom:
    """One predicate applied to instance or region names, e.g. ``On(plate_1, main_table_plate_region)``."""

    predicate: str
    args: tuple[str, ...]

    def __str__(self) -> str:
        return f"({self.predicate} {' '.join(self.args)})"


@dataclasses.dataclass(frozen=True)
class And:
    """Conjunction of atoms: a LIBERO goal."""

    children: tuple[Atom, ...]

    def atoms(self) -> tuple[Atom, ...]:
        return self.children


@dataclasses.dataclass(frozen=True)
class Problem:
    """One LIBERO task as its BDDL file states it.

    Attributes:
      task: file stem (``open_the_middle_drawer_of_the_cabinet``).
      suite: folder name (``libero_goal``), or "" for a file outside the suites.
      problem_name: ``LIBERO_Tabletop_Manipulation`` or ``LIBERO_Floor_Manipulation``.
      domain: ``robosuite``.
      language: the ``:language`` text, as written in the file.
      fixtures: fixture instances, the workspace (``main_table``, ``floor``) among them.
      objects: movable object instances.
      regions: in file order.
      obj_of_interest: names from ``:obj_of_interest``.
      init: initial atoms, in file order (LIBERO's samplers are appended in this order).
      goal: the goal tree.
    """

    task: str
    suite: str
    problem_name: str
    domain: str
    language: str
    fixtures: tuple[Entity, ...]
    objects: tuple[Entity, ...]
    regions: tuple[Region, ...]
    obj_of_interest: tuple[str, ...]
    init: tuple[Atom, ...]
    goal: And

    @property
    def benchmark_language(self) -> str:
        """The instruction LIBERO's benchmark hands to policies: the file name with spaces
        (``libero/libero/benchmark/__init__.py``, ``grab_language_from_filename``)."""
        return " ".join(self.task.split("_"))

    @property
    def workspace(self) -> str:
        """Name of the fixture the table regions are drawn on (``main_table``, ``floor``)."""
        (name,) = [f.name for f in self.fixtures if f.category in WORKSPACES]
        return name

    def category(self, name: str) -> str:
        """Category of a fixture or object instance."""
        for e in self.fixtures + self.objects:
            if e.name == name:
                return e.category
        raise KeyError(name)

    def region(self, name: str) -> Region:
        """Region by full name."""
        for r in self.regions:
            if r.name == name:
                return r
        raise KeyError(name)

    def is_fixture(self, name: str) -> bool:
        return any(f.name == name for f in self.fixtures)

    def orphan_regions(self) -> frozenset[str]:
        """Regions whose target is not in the scene. LIBERO-Goal's files declare
        ``right_region`` and ``left_region`` of a ``bowl_drainer_1`` that none of them
        holds; LIBERO finds no site for them and skips them, and so may we, as long as
        no predicate names one (``parse`` checks)."""
        instances = {e.name for e in self.fixtures + self.objects}
        return frozenset(r.name for r in self.regions if r.target not in instances)

    def names(self) -> frozenset[str]:
        """Every name a predicate may refer to: instances and regions."""
        return frozenset(e.name for e in self.fixtures + self.objects) | frozenset(
            r.name for r in self.regions
        )


def tokenize(text: str) -> list:
    """Nested lists of string tokens of an s-expression text; ``;`` comments dropped.
    Case is kept (LIBERO's reader lowercases; we keep the instruction's capitals)."""
    text = re.sub(r";.*$", "", text, flags=re.MULTILINE)
    stack: list[list] = [[]]
    for tok in re.findall(r"[()]|[^\s()]+", text):
        if tok == "(":
            stack.append([])
        elif tok == ")":
            if len(stack) == 1:
                raise BDDLError("unbalanced ')'")
            done = stack.pop()
            stack[-1].append(done)
        else:
            stack[-1].append(tok)
    if len(stack) != 1:
        raise BDDLError("unbalanced '('")
    if len(stack[0]) != 1 or not isinstance(stack[0][0], list):
        raise BDDLError("expected one top-level (define ...)")
    return stack[0][0]


def _typed_list(group: list) -> tuple[Entity, ...]:
    """``a b - cat c - cat2`` into entities, as LIBERO's parser reads ``:objects``."""
    out, pending, i = [], [], 0
    while i < len(group):
        tok = group[i]
        if tok == "-":
            if i + 1 >= len(group) or not pending:
                raise BDDLError(f"dangling '-' in {group}")
            out.extend(Entity(n, group[i + 1]) for n in pending)
            pending, i = [], i + 2
        else:
            pending.append(tok)
            i += 1
    if pending:
        raise BDDLError(f"untyped names {pending}")
    return tuple(out)


def _numbers(group: list, n: int, what: str) -> tuple[float, ...]:
    if len(group) != n or any(isinstance(x, list) for x in group):
        raise BDDLError(f"{what}: expected {n} numbers, got {group}")
    return tuple(float(x) for x in group)


def _region(decl: list) -> Region:
    local, target, ranges, yaw, rgba = decl[0], None, [], (0.0, 0.0), DEFAULT_RGBA
    for attr in decl[1:]:
        key = attr[0].lower()
        if key == ":target":
            target = attr[1]
        elif key == ":ranges":
            ranges = [_numbers(r, 4, f"{local} range") for r in attr[1]]
        elif key == ":yaw_rotation":
            for value in attr[1]:  # LIBERO keeps the last pair
                yaw = _numbers(value, 2, f"{local} yaw_rotation")
        elif key == ":rgba":
            rgba = _numbers(attr[1], 4, f"{local} rgba")
        else:
            raise BDDLError(f"region {local}: unknown attribute {attr[0]}")
    if target is None:
        raise BDDLError(f"region {local} has no :target")
    for x0, y0, x1, y1 in ranges:
        if x1 < x0 or y1 < y0:
            raise BDDLError(f"region {local}: range ({x0}, {y0}, {x1}, {y1}) is not min, max")
    return Region(f"{target}_{local}", local, target, tuple(ranges), yaw, rgba)


def _atom(expr: list) -> Atom:
    if not expr or isinstance(expr[0], list):
        raise BDDLError(f"not an atom: {expr}")
    key = expr[0].lower()
    if key not in PREDICATES:
        raise BDDLError(f"unknown predicate {expr[0]}")
    name, arity = PREDICATES[key]
    args = expr[1:]
    if len(args) != arity or any(isinstance(a, list) for a in args):
        raise BDDLError(f"{name} takes {arity} names, got {args}")
    return Atom(name, tuple(args))


def _goal(expr: list) -> And:
    if isinstance(expr, list) and expr and isinstance(expr[0], str) and expr[0].lower() == "and":
        return And(tuple(_atom(e) for e in expr[1:]))
    return And((_atom(expr),))  # a bare atom: LIBERO's package_predicates reads it so too


def parse(text: str, task: str = "", suite: str = "") -> Problem:
    """A ``Problem`` from BDDL text; raises ``BDDLError`` on what it cannot read and on
    predicates or region targets that name nothing declared."""
    tree = tokenize(text)
    if not tree or tree[0] != "define":
        raise BDDLError("not a (define ...) file")
    fields: dict[str, object] = {}
    for group in tree[1:]:
        head = group[0].lower()
        if head == "problem":
            fields["problem_name"] = group[1]
        elif head == ":domain":
            fields["domain"] = group[1]
        elif head == ":language":
            fields["language"] = " ".join(group[1:])
        elif head == ":regions":
            fields["regions"] = tuple(_region(r) for r in group[1:])
        elif head == ":fixtures":
            fields["fixtures"] = _typed_list(group[1:])
        elif head == ":objects":
            fields["objects"] = _typed_list(group[1:])
        elif head == ":obj_of_interest":
            fields["obj_of_interest"] = tuple(group[1:])
        elif head == ":init":
            fields["init"] = tuple(_atom(a) for a in group[1:])
        elif head == ":goal":
            if len(group) != 2:
                raise BDDLError("(:goal ...) holds one expression")
            fields["goal"] = _goal(group[1])
        else:
            raise BDDLError(f"unknown section {group[0]}")
    missing = {"problem_name", "domain", "language", "fixtures", "objects", "init", "goal"} - set(
        fields
    )
    if missing:
        raise BDDLError(f"missing sections {sorted(missing)}")
    fields.setdefault("regions", ())
    fields.setdefault("obj_of_interest", ())
    problem = Problem(task=task, suite=suite, **fields)  # type: ignore[arg-type]
    _validate(problem)
    return problem


def _validate(p: Problem) -> None:
    instances = [e.name for e in p.fixtures + p.objects]
    if len(set(instances)) != len(instances):
        raise BDDLError("an instance is declared twice")
    if len({r.name for r in p.regions}) != len(p.regions):
        raise BDDLError("a region is declared twice")
    if sum(f.category in WORKSPACES for f in p.fixtures) != 1:
        raise BDDLError(f"expected one workspace fixture of {WORKSPACES}")
    for r in p.regions:
        if (r.target == p.workspace) != bool(r.ranges):
            raise BDDLError(f"region {r.name}: workspace regions, and only they, have ranges")
    known = p.names()
    for atom in p.init + p.goal.atoms():
        for a in atom.args:
            if a not in known:
                raise BDDLError(f"{atom}: {a} is not declared")
            if a in p.orphan_regions():
                raise BDDLError(f"{atom}: the target of region {a} is not declared")
    for a in p.obj_of_interest:
        if a not in known:
            raise BDDLError(f"obj_of_interest {a} is not declared")


def load(suite: str, task: str) -> Problem:
    """One task of the three suites kept in ``BDDL_DIR``."""
    path = BDDL_DIR / suite / f"{task}.bddl"
    return parse(path.read_text(), task=task, suite=suite)


def load_suite(suite: str) -> tuple[Problem, ...]:
    """The ten tasks of a suite in LIBERO's order."""
    return tuple(load(suite, t) for t in SUITE_TASKS[suite])
