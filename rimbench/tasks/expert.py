"""The shortest-path follower: the `oracle` policy's brain and the `shortest` demo expert.

A greedy follower (Habitat's ShortestPathFollower) gets stuck in doorways: with 30 deg turns
and 0.25 m steps from a random start heading, the TIAGo++'s 0.27 m radius leaves a band of
a few centimetres through a 0.9 m door that greedy steps rarely hit. So the follower plans
in the agent's own action space: A* over (position, heading) states reached by
move_forward / turn_left / turn_right, each costing one action, guided by the geodesic
distance to the goal, until a state within the success distance of a view point; then it
replays the plan (the moves are deterministic) and re-plans only if the agent strays.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from rimbench.scenes.navigability import GeodesicField, NavigationMesh, segment_is_navigable
from rimbench.tasks.actions import Action

MAX_EXPANSIONS = 30000
HEURISTIC_WEIGHT = 1.5       # > 1 trades a few extra actions for much faster planning


def wrap_angle(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


class ShortestPathFollower:
    def __init__(self, nav: NavigationMesh, field: GeodesicField, forward_step: float,
                 turn_angle: float, success_distance: float):
        self.nav, self.field = nav, field
        self.forward_step, self.turn_angle = forward_step, turn_angle
        self.success_distance = success_distance
        self._plan: list[tuple[Action, tuple]] = []

    @staticmethod
    def _key(position, yaw) -> tuple:
        return (round(position[0] * 100), round(position[1] * 100),
                round(math.degrees(wrap_angle(yaw))) % 360)

    def action(self, position, yaw: float) -> Action:
        position = np.asarray(position, dtype=float)
        key = self._key(position, yaw)
        if self._plan and self._plan[0][1] == key:
            return self._plan.pop(0)[0]
        self._plan = self._search(position, yaw)
        if not self._plan:
            return Action.STOP
        return self._plan.pop(0)[0]

    def _distance(self, position) -> float:
        """Geodesic distance to the goal: the field's cell value, exact near the goal.

        The cell value (no sub-cell correction) guides the search cheaply; within two cells
        of the success distance the exact reading decides, as the Success metric does.
        """
        grid = self.nav.grid
        col = math.floor((position[0] - grid.origin[0]) / grid.resolution)
        row = math.floor((position[1] - grid.origin[1]) / grid.resolution)
        distance = self.field.distance
        if not (0 <= row < distance.shape[0] and 0 <= col < distance.shape[1]):
            return math.inf
        value = float(distance[row, col])
        if value < self.success_distance + 2 * grid.resolution:
            return float(self.field.distance_at(position))
        return value

    def _search(self, position: np.ndarray, yaw: float) -> list[tuple[Action, tuple]]:
        """Actions (each with the state key it is taken from) ending with STOP at the goal."""
        start = self._key(position, yaw)
        h0 = float(self.field.distance_at(position))
        if not math.isfinite(h0):
            return []
        frontier = [(HEURISTIC_WEIGHT * h0 / self.forward_step, 0, start)]
        states = {start: (position, yaw)}
        parent: dict[tuple, tuple | None] = {start: None}
        cost = {start: 0}
        best_key, best_h = start, h0
        expansions = 0
        while frontier and expansions < MAX_EXPANSIONS:
            _, g, key = heapq.heappop(frontier)
            if g > cost[key]:
                continue
            p, heading = states[key]
            h = self._distance(p)
            if h < best_h:
                best_key, best_h = key, h
            if h < self.success_distance:
                return self._unwind(parent, key, stop=True)
            expansions += 1
            moves = [(Action.TURN_LEFT, p, heading + self.turn_angle),
                     (Action.TURN_RIGHT, p, heading - self.turn_angle)]
            ahead = p + self.forward_step * np.array([math.cos(heading), math.sin(heading)])
            if segment_is_navigable(self.nav, p, ahead):
                moves.append((Action.MOVE_FORWARD, ahead, heading))
            for action, q, q_heading in moves:
                q_heading = wrap_angle(q_heading)
                q_key = self._key(q, q_heading)
                if q_key in cost and cost[q_key] <= g + 1:
                    continue
                q_h = h if action != Action.MOVE_FORWARD else self._distance(q)
                if not math.isfinite(q_h):
                    continue
                cost[q_key], states[q_key], parent[q_key] = g + 1, (q, q_heading), (key, action)
                heapq.heappush(frontier, (g + 1 + HEURISTIC_WEIGHT * q_h / self.forward_step,
                                          g + 1, q_key))
        # Budget exhausted: head for the closest state found; re-plan from there.
        return self._unwind(parent, best_key, stop=best_h < self.success_distance)

    @staticmethod
    def _unwind(parent, key, stop: bool) -> list[tuple[Action, tuple]]:
        plan = [(Action.STOP, key)] if stop else []
        while parent[key] is not None:
            previous, action = parent[key]
            plan.append((action, previous))
            key = previous
        plan.reverse()
        return plan
