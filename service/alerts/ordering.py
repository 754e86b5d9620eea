"""Delivery order: per (rig, camera, kind) a receiver never gets an older state after a newer one.

The events of one ``(rig, camera, kind)`` form a *lane* (:func:`lane_of`); each sink delivers
a lane's events one at a time, in the order they were written. Only the oldest unfinished
event of a lane (its head) is ever sent; the next waits until the head was delivered or
finished (refused for good, given up after a day). A head in flight (claimed by a run) blocks
its lane, and nothing in that lane is touched meanwhile.

A newer event may make an older, undelivered one moot; the older is then *superseded*: never
sent, kept with the id of the event that replaced it. How depends on the receiver:

- ``EVENTS`` (webhook, Slack, log; receivers that track each alert by its id): the ``resolved``
  event of an alert supersedes that alert's undelivered ``firing`` event. The receiver then
  gets only ``resolved``, whose data carries the whole alert (``started_at``, ``value``,
  ``summary`` and ``resolved_at``): it never believes an ended alert fires. Events of a newer
  alert of the lane wait behind the older alert's events (its ``resolved`` first).
- ``STATE`` (Alertmanager: one alert per label set, only the latest state counts): the newest
  event of a lane supersedes every older undelivered one.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import StrEnum

from service.alerts.events import AlertEvent, EventType
from service.alerts.rules import Alert

#: the longest lane: a rig id and a camera id of 64 characters, a kind of 48, two separators
MAX_LANE_CHARS = 200


class Ordering(StrEnum):
    EVENTS = "events"
    STATE = "state"


def lane_of(alert: Alert) -> str:
    """``<rig>/<camera or empty>/<kind>`` (ids never hold a ``/``)."""
    return f"{alert.rig_id}/{alert.camera_id or ''}/{alert.kind.value}"


def ordering_of(sink: object) -> Ordering:
    """A sink's ``ordering`` attribute (``STATE`` for Alertmanager), ``EVENTS`` otherwise."""
    value = getattr(sink, "ordering", Ordering.EVENTS)
    return value if isinstance(value, Ordering) else Ordering.EVENTS


@dataclass(frozen=True, slots=True, kw_only=True)
class Pending:
    """An unfinished outbox entry as ordering sees it.

    ``due``: its next attempt time has come; ``leased``: a run holds it now (in flight).
    Entries of one lane are passed in the order they were written.
    """

    id: str
    lane: str
    event_id: str
    alert_id: str
    type: EventType
    due: bool
    leased: bool

    @classmethod
    def of(cls, entry_id: str, event: AlertEvent, *, due: bool, leased: bool) -> Pending:
        return cls(
            id=entry_id,
            lane=lane_of(event.alert),
            event_id=event.id,
            alert_id=event.alert.id,
            type=event.type,
            due=due,
            leased=leased,
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class Supersede:
    """Entry ``id`` is never sent: the newer event ``by`` (an event id) replaced it."""

    id: str
    by: str


@dataclass(frozen=True, slots=True, kw_only=True)
class LanePlan:
    """What to do with one lane now: supersede these, then send ``ready`` one after another,
    in this order, stopping at the first that is not delivered or finished (the rest wait) -
    provided every supersession took (another run may have claimed one meanwhile).

    ``ready`` starts at the lane's head and holds the due entries that follow it without a gap.
    """

    lane: str
    superseded: tuple[Supersede, ...] = ()
    ready: tuple[str, ...] = ()


def plan(pending: Iterable[Pending], ordering: Ordering) -> list[LanePlan]:
    """The plan of every lane with something to do, lanes in order of their oldest entry."""
    lanes: dict[str, list[Pending]] = {}
    for p in pending:
        lanes.setdefault(p.lane, []).append(p)
    out: list[LanePlan] = []
    for lane, entries in lanes.items():
        lp = _plan_lane(lane, entries, ordering)
        if lp.superseded or lp.ready:
            out.append(lp)
    return out


def _plan_lane(lane: str, entries: Sequence[Pending], ordering: Ordering) -> LanePlan:
    if any(e.leased for e in entries):
        return LanePlan(lane=lane)  # in flight: its outcome decides what comes next
    gone: list[Supersede] = []
    if ordering is Ordering.STATE:
        newest = entries[-1]
        gone = [Supersede(id=e.id, by=newest.event_id) for e in entries[:-1]]
        rest: Sequence[Pending] = [newest]
    else:
        resolved_of = {e.alert_id: e for e in entries if e.type is EventType.RESOLVED}
        rest = []
        for e in entries:
            later = resolved_of.get(e.alert_id)
            if e.type is EventType.FIRING and later is not None:
                gone.append(Supersede(id=e.id, by=later.event_id))
            else:
                rest.append(e)
    ready: list[str] = []
    for e in rest:
        if not e.due:
            break
        ready.append(e.id)
    if not ready and not any(e.due for e in entries):
        gone = []  # nothing is due: leave the lane as it is until something is
    return LanePlan(lane=lane, superseded=tuple(gone), ready=tuple(ready))
