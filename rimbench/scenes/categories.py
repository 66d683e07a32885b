"""The ObjectNav goal categories (MP3D's 21 in task-id order, HM3D's 6)."""

from __future__ import annotations

from rimbench.errors import RimbenchError

MP3D_CATEGORIES: tuple[str, ...] = (
    "chair",
    "table",
    "picture",
    "cabinet",
    "cushion",
    "sofa",
    "bed",
    "chest_of_drawers",
    "plant",
    "sink",
    "toilet",
    "stool",
    "towel",
    "tv_monitor",
    "shower",
    "bathtub",
    "counter",
    "fireplace",
    "gym_equipment",
    "seating",
    "clothes",
)

HM3D_CATEGORIES: tuple[str, ...] = ("chair", "bed", "plant", "toilet", "tv_monitor", "sofa")

_IDS = {name: i for i, name in enumerate(MP3D_CATEGORIES)}


def category_id(name: str) -> int:
    """Task id of an MP3D category (its index in MP3D_CATEGORIES)."""
    try:
        return _IDS[name]
    except (KeyError, TypeError):
        raise RimbenchError(
            f"unknown category {name!r}; expected one of {', '.join(MP3D_CATEGORIES)}"
        ) from None
