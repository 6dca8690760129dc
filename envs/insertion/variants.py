"""The insertion variants as data: electronic parts, PCB layouts and 3D-printed blocks.

The MVDeepMDP paper (Sec. IV-A) tests on 7 electronic part types that differ in
shape, appearance, number and arrangement of leads, on 3 PCB layouts (1 the
training board; 2 the same board with already-assembled surrounding
components; 3 a different design with another laminate colour and hole
clearance) and on 6 3D-printed blocks inserted into a test mockup whose holes
have a larger clearance. The paper shows photos, not dimensions; the numbers
below are plausible THT parts (2.54 mm pitch families) and blocks of our choosing.

Every object inserts with a rectangular grid of round leads (pegs for the
blocks) into square holes: a lead of radius ``r`` sits in a hole of half side
``r + clearance``, so ``clearance`` is the gap on each side along the board axes
(larger along the diagonals). All lengths are metres, colours RGB in [0, 1].

Structure vs data: the scene's geoms depend only on the lead grid (rows x cols),
so the three layouts of one part build models of identical structure whose
numbers differ (hole sizes, colours, decor poses). Such models stack into one
batched model (``envs.insertion.env.stack_models``) that one compiled step serves.
"""

from __future__ import annotations

import dataclasses

MM = 1e-3


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """An object to insert: a visual body on a rectangular grid of round leads.

    Attributes:
      name: human-readable name.
      rows: leads along y.
      cols: leads along x.
      pitch_x: lead spacing along x, metres.
      pitch_y: lead spacing along y, metres.
      lead_radius: lead (peg) radius, metres.
      lead_length: lead length from tip to body, metres.
      body_half: half extents (x, y, z) of the visual body, metres.
      body_rgb: body colour.
      lead_rgb: lead colour.
    """

    name: str
    rows: int
    cols: int
    pitch_x: float
    pitch_y: float
    lead_radius: float
    lead_length: float
    body_half: tuple[float, float, float]
    body_rgb: tuple[float, float, float]
    lead_rgb: tuple[float, float, float] = (0.78, 0.78, 0.80)

    @property
    def num_leads(self) -> int:
        """Number of leads (rows x cols)."""
        return self.rows * self.cols

    def lead_xy(self) -> list[tuple[float, float]]:
        """Lead positions (x, y) in the part frame, centred on the grid, row-major."""
        return [
            ((c - (self.cols - 1) / 2) * self.pitch_x, (r - (self.rows - 1) / 2) * self.pitch_y)
            for r in range(self.rows)
            for c in range(self.cols)
        ]


@dataclasses.dataclass(frozen=True)
class BoardSpec:
    """The board the object inserts into (a PCB layout or the block mockup).

    Attributes:
      name: human-readable name.
      clearance: hole half side minus lead radius, metres.
      thickness: board thickness, metres.
      insert_depth: depth of the lead tips below the board top at the insertion pose.
      rgb: laminate (or mockup) colour.
      decor: visual-only boxes on the board, each ``(x, y, half_x, half_y, half_z, rgb)``
        in metres: already-assembled components, silkscreen or copper pads. They do
        not collide.
    """

    name: str
    clearance: float
    thickness: float
    insert_depth: float
    rgb: tuple[float, float, float]
    decor: tuple[tuple[float, float, float, float, float, tuple[float, float, float]], ...] = ()


_BLACK = (0.08, 0.08, 0.09)

# Electronic parts 1-7 (part 1 is the training part).
PARTS: dict[int, ObjectSpec] = {
    1: ObjectSpec("radial capacitor, 2 leads", 1, 2, 2.54 * MM, 0.0, 0.30 * MM, 6 * MM,
                  (2.5 * MM, 2.5 * MM, 4.0 * MM), (0.10, 0.20, 0.55)),
    2: ObjectSpec("TO-92 transistor, 3 leads in line", 1, 3, 2.54 * MM, 0.0, 0.25 * MM,
                  6 * MM, (2.4 * MM, 1.0 * MM, 2.4 * MM), _BLACK),
    3: ObjectSpec("tactile switch, 2x2 leads", 2, 2, 6.5 * MM, 4.5 * MM, 0.35 * MM, 5 * MM,
                  (3.0 * MM, 3.0 * MM, 1.8 * MM), (0.15, 0.15, 0.15)),
    4: ObjectSpec("pin header 1x4", 1, 4, 2.54 * MM, 0.0, 0.32 * MM, 6 * MM,
                  (5.1 * MM, 1.27 * MM, 1.27 * MM), _BLACK),
    5: ObjectSpec("DIP-6 optocoupler", 2, 3, 2.54 * MM, 7.62 * MM, 0.28 * MM, 5 * MM,
                  (3.8 * MM, 3.2 * MM, 1.7 * MM), (0.12, 0.12, 0.12)),
    6: ObjectSpec("DIP-8 IC", 2, 4, 2.54 * MM, 7.62 * MM, 0.28 * MM, 5 * MM,
                  (5.0 * MM, 3.2 * MM, 1.7 * MM), (0.12, 0.12, 0.12)),
    7: ObjectSpec("film capacitor, 2 leads 5.08 mm", 1, 2, 5.08 * MM, 0.0, 0.40 * MM, 6 * MM,
                  (3.6 * MM, 1.8 * MM, 3.2 * MM), (0.85, 0.70, 0.10)),
}  # fmt: skip

# 3D-printed blocks 1-6, inserted into the mockup.
BLOCKS: dict[int, ObjectSpec] = {
    1: ObjectSpec("round peg", 1, 1, 0.0, 0.0, 3.0 * MM, 12 * MM,
                  (5 * MM, 5 * MM, 4 * MM), (0.90, 0.35, 0.10)),
    2: ObjectSpec("two pegs", 1, 2, 8.0 * MM, 0.0, 2.0 * MM, 12 * MM,
                  (7 * MM, 4 * MM, 4 * MM), (0.20, 0.60, 0.25)),
    3: ObjectSpec("three pegs in line", 1, 3, 6.0 * MM, 0.0, 1.5 * MM, 12 * MM,
                  (8 * MM, 3.5 * MM, 3 * MM), (0.85, 0.85, 0.20)),
    4: ObjectSpec("four pegs, square", 2, 2, 6.0 * MM, 6.0 * MM, 1.5 * MM, 12 * MM,
                  (5.5 * MM, 5.5 * MM, 3 * MM), (0.30, 0.30, 0.85)),
    5: ObjectSpec("wide round peg", 1, 1, 0.0, 0.0, 4.0 * MM, 12 * MM,
                  (6 * MM, 6 * MM, 3 * MM), (0.75, 0.20, 0.60)),
    6: ObjectSpec("two wide pegs", 1, 2, 10.0 * MM, 0.0, 2.5 * MM, 12 * MM,
                  (8 * MM, 4.5 * MM, 3 * MM), (0.95, 0.95, 0.95)),
}  # fmt: skip

_GREEN, _BLUE = (0.05, 0.38, 0.16), (0.05, 0.18, 0.50)
_ASSEMBLED = (  # layout 2: components already on the board around the insertion site
    (-11 * MM, 6 * MM, 3.0 * MM, 1.5 * MM, 1.5 * MM, (0.55, 0.40, 0.25)),  # resistor
    (10 * MM, -8 * MM, 2.5 * MM, 2.5 * MM, 4.0 * MM, (0.10, 0.20, 0.55)),  # capacitor
    (11 * MM, 7 * MM, 5.0 * MM, 3.2 * MM, 1.7 * MM, (0.12, 0.12, 0.12)),  # DIP IC
    (-9 * MM, -10 * MM, 2.4 * MM, 1.0 * MM, 2.4 * MM, (0.08, 0.08, 0.09)),  # transistor
)
_TRACES = (  # layout 3: a different design, copper traces and pads
    (-12 * MM, 0.0, 6.0 * MM, 0.4 * MM, 0.02 * MM, (0.80, 0.65, 0.30)),
    (0.0, 9 * MM, 0.4 * MM, 5.0 * MM, 0.02 * MM, (0.80, 0.65, 0.30)),
    (9 * MM, -9 * MM, 4.0 * MM, 0.4 * MM, 0.02 * MM, (0.80, 0.65, 0.30)),
    (-8 * MM, 10 * MM, 1.2 * MM, 1.2 * MM, 0.02 * MM, (0.85, 0.85, 0.85)),
)

# PCB layouts 1-3 (layout 1 is the training board).
LAYOUTS: dict[int, BoardSpec] = {
    1: BoardSpec("training PCB", 0.15 * MM, 1.6 * MM, 2.0 * MM, _GREEN),
    2: BoardSpec("PCB with assembled components", 0.15 * MM, 1.6 * MM, 2.0 * MM, _GREEN,
                 _ASSEMBLED),
    3: BoardSpec("other PCB design", 0.08 * MM, 1.6 * MM, 2.0 * MM, _BLUE, _TRACES),
}  # fmt: skip

# The test mockup the blocks go into: larger clearance, thicker, grey.
MOCKUP = BoardSpec("3D-printed block mockup", 0.5 * MM, 6.0 * MM, 4.0 * MM, (0.55, 0.55, 0.58))

MAX_DECOR = max(len(b.decor) for b in (*LAYOUTS.values(), MOCKUP))


def variant(part: int, layout: int, block: int) -> tuple[ObjectSpec, BoardSpec]:
    """The object and board of a variant; ``block > 0`` selects a block on the mockup.

    Raises:
      ValueError: on an id outside the tables.
    """
    if block:
        if block not in BLOCKS:
            raise ValueError(f"block must be 0 (none) or one of {sorted(BLOCKS)}, got {block}")
        return BLOCKS[block], MOCKUP
    if part not in PARTS:
        raise ValueError(f"part must be one of {sorted(PARTS)}, got {part}")
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {sorted(LAYOUTS)}, got {layout}")
    return PARTS[part], LAYOUTS[layout]
