"""The input policy of every node (docs/design.md §9): which inputs a step is computed from.

Pure Python (no rclpy; the clock is injected), so the timing rules are unit-tested without DDS.
A node feeds each validated input with `offer(name, stamp_ns, value)` (value None = rejected
input) and computes, then publishes, each returned `Step`:

- lockstep: step t_k is computed only from inputs stamped t_k (exact integer-ns join,
  cdpr_common.lockstep.StampJoin); a rejected input still completes its step (value None: the
  node holds its last output) so that the chain keeps going; an input at or before the last
  completed step is refused (`Refusal`); `stamps` limits the join to some stamps (the control
  ticks).
- realtime: a step is computed when the trigger input arrives, on that value and, for each
  other input, its value with the trigger's stamp if one was received, else the newest one (the
  inputs named in `newest` always take their newest value, e.g. tension bounds: the latest in
  force).
  With `exact=True` realtime pairs by exact stamp as lockstep does, in either arrival order
  (no trigger; a pair whose partner is rejected or never arrives is skipped). Rejected inputs
  complete nothing. A trigger that finds an input missing is refused
  ('<trigger>_no_inputs'). When the newest value of an input in `max_age_ns` ({name: ns}, or
  one age for all inputs) is older than that against the clock, the step is `stale` (the node
  reports it and publishes no command). A trigger older than the newest other input by more
  than `max_lag_ns` is refused ('<trigger>_stale': computed without knowing the newest inputs).
  `min_interval_ns` paces the steps: a trigger sooner than that after the stamp of the last step
  is skipped (event-driven ticks at the control rate). A trigger at or
  before the last step is refused ('stale_<trigger>'), or, with `old_is_stale`, returned as a
  stale step (the node reports it). Only fresh steps advance the last step.
- a node that is the clock source (the plant) names its own stamps as the `source` input: it
  offers ('source', stamp, value) for each state it publishes and the other inputs must answer
  one of them. Lockstep: the exact join above (the plant offers the stamps it waits on, e.g. the
  control ticks). Realtime: an answer is a step at once (no trigger, no pacing) when its stamp is
  that of a source stamp offered within `max_age_ns[source]` against the clock (the stamps are on
  the clock's time base); any other stamp (unstamped, invented, replayed after the age, never
  offered) is refused ('<name>_stale'); with no age for the source every answer is a step.
  Several answers to one source stamp are allowed (each is a step).
- `time_ns(stamp)`: the time an input belongs to: its stamp in lockstep (None: the newest stamp
  seen so far, i.e. current sim time), the clock at arrival in realtime (the recorder's log time).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from .lockstep import StampJoin

LOCKSTEP = "lockstep"
REALTIME = "realtime"
MODES = (LOCKSTEP, REALTIME)


@dataclass(frozen=True)
class Step:
    """One step to compute: stamp [ns], inputs {name: value} (None: rejected, lockstep), stamps
    {name: stamp of the value used} [ns]; stale: why the inputs are too old (None: fresh)."""

    stamp: int
    inputs: dict[str, Any]
    stamps: dict[str, int] = field(default_factory=dict)
    stale: str | None = None


@dataclass(frozen=True)
class Refusal:
    """An input that completes nothing and must be counted: key (counter name) and detail."""

    key: str
    detail: str


class InputPolicy:
    """Lockstep join by exact stamp or realtime latest-with-age, for the inputs `names`.

    mode: 'lockstep' | 'realtime'; trigger: the input whose arrival computes a realtime step
    (default the first name); clock_ns: () -> now [ns] (node clock; realtime ages and pacing);
    max_age_ns: oldest accepted age [ns] of the newest value, one for all inputs or {name: ns}
    (None: no check); max_lag_ns: largest lag [ns] of the trigger behind the newest other input
    (None: no check); min_interval_ns: realtime pacing
    [ns] (0: every trigger); stamps: lockstep stamp filter (None: every stamp); exact: realtime
    pairs by exact stamp only; defaults: realtime values {name: value} used (stamp -1) until that
    input first arrives (not age-checked); newest: realtime inputs that always take their newest
    value; old_is_stale: realtime triggers at or before the last step become stale steps instead
    of refusals; source: the input stamped by this node itself (the plant's published states;
    realtime answers are matched against its stamps, see the module docstring); limit: buffered
    stamps per input.
    """

    def __init__(
        self,
        mode: str,
        names: Iterable[str],
        *,
        trigger: str | None = None,
        clock_ns: Callable[[], int] | None = None,
        max_age_ns: int | dict[str, int] | None = None,
        max_lag_ns: int | None = None,
        min_interval_ns: int = 0,
        stamps: Callable[[int], bool] | None = None,
        exact: bool = False,
        defaults: dict[str, Any] | None = None,
        newest: Iterable[str] = (),
        old_is_stale: bool = False,
        source: str | None = None,
        limit: int = 1000,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode: must be one of {', '.join(MODES)}, got '{mode}'")
        self.mode = mode
        self.names = tuple(names)
        self.trigger = self.names[0] if trigger is None else trigger
        if self.trigger not in self.names:
            raise ValueError(f"trigger: '{self.trigger}' is not one of the inputs {self.names}")
        if mode == REALTIME and max_age_ns is not None and clock_ns is None:
            raise ValueError("clock_ns: required for the realtime age check")
        if source is not None and source not in self.names:
            raise ValueError(f"source: '{source}' is not one of the inputs {self.names}")
        self.source = source
        self.clock_ns = clock_ns
        one_age = isinstance(max_age_ns, int)
        self.max_age_ns = dict.fromkeys(self.names, max_age_ns) if one_age else dict(max_age_ns or {})
        self.max_lag_ns = max_lag_ns
        self.min_interval_ns = int(min_interval_ns)
        self.stamps = stamps
        self.exact = exact
        self.defaults = dict(defaults or {})
        self.newest = frozenset(newest)
        self.old_is_stale = old_is_stale
        self.limit = limit
        self.join = StampJoin(self.names, limit)
        self.recent: dict[str, dict[int, Any]] = {name: {} for name in self.names}
        self.last_stamp = -1  # stamp of the last step [ns]
        self.newest_stamp = -1  # newest stamp offered [ns] (time_ns in lockstep)
        self.refusals: list[Refusal] = []

    @property
    def lockstep(self) -> bool:
        return self.mode == LOCKSTEP

    def offer(self, name: str, stamp: int, value: Any) -> list[Step]:
        """Feed one input (value None: rejected); returns the steps that became computable, in
        stamp order. Refused inputs are appended to `refusals` (the node counts and clears them)."""
        self.newest_stamp = max(self.newest_stamp, stamp)
        if self.lockstep:
            return self._offer_lockstep(name, stamp, value)
        if self.source is not None:
            return self._offer_answer(name, stamp, value)
        return self._offer_realtime(name, stamp, value)

    def time_ns(self, stamp: int | None = None) -> int:
        """The time [ns] an input belongs to: lockstep its stamp (None: the newest stamp offered so
        far, i.e. current sim time; -1 before any, reported as 0); realtime the clock now."""
        if not self.lockstep:
            if self.clock_ns is None:
                raise ValueError("clock_ns: required for realtime times")
            return self.clock_ns()
        if stamp is not None:
            self.newest_stamp = max(self.newest_stamp, stamp)
            return stamp
        return max(self.newest_stamp, 0)

    def latest(self, name: str) -> tuple[int, Any] | None:
        """Realtime: (stamp [ns], value) of the newest buffered `name` (None: none yet)."""
        buffer = self.recent[name]
        if not buffer:
            return None
        newest = max(buffer)
        return newest, buffer[newest]

    def take_refusals(self) -> list[Refusal]:
        """The refusals since the last call."""
        out, self.refusals = self.refusals, []
        return out

    # ---- lockstep ------------------------------------------------------------------------------
    def _offer_lockstep(self, name: str, stamp: int, value: Any) -> list[Step]:
        if self.stamps is not None and not self.stamps(stamp):
            return []
        if self.join.is_stale(stamp):
            self.refusals.append(Refusal(f"stale_{name}", f"stamp {stamp} ns already processed"))
            return []
        steps = [Step(done, inputs, dict.fromkeys(inputs, done)) for done, inputs in self.join.add(name, stamp, value)]
        if steps:
            self.last_stamp = steps[-1].stamp
        return steps

    # ---- realtime ------------------------------------------------------------------------------
    def _offer_realtime(self, name: str, stamp: int, value: Any) -> list[Step]:
        if value is None:
            return []
        if self.exact:
            steps = self._offer_lockstep(name, stamp, value)
            return [Step(s.stamp, s.inputs, s.stamps, self._staleness(s.stamps)) for s in steps]  # exact pairs
        if name != self.trigger:
            self._remember(name, stamp, value)
            return []
        if stamp <= self.last_stamp:
            why = f"stamp {stamp} ns not after the last step {self.last_stamp} ns"
            if self.old_is_stale:
                return [Step(stamp, {name: value}, {name: stamp}, f"old input: {why}")]
            self.refusals.append(Refusal(f"stale_{name}", why))
            return []
        since = stamp - self.last_stamp
        if self.last_stamp >= 0 and self.min_interval_ns and since < self.min_interval_ns:
            self._remember(name, stamp, value)
            return []
        inputs, stamps = {name: value}, {name: stamp}
        for other in self.names:
            if other == name:
                continue
            chosen = self._pick(other, stamp)
            if chosen is None:
                self.refusals.append(Refusal(f"{name}_no_inputs", f"no valid {other} yet"))
                return []
            stamps[other], inputs[other] = chosen
        stale = self._staleness({name: stamp})
        if stale is None and self.max_lag_ns is not None:
            newest = max(self._newest(other) for other in self.names if other != name)
            if newest - stamp > self.max_lag_ns:
                self.refusals.append(
                    Refusal(
                        f"{name}_stale",
                        f"{name} {(newest - stamp) * 1e-9:.3f} s older than the "
                        f"newest input (limit {self.max_lag_ns * 1e-9:.3f} s)",
                    )
                )
                return []
        if stale is None:
            self.last_stamp = stamp
            self._forget_before(stamp)
        return [Step(stamp, inputs, stamps, stale)]

    # ---- realtime, clock source -------------------------------------------------------------
    def _offer_answer(self, name: str, stamp: int, value: Any) -> list[Step]:
        """Realtime with a `source`: remember the source's stamps (forgetting those older than its
        age), make every answer to a recent one a step at once."""
        assert self.source is not None
        age_limit = self.max_age_ns.get(self.source)
        sources = self.recent[self.source]
        if name == self.source:
            sources[stamp] = value
            if age_limit is not None:
                now = self.clock_ns()
                for old in [s for s in sources if now - s > age_limit]:
                    del sources[old]
            elif len(sources) > self.limit:
                del sources[min(sources)]
            return []
        if value is None:
            return []
        if age_limit is None:
            return [Step(stamp, {name: value}, {name: stamp})]
        age = self.clock_ns() - stamp
        if stamp not in sources or not 0 <= age <= age_limit:
            self.refusals.append(
                Refusal(
                    f"{name}_stale",
                    f"{name} stamped {stamp} ns: not the stamp of a {self.source} published in the last "
                    f"{age_limit * 1e-9:g} s" + (f" (it is {age * 1e-9:.3f} s old)" if stamp in sources else ""),
                )
            )
            return []
        self.last_stamp = max(self.last_stamp, stamp)
        return [Step(stamp, {self.source: sources[stamp], name: value}, {self.source: stamp, name: stamp})]

    def _remember(self, name: str, stamp: int, value: Any) -> None:
        buffer = self.recent[name]
        buffer[stamp] = value
        if len(buffer) > self.limit:
            del buffer[min(buffer)]

    def _pick(self, name: str, stamp: int) -> tuple[int, Any] | None:
        buffer = self.recent[name]
        if stamp in buffer and name not in self.newest:
            return stamp, buffer[stamp]
        if not buffer:
            return (-1, self.defaults[name]) if name in self.defaults else None
        newest = max(buffer)
        return newest, buffer[newest]

    def _forget_before(self, stamp: int) -> None:
        """Keep, per input, the values from `stamp` on and the newest one."""
        for buffer in self.recent.values():
            if buffer:
                newest = max(buffer)
                for old in [s for s in buffer if s < stamp and s != newest]:
                    del buffer[old]

    def _newest(self, name: str, extra: dict[str, int] | None = None) -> int:
        """Newest stamp [ns] received for `name` (-1: none), with `extra` {name: stamp} counted too."""
        candidates = list(self.recent[name])
        if extra and name in extra:
            candidates.append(extra[name])
        return max(candidates, default=-1)

    def _staleness(self, current: dict[str, int]) -> str | None:
        """Why the newest value of an age-checked input is too old (None: all fresh); `current`
        {name: stamp} are the values of this step not yet remembered (the trigger's)."""
        if not self.max_age_ns:
            return None
        now = self.clock_ns()
        for name, limit in self.max_age_ns.items():
            newest = self._newest(name, current)
            if newest < 0:
                continue
            age = abs(now - newest)  # a future stamp is no fresher
            if age > limit:
                return f"stale {name}: newest is {age * 1e-9:.3f} s old (limit {limit * 1e-9:.3f} s)"
        return None

    def newest_age_ns(self, name: str) -> int | None:
        """Realtime: age [ns] of the newest value of `name` against the clock (None: none yet)."""
        buffer = self.recent[name]
        if name == self.trigger and self.last_stamp >= 0:
            newest = max([self.last_stamp, *buffer])
        elif buffer:
            newest = max(buffer)
        else:
            return None
        return self.clock_ns() - newest


__all__ = ["LOCKSTEP", "MODES", "REALTIME", "InputPolicy", "Refusal", "Step"]
