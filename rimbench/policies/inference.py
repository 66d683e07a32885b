"""What the learned policies apply at inference around the model's logits: the reference
card's collision rule (`CollisionMask`, `masked_argmax`, or `masked_sample` when actions are
sampled from the policy's distribution, as Habitat-web's evaluation does), the real-robot lidar rule
(`LidarGuard`), and the per-slot model state of a batch of envs (`select_state`,
`assign_state`, `extend_state`)."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

from rimbench.tasks.actions import Action

# Actions that move or turn the base: the only ones that can "collide" (be blocked).
POSE_ACTIONS = (Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT)
OPPOSITE_TURN = {int(Action.TURN_LEFT): int(Action.TURN_RIGHT), int(Action.TURN_RIGHT): int(Action.TURN_LEFT)}


def masked_argmax(logits, blocked: set[int] | Sequence[set[int]] = frozenset()):
    """The best action not in `blocked`. logits (A,) -> int; (B, A) -> LongTensor (B,).

    `blocked` is one set (for every row) or one set per row. If every action were blocked
    the plain argmax is returned (cannot happen with the collision rule: stop never blocks).
    """
    x = torch.as_tensor(logits)
    single = x.dim() == 1
    x = x.reshape(1, -1) if single else x
    sets = [blocked] * x.shape[0] if isinstance(blocked, (set, frozenset)) else list(blocked)
    out = []
    for row, bl in zip(x, sets):
        row = row.clone()
        idx = [int(a) for a in bl if 0 <= int(a) < row.numel()]
        if idx and len(set(idx)) < row.numel():
            row[idx] = float("-inf")
        out.append(int(torch.argmax(row)))
    return out[0] if single else torch.tensor(out, dtype=torch.long)


def masked_sample(logits, blocked: set[int] | frozenset[int], rng: np.random.Generator) -> int:
    """An action drawn from softmax(logits) (A,) renormalised over the actions not in
    `blocked` (all of them if every one is blocked). Drawn in float64 with numpy from `rng`,
    so an episode's actions follow from its seed alone."""
    x = torch.as_tensor(logits).detach().double().reshape(-1)
    idx = [int(a) for a in blocked if 0 <= int(a) < x.numel()]
    if idx and len(set(idx)) < x.numel():
        x = x.clone()
        x[idx] = float("-inf")
    p = torch.softmax(x, -1).numpy()
    return int(rng.choice(len(p), p=p / p.sum()))


class CollisionMask:
    """The reference card's collision rule at inference, per environment slot.

    If the last move/turn was blocked (a collision), that action is masked to
    -inf and the next best action is taken from the *same* logits (the model is not run
    again); masks accumulate while collisions continue and reset after a successful move.
    On a collision step the policy wrapper must not advance the step counter or the
    previous action fed to the model. A slot given a generator (`rngs[i]`) samples its move
    from the unblocked actions other than stop, unless the best of them is stop.

        cm = CollisionMask(num_envs)
        a = cm.choose(i, logits)           # argmax over unblocked actions, remembered
        ...env step...
        if cm.record_pose(i, before, after):   # True: collision -> choose again, same logits
            a = cm.choose(i, logits)

    With `sample_stop` a sampling slot draws the stop like any other action whenever the
    stop is allowed (the caller withholds it while a stop gate is closed); without it the
    stop is taken only where it is the argmax.

    With `no_reversal` a turn is never undone: after a turn the opposite turn is masked too,
    until the base next moves forward. Why: DART's corrections teach "after a turn, turn
    back" (in the objectnav-tiago demos 11% of labels reverse a perturbed turn), and a
    sampled policy then spends a fifth of its steps swinging left and right on the spot,
    where the expert does on 2%. Measured, it trades the swinging for spins: SR within
    noise (docs/finding-objects.md, "Turns undone"), so it is off by default.

    Blocked means the move or turn achieved under half of what it was commanded
    (`blocked_move`, from the gps/compass before and after it): on the teleported base a
    move either covers forward_step or leaves the pose unchanged, so this is the paper's
    "pose unchanged"; on the velocity base (docs/velocity-base.md) a move that a wall stops
    after 5 cm is blocked too. The env reports the same rule from the true pose as
    info["blocked"]. `record(i, moved)` takes the verdict from elsewhere.
    """

    def __init__(self, num_envs: int = 1, forward_step: float = 0.25,
                 turn_angle_deg: float = 30.0, no_reversal: bool = False,
                 sample_stop: bool = False):
        self.forward_step, self.turn_angle_deg = float(forward_step), float(turn_angle_deg)
        self.no_reversal, self.sample_stop = bool(no_reversal), bool(sample_stop)
        self.blocked: list[set[int]] = [set() for _ in range(num_envs)]
        self.last_action: list[int | None] = [None] * num_envs
        self.rngs: list[np.random.Generator | None] = [None] * num_envs
        self.turned: list[int | None] = [None] * num_envs   # the last turn since a forward move

    def grow(self, num_envs: int) -> None:
        """Add slots up to `num_envs` (nothing blocked, no last action, argmax)."""
        while len(self.blocked) < num_envs:
            self.blocked.append(set())
            self.last_action.append(None)
            self.rngs.append(None)
            self.turned.append(None)

    def reset(self, index: int | None = None) -> None:
        for i in (range(len(self.blocked)) if index is None else [index]):
            self.blocked[i] = set()
            self.last_action[i] = None
            self.turned[i] = None

    def choose(self, index: int, logits, also: frozenset[int] = frozenset()) -> int:
        """The best (or a sampled) action not blocked nor in `also`, remembered as the slot's
        last action."""
        rng = self.rngs[index]
        blocked = self.blocked[index] | also
        if self.no_reversal and self.turned[index] is not None:
            blocked = blocked | {OPPOSITE_TURN[self.turned[index]]}
        a = masked_argmax(logits, blocked)
        if rng is not None and self.sample_stop:
            a = masked_sample(logits, blocked, rng)
        elif rng is not None and a != Action.STOP:
            # stop stays the argmax's call: drawn, its few percent a step would end most
            # episodes within 50 steps (measured: median 35) before the goal is in view
            a = masked_sample(logits, blocked | {int(Action.STOP)}, rng)
        self.last_action[index] = a
        return a

    def record(self, index: int, moved: bool) -> bool:
        """After the env step: was the last action a move/turn that left the pose unchanged?"""
        a = self.last_action[index]
        if a in POSE_ACTIONS and not moved:
            self.blocked[index].add(a)
            return True
        if a in POSE_ACTIONS:
            self.blocked[index].clear()
            self.turned[index] = int(a) if int(a) in OPPOSITE_TURN else None
        return False

    def record_pose(self, index: int, before, after) -> bool:
        """`record` with the displacement rule: the slot's last action was blocked if it
        achieved under half of its command between the poses (x, y, heading) before and
        after it (gps and compass)."""
        a = self.last_action[index]
        blocked = a in POSE_ACTIONS and self.blocked_move(a, before, after, self.forward_step,
                                                          self.turn_angle_deg)
        return self.record(index, not blocked)

    @staticmethod
    def blocked_move(action: int, before, after, forward_step: float = 0.25,
                     turn_angle_deg: float = 30.0) -> bool:
        """Did a move achieve under half of forward_step (distance between the positions),
        or a turn under half of turn_angle_deg (heading change on the circle)? Other
        actions are never blocked."""
        b = [float(v) for v in before]
        c = [float(v) for v in after]
        if action == Action.MOVE_FORWARD:
            return math.hypot(c[0] - b[0], c[1] - b[1]) < 0.5 * forward_step
        if action in (Action.TURN_LEFT, Action.TURN_RIGHT):
            turned = abs(math.atan2(math.sin(c[2] - b[2]), math.cos(c[2] - b[2])))
            return turned < 0.5 * math.radians(turn_angle_deg)
        return False


class LidarGuard:
    """Vetoes move_forward while the 2D lidar sees an obstacle in the robot's path.

    A return counts when it lies ahead, within the footprint's half-width of the heading
    line, closer than `range_m` (measured from the lidar, along the heading). On a veto the
    next best action is taken from the same logits; while the vetoes go on, the turn first
    chosen is kept, so the robot turns away from the obstacle instead of swinging between
    left and right (the model tends to want forward again after each turn).
    """

    def __init__(self, angles, radius: float, range_m: float = 0.5, num_envs: int = 1):
        a = np.asarray(angles, np.float64)
        self.cos, self.sin = np.cos(a), np.sin(a)
        self.radius, self.range_m = float(radius), float(range_m)
        self.turn: list[int | None] = [None] * num_envs

    def grow(self, num_envs: int) -> None:
        self.turn += [None] * (num_envs - len(self.turn))

    def reset(self, index: int) -> None:
        self.turn[index] = None

    def blocked(self, ranges) -> bool:
        r = np.asarray(ranges, np.float64)
        ahead = np.isfinite(r) & (self.cos > 0)
        along, across = r[ahead] * self.cos[ahead], r[ahead] * self.sin[ahead]
        return bool(((along < self.range_m) & (np.abs(across) < self.radius)).any())

    def filter(self, index: int, action: int, ranges, logits, mask,
               withheld: frozenset[int] = frozenset()) -> int:
        """The action to take instead of `action` (chosen by `mask` from `logits`, never one
        of `withheld`)."""
        if not self.blocked(ranges):
            self.turn[index] = None
            return action
        if action != Action.MOVE_FORWARD:
            return action
        keep = self.turn[index]
        if keep is not None and keep not in mask.blocked[index]:
            mask.last_action[index] = keep
            return keep
        action = mask.choose(index, logits, also=withheld | {int(Action.MOVE_FORWARD)})
        self.turn[index] = action if action in (Action.TURN_LEFT, Action.TURN_RIGHT) else None
        return action


# ----------------------------------------------------------------------------- per-slot model state
# a tensor (B, ...) with the batch in dimension `dim`, or a tuple of them (the episodic history)

def select_state(state, idx, dim: int):
    """The state of slots idx."""
    index = torch.as_tensor(idx, dtype=torch.long)
    if isinstance(state, tuple):
        return tuple(s.index_select(0, index) for s in state)
    return state.index_select(dim, index)


def assign_state(state, idx, new, dim: int):
    """Write the new state of slots idx back; the episodic history may have grown by one."""
    index = torch.as_tensor(idx, dtype=torch.long)
    if isinstance(state, tuple):
        out = []
        for old, upd in zip(state, new):
            if upd.shape[1] > old.shape[1]:   # grown history: pad everyone, others invalid
                pad = upd.shape[1] - old.shape[1]
                old = torch.cat([old, old.new_zeros(old.shape[0], pad, *old.shape[2:])], 1)
            old = old.clone()
            old[index] = upd
            out.append(old)
        return tuple(out)
    return state.index_copy(dim, index, new)


def extend_state(model, state, batch: int):
    """The state with new slots at the model's initial state, up to `batch` slots."""
    extra = batch - (state[0].shape[0] if isinstance(state, tuple) else state.shape[model.state_batch_dim])
    if extra <= 0:
        return state
    init = model.initial_state(extra)
    if isinstance(state, tuple):
        out = []
        for s, e in zip(state, init):
            if e.shape[1] < s.shape[1]:
                e = torch.cat([e, e.new_zeros(extra, s.shape[1] - e.shape[1], *e.shape[2:])], 1)
            out.append(torch.cat([s, e], 0))
        return tuple(out)
    return torch.cat([state, init], model.state_batch_dim)
