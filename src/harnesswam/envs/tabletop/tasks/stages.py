"""Reusable stage predicates psi_k over `SymbolicState`s.

A stage is updated once per control step, in order, with the newest state. Two judging modes:

- latched (`Reach`, `Arrive`, `AllOpened`, `CountArrivals`): true from the first step its condition holds, for
  ever after. An `after` stage gates it: the condition is only looked at once `after` has latched (this is how
  "B after A" orderings are checked).
- end-judged (`Hold`): true while its condition holds at the latest step, so the value after the last step is the
  verdict at episode end. Used for "exactly N" counts and for "all drawers closed at the end"; an overshoot (N+1
  presses) turns it false for good because counts never decrease.

Every stage carries `history`: whether acting on or verifying it needs information that the current observation
no longer shows (hidden contents, counts, order, an earlier position or choice). Stages keep their own history
(sets of drawers seen open, arrival counts), so each `TaskInstance` gets fresh stage objects.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

from harnesswam.envs.tabletop.spec import DRAWERS, SymbolicState

Predicate = Callable[[SymbolicState], bool]


# ---- predicates (pure functions of one state) -------------------------------------------------------------


def resting(state: SymbolicState, obj: str) -> str | None:
    """Where `obj` rests (its location), or None while it is held or in the gripper."""
    loc = state.location.get(obj)
    return None if loc is None or loc == "gripper" or state.holding == obj else loc


@dataclass(frozen=True)
class At:
    """`obj` rests at `place` (a container, drawer or "table"), not held."""

    obj: str
    place: str

    def __call__(self, state: SymbolicState) -> bool:
        return resting(state, self.obj) == self.place


@dataclass(frozen=True)
class AtAny:
    """`obj` rests in one of `places`."""

    obj: str
    places: tuple[str, ...]

    def __call__(self, state: SymbolicState) -> bool:
        return resting(state, self.obj) in self.places


@dataclass(frozen=True)
class Elsewhere:
    """`obj` rests somewhere other than `place` (not held)."""

    obj: str
    place: str

    def __call__(self, state: SymbolicState) -> bool:
        return resting(state, self.obj) not in (None, self.place)


@dataclass(frozen=True)
class CountAt:
    """At least (or, if `exact`, exactly) `n` of `objs` rest at `place`."""

    objs: tuple[str, ...]
    place: str
    n: int
    exact: bool = False

    def __call__(self, state: SymbolicState) -> bool:
        count = sum(resting(state, o) == self.place for o in self.objs)
        return count == self.n if self.exact else count >= self.n


@dataclass(frozen=True)
class Presses:
    """The button has been pressed exactly (or, if not `exact`, at least) `n` times since reset."""

    n: int
    exact: bool = True

    def __call__(self, state: SymbolicState) -> bool:
        return state.button_presses == self.n if self.exact else state.button_presses >= self.n


@dataclass(frozen=True)
class Opened:
    """`drawer` is open."""

    drawer: str

    def __call__(self, state: SymbolicState) -> bool:
        return state.is_open(self.drawer)


@dataclass(frozen=True)
class AllClosed:
    """Every one of `drawers` is closed."""

    drawers: tuple[str, ...] = DRAWERS

    def __call__(self, state: SymbolicState) -> bool:
        return all(state.is_closed(d) for d in self.drawers)


@dataclass(frozen=True)
class All:
    """Every one of `preds` holds."""

    preds: tuple[Predicate, ...]

    def __call__(self, state: SymbolicState) -> bool:
        return all(p(state) for p in self.preds)


# ---- stages (stateful; one object per task instance) ------------------------------------------------------


class _Stage:
    """Common part: name, history flag, optional gate, latch."""

    def __init__(self, name: str, *, history: bool, after: _Stage | None = None) -> None:
        self.name = name
        self.history = history
        self.after = after
        self.value = False

    def update(self, state: SymbolicState) -> bool:
        """Feed the newest state; return whether the stage is satisfied so far."""
        gate_open = self.after is None or self.after.value
        self.value = self._judge(state, gate_open)
        return self.value

    def _judge(self, state: SymbolicState, gate_open: bool) -> bool:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, value={self.value})"


class Reach(_Stage):
    """Latched: `pred` has held at some step (after the gate opened)."""

    def __init__(self, name: str, pred: Predicate, *, history: bool, after: _Stage | None = None) -> None:
        super().__init__(name, history=history, after=after)
        self.pred = pred

    def _judge(self, state: SymbolicState, gate_open: bool) -> bool:
        return self.value or (gate_open and self.pred(state))


class Hold(_Stage):
    """End-judged: `pred` holds at the latest step (and the gate has opened)."""

    def __init__(self, name: str, pred: Predicate, *, history: bool, after: _Stage | None = None) -> None:
        super().__init__(name, history=history, after=after)
        self.pred = pred

    def _judge(self, state: SymbolicState, gate_open: bool) -> bool:
        return gate_open and self.pred(state)


class Arrive(_Stage):
    """Latched: `obj` comes to rest at `place` (a transition into it) at a moment when `when` holds.

    Judged at the arrival, not later: an object placed too early does not count once `when` becomes true.
    An arrival is a change of resting place (held phases are skipped, so lifting an object and setting it back
    down where it was is no arrival); an object already resting at `place` at the first update has not arrived."""

    def __init__(
        self,
        name: str,
        obj: str,
        place: str,
        *,
        history: bool,
        when: Predicate | None = None,
        after: _Stage | None = None,
    ) -> None:
        super().__init__(name, history=history, after=after)
        self.obj, self.place, self.when = obj, place, when
        self._last: str | None = None  # last resting place seen
        self._started = False

    def _arrived(self, state: SymbolicState) -> bool:
        where = resting(state, self.obj)
        arrived = self._started and where == self.place and self._last != self.place
        if where is not None:
            self._last = where
        self._started = True
        return arrived

    def _judge(self, state: SymbolicState, gate_open: bool) -> bool:
        arrived = self._arrived(state)
        return self.value or (gate_open and arrived and (self.when is None or self.when(state)))


class CountArrivals(_Stage):
    """Latched: `obj` has arrived at `place` at least `n` times (arrivals counted after the gate opened)."""

    def __init__(self, name: str, obj: str, place: str, n: int, *, history: bool, after: _Stage | None = None):
        super().__init__(name, history=history, after=after)
        self.n = n
        self._arrive = Arrive(name, obj, place, history=history)
        self.count = 0

    def _judge(self, state: SymbolicState, gate_open: bool) -> bool:
        arrived = self._arrive._arrived(state)
        self.count += int(gate_open and arrived)
        return self.value or self.count >= self.n


class AllOpened(_Stage):
    """Latched: each of `drawers` has been open at some step (in any order)."""

    def __init__(self, name: str, drawers: Iterable[str] = DRAWERS, *, history: bool, after: _Stage | None = None):
        super().__init__(name, history=history, after=after)
        self.drawers = tuple(drawers)
        self.seen: set[str] = set()

    def _judge(self, state: SymbolicState, gate_open: bool) -> bool:
        if gate_open:
            self.seen |= {d for d in self.drawers if state.is_open(d)}
        return self.value or self.seen >= set(self.drawers)
