"""The ObjectNav action set (Habitat's "v1" ids): the one place these numbers live."""

from enum import IntEnum


class Action(IntEnum):
    STOP = 0
    MOVE_FORWARD = 1
    TURN_LEFT = 2
    TURN_RIGHT = 3
    LOOK_UP = 4
    LOOK_DOWN = 5


NUM_ACTIONS = len(Action)
ACTION_NAMES = tuple(a.name.lower() for a in Action)
