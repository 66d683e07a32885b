"""Placement priors as data: where each asset kind goes in a house (ProcTHOR-style).

One ``PlacementPrior`` row per MP3D category and clutter kind:

- ``rooms``: weight 0 / 1 / 2 for each of ROOM_TYPES (0 = never, 1 = sometimes, 2 = typical).
- ``anchor``: where in the room the asset stands:
    "corner"  against two walls (the asset's back, -x, on one wall and a side on the other);
    "wall"    back (-x) against a wall, 0.05 m gap, front (+x) facing the room;
    "middle"  free-standing, away from walls;
    "on_wall" hung on a wall: back on the wall plane, bottom at ``wall_height`` above the floor;
    "on_top"  standing on another asset listed in ``on`` (its top surface).
  ``variant_anchors`` overrides the anchor (and ``on``) for particular variants of
  rimbench.scenes.assets (a wall-mounted tv, a table-top plant or monitor).
- ``min_count`` / ``max_count``: how many per room of an allowed type (outside groups).
- ``on``: kinds the asset may sit on; ``floor_ok`` says whether it may also stand on the floor.
- ``front_clearance``: free space kept in front (+x) of the asset (0.5 m for edge furniture).

Asset groups (``GROUPS``) place several kinds together around an anchor kind: dining table
with 2-7 chairs around it, sofa facing a tv_monitor with an armchair (seating variant 0),
desk (table variant 3) with a chair, bed flanked by 1-2 nightstands (chest_of_drawers
variant 2). The placement algorithm lives elsewhere; this module is only the table.
"""

from __future__ import annotations

from dataclasses import dataclass

from rimbench.errors import RimbenchError
from rimbench.scenes.categories import MP3D_CATEGORIES
from rimbench.scenes.floorplan import ROOM_TYPES

ANCHORS: tuple[str, ...] = ("corner", "wall", "middle", "on_wall", "on_top")


@dataclass(frozen=True)
class PlacementPrior:
    kind: str
    category: str | None  # MP3D category, None for unlabeled clutter
    rooms: tuple[tuple[str, int], ...]  # (room type, weight 0/1/2) for every ROOM_TYPES entry
    anchor: str
    min_count: int = 0
    max_count: int = 1
    on: tuple[str, ...] = ()  # kinds it may stand on (anchor "on_top", or variants placed on_top)
    floor_ok: bool = True  # may stand on the floor (False for on_wall / on_top-only kinds)
    wall_height: tuple[float, float] | None = None  # bottom height range for on_wall placement
    front_clearance: float = 0.5
    variant_anchors: tuple[tuple[int, str], ...] = ()  # (variant, anchor) overrides

    def weight(self, room_type: str) -> int:
        if room_type not in ROOM_TYPES:
            raise RimbenchError(f"unknown room type {room_type!r}; expected one of {', '.join(ROOM_TYPES)}")
        return dict(self.rooms)[room_type]

    def anchor_for(self, variant: int) -> str:
        return dict(self.variant_anchors).get(int(variant), self.anchor)

    def allowed_rooms(self) -> tuple[str, ...]:
        return tuple(r for r, w in self.rooms if w > 0)


@dataclass(frozen=True)
class GroupMember:
    kind: str
    min_count: int
    max_count: int
    relation: str  # "around" (ring around the anchor), "facing" (in front, facing it), "beside", "flank" (both sides), "front" (at its +x side)
    distance: float  # gap between footprints, metres
    variants: tuple[int, ...] = ()  # allowed variants of the member (empty = any)


@dataclass(frozen=True)
class AssetGroup:
    name: str
    anchor_kind: str
    anchor_variants: tuple[int, ...]  # variants of the anchor kind that form this group (empty = any)
    members: tuple[GroupMember, ...]
    rooms: tuple[tuple[str, int], ...]
    probability: float  # chance that an allowed anchor asset is placed as this group


def _rooms(**weights: int) -> tuple[tuple[str, int], ...]:
    for k, w in weights.items():
        if k not in ROOM_TYPES or w not in (0, 1, 2):
            raise ValueError(f"bad room weight {k}={w}")
    return tuple((r, weights.get(r, 0)) for r in ROOM_TYPES)


_TOP_SURFACES = ("table", "counter", "cabinet", "chest_of_drawers")

PRIORS: dict[str, PlacementPrior] = {
    p.kind: p
    for p in (
        PlacementPrior("chair", "chair", _rooms(living_room=1, kitchen=1, dining_room=2, bedroom=1, office=2), "middle", 0, 4,
                       front_clearance=0.4),
        PlacementPrior("table", "table", _rooms(living_room=2, kitchen=1, dining_room=2, bedroom=1, office=2), "middle", 0, 1,
                       variant_anchors=((3, "wall"),)),
        PlacementPrior("picture", "picture", _rooms(living_room=2, kitchen=1, dining_room=2, bedroom=2, bathroom=1, office=1, corridor=2),
                       "on_wall", 0, 3, floor_ok=False, wall_height=(1.1, 1.6), front_clearance=0.0),
        PlacementPrior("cabinet", "cabinet", _rooms(living_room=1, kitchen=1, dining_room=2, bedroom=2, bathroom=1, office=2, corridor=1),
                       "wall", 0, 2),
        PlacementPrior("cushion", "cushion", _rooms(living_room=2, bedroom=2), "on_top", 0, 4,
                       on=("sofa", "bed", "seating"), floor_ok=True, front_clearance=0.0, variant_anchors=((3, "middle"),)),
        PlacementPrior("sofa", "sofa", _rooms(living_room=2, bedroom=1, office=1), "wall", 0, 1),
        PlacementPrior("bed", "bed", _rooms(bedroom=2), "wall", 1, 1, front_clearance=0.6),
        PlacementPrior("chest_of_drawers", "chest_of_drawers", _rooms(living_room=1, bedroom=2, corridor=1), "wall", 0, 2),
        PlacementPrior("plant", "plant", _rooms(living_room=2, kitchen=1, dining_room=1, bedroom=1, bathroom=1, office=2, gym=1, corridor=2),
                       "corner", 0, 2, on=_TOP_SURFACES, front_clearance=0.2, variant_anchors=((3, "on_top"),)),
        PlacementPrior("sink", "sink", _rooms(kitchen=1, bathroom=2), "wall", 1, 1),
        PlacementPrior("toilet", "toilet", _rooms(bathroom=2), "wall", 1, 1, front_clearance=0.6),
        PlacementPrior("stool", "stool", _rooms(living_room=1, kitchen=2, bathroom=1, bedroom=1, office=1), "middle", 0, 3,
                       front_clearance=0.3),
        PlacementPrior("towel", "towel", _rooms(bathroom=2, gym=1, kitchen=1), "on_wall", 1, 2, on=("counter", "bathtub", "cabinet"),
                       floor_ok=False, wall_height=(0.8, 1.2), front_clearance=0.0, variant_anchors=((2, "on_top"),)),
        PlacementPrior("tv_monitor", "tv_monitor", _rooms(living_room=2, bedroom=1, office=2, gym=1), "wall", 0, 1,
                       on=("table", "cabinet", "chest_of_drawers", "counter"), floor_ok=False, wall_height=(0.9, 1.3),
                       variant_anchors=((0, "on_top"), (1, "on_wall"), (2, "on_top"))),
        PlacementPrior("shower", "shower", _rooms(bathroom=2), "corner", 0, 1, front_clearance=0.6),
        PlacementPrior("bathtub", "bathtub", _rooms(bathroom=2), "wall", 0, 1, front_clearance=0.6,
                       variant_anchors=((1, "middle"), (2, "middle"))),
        PlacementPrior("counter", "counter", _rooms(kitchen=2, dining_room=1), "wall", 1, 2, front_clearance=0.9,
                       variant_anchors=((1, "middle"), (2, "corner"))),
        PlacementPrior("fireplace", "fireplace", _rooms(living_room=2, dining_room=1, bedroom=1), "wall", 0, 1, front_clearance=0.8),
        PlacementPrior("gym_equipment", "gym_equipment", _rooms(gym=2, living_room=1, bedroom=1, office=1), "wall", 1, 3,
                       front_clearance=0.6),
        PlacementPrior("seating", "seating", _rooms(living_room=2, bedroom=1, corridor=1, office=1, gym=1), "wall", 0, 2,
                       variant_anchors=((2, "middle"), (3, "corner"))),
        PlacementPrior("clothes", "clothes", _rooms(bedroom=2, bathroom=1, gym=1, corridor=1), "on_top", 0, 2,
                       on=("bed", "chair", "seating", "sofa", "chest_of_drawers"), floor_ok=True, front_clearance=0.0,
                       variant_anchors=((1, "wall"),)),
        # clutter (category None)
        PlacementPrior("box", None, _rooms(living_room=1, kitchen=1, bedroom=1, office=1, corridor=1, gym=1), "corner", 0, 2,
                       front_clearance=0.0),
        PlacementPrior("lamp", None, _rooms(living_room=2, bedroom=1, office=1), "corner", 0, 1, front_clearance=0.0),
        PlacementPrior("table_lamp", None, _rooms(living_room=1, bedroom=2, office=2), "on_top", 0, 2,
                       on=("table", "chest_of_drawers", "cabinet"), floor_ok=False, front_clearance=0.0),
        PlacementPrior("bin", None, _rooms(kitchen=2, bathroom=2, office=2, bedroom=1, living_room=1), "wall", 0, 1,
                       front_clearance=0.0),
        PlacementPrior("bookshelf", None, _rooms(living_room=2, bedroom=1, office=2, corridor=1), "wall", 0, 2),
        PlacementPrior("vase", None, _rooms(living_room=1, dining_room=1, corridor=2), "corner", 0, 1, front_clearance=0.0),
    )
}

GROUPS: tuple[AssetGroup, ...] = (
    AssetGroup("dining", "table", (0, 1), (GroupMember("chair", 2, 7, "around", 0.05, (0, 2)),),
               _rooms(dining_room=2, kitchen=1, living_room=1), 0.9),
    AssetGroup("tv_lounge", "sofa", (), (GroupMember("tv_monitor", 1, 1, "facing", 2.0),
                                         GroupMember("table", 0, 1, "front", 0.4, (2,)),
                                         GroupMember("seating", 0, 1, "beside", 0.3, (0,))),
               _rooms(living_room=2, bedroom=1), 0.8),
    AssetGroup("desk", "table", (3,), (GroupMember("chair", 1, 1, "front", 0.05, (1,)),),
               _rooms(office=2, bedroom=1, living_room=1), 1.0),
    AssetGroup("bedside", "bed", (), (GroupMember("chest_of_drawers", 1, 2, "flank", 0.05, (2,)),),
               _rooms(bedroom=2), 0.9),
)


def prior(kind: str) -> PlacementPrior:
    try:
        return PRIORS[kind]
    except KeyError:
        raise RimbenchError(f"no placement prior for {kind!r}; expected one of {', '.join(PRIORS)}") from None


def kinds_for_room(room_type: str) -> tuple[tuple[str, int], ...]:
    """(kind, weight) of every kind allowed in room_type."""
    if room_type not in ROOM_TYPES:
        raise RimbenchError(f"unknown room type {room_type!r}; expected one of {', '.join(ROOM_TYPES)}")
    return tuple((k, p.weight(room_type)) for k, p in PRIORS.items() if p.weight(room_type) > 0)


assert all(k in PRIORS for k in MP3D_CATEGORIES)
