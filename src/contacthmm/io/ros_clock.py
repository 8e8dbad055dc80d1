"""The series of a bag's fields and the clock they are put on.

A :class:`Series` collects one field's values as the messages stream past (a few numbers per
message, never the message).  :class:`TimeRule` says which time each topic's values carry:
the receive time, or the ``header.stamp`` of the nearest header on the field's path; a topic
without a header stays on its receive time.  :func:`overlap` applies the clock rule of
:mod:`contacthmm.io.resample`: a clock time is kept inside every series' span, where a held
series (held fields, latched topics, discrete values) extends forward from its last message
and a continuous one ends at its last message; it counts what it drops and, when nothing is
left, names the series that cut the others and lists every span.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass

import numpy as np

from contacthmm.errors import DataError
from contacthmm.io.ros_fields import NO_MATCH, Address

__all__ = ["Series", "Span", "TimeRule", "overlap"]

_NS = 1e-9
TIME_MODES = ("receive", "header")


class TimeRule:
    """``[source] time``: ``"receive"``, ``"header"`` or ``{topic: "receive" | "header"}``.

    With ``"header"`` every topic whose values have a header uses its stamps and the others
    their receive times; with a table the topics named take that mode, the others receive.
    """

    def __init__(self, value, error):
        if isinstance(value, str):
            if value not in TIME_MODES:
                raise error(f"is {value!r}", 'use "receive" (the bag\'s times), "header" (header stamps where '
                            'a topic has them) or a table { "/topic" = "header" }')
            self.default, self.table = value, {}
        elif isinstance(value, dict):
            bad = {k: v for k, v in value.items() if v not in TIME_MODES or not str(k).startswith("/")}
            if bad:
                raise error(f"has {bad!r}", 'map topics to "receive" or "header", e.g. { "/joint_states" = "header" }')
            self.default, self.table = "receive", dict(value)
        else:
            raise error(f"is {value!r}", 'give "receive", "header" or a table of topics')
        self.used: dict[str, str] = {}  # series label -> "header" / "receive (no header)" / "receive"

    def header(self, topic: str) -> bool:
        return self.table.get(topic, self.default) == "header"

    def note(self, topic: str, wanted: bool, stamped: bool) -> None:
        if stamped or topic not in self.used:
            self.used[topic] = "header" if stamped else ("receive (no header)" if wanted else "receive")

    def summary(self) -> str:
        head = sorted(k for k, v in self.used.items() if v == "header")
        recv = sorted(k for k, v in self.used.items() if v != "header")
        parts = []
        if head:
            parts.append("header stamps for " + ", ".join(f"{t} (its transforms' stamps)" if t == "/tf" else t
                                                          for t in head))
        if recv:
            parts.append("receive times for " + ", ".join(
                t + (" (no header)" if self.used[t] == "receive (no header)" else "") for t in recv))
        return "times: " + "; ".join(parts)


class Series:
    """One field's (time, value) pairs, collected message by message.

    Parameters
    ----------
    address : Address
    where : str
        The map entry, for messages.
    source : str
        The bag, for messages.
    use_header : bool
        Take the header stamp along the path (when there is one) instead of the receive time.
    vector : bool
        Keep a whole array per message (the map's ``"*"`` expansion) instead of one value.
    times_only : bool
        Keep the times only (a clock, a split topic).
    """

    def __init__(self, address: Address, where: str, source: str, use_header: bool, vector: bool = False,
                 times_only: bool = False):
        self.address, self.where, self.source = address, where, source
        self.use_header, self.vector, self.times_only = use_header, vector, times_only
        self.times = array("q")
        self.values = None
        self.kind = None
        self.stamped = False
        self._identities: dict = {}

    def __call__(self, msg, receive_ns):
        v, stamp = self.address.value(msg, self.where, self.source, self._identities)
        if v is NO_MATCH:
            return
        if self.use_header and stamp is not None:
            self.stamped = True
            t = stamp
        else:
            t = receive_ns
        self.times.append(int(t))
        if not self.times_only:
            self._append(v)

    def _append(self, v):
        if self.vector:
            if self.values is None:
                self.values = []
            try:
                self.values.append(np.asarray(v, dtype=np.float64).ravel())
            except (TypeError, ValueError):
                raise DataError(f"{self.source}: {self.where}: {self.address.text!r} is not an array of numbers; "
                                "name its fields one by one") from None
            return
        if isinstance(v, np.generic):
            v = v.item()
        if self.kind is None:
            if isinstance(v, bool):
                self.kind, self.values = "b", []
            elif isinstance(v, int):
                self.kind, self.values = "i", array("q")
            elif isinstance(v, float):
                self.kind, self.values = "f", array("d")
            elif isinstance(v, (str, bytes)):
                self.kind, self.values = "s", []
            else:
                self._not_scalar(v)
        if self.kind == "f" and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        try:
            self.values.append(v)
        except TypeError:
            self._not_scalar(v)

    def _not_scalar(self, v):
        text = self.address.text
        try:
            n = len(v)
        except TypeError:
            n = None
        if n is not None and not isinstance(v, (str, bytes)):
            raise DataError(f"{self.source}: {self.where}: {text!r} is an array of ({n},) values per message; name "
                            f"one element as '{text}[i]' or '{text}[name=...]', or list it under \"*\"")
        raise DataError(f"{self.source}: {self.where}: {text!r} is a {type(v).__name__}, not a number or text; "
                        "name one of its fields")

    def __len__(self) -> int:
        return len(self.times)

    def arrays(self):
        """(times ns (n,), values (n,) or (n, d)), sorted by time (stable)."""
        t = np.frombuffer(self.times, dtype=np.int64) if len(self.times) else np.zeros(0, dtype=np.int64)
        if self.times_only:
            v = np.zeros(t.size)
        elif self.vector:
            widths = {x.size for x in self.values or []}
            if len(widths) > 1:
                raise DataError(f"{self.source}: {self.where}: {self.address.text!r} has {sorted(widths)} values in "
                                "different messages; name the dimensions one by one")
            v = np.array(self.values) if self.values else np.zeros((0, 0))
        elif self.kind == "f":
            v = np.frombuffer(self.values, dtype=np.float64)
        elif self.kind == "i":
            v = np.frombuffer(self.values, dtype=np.int64)
        elif self.kind == "b":
            v = np.array(self.values, dtype=bool)
        else:
            v = np.array([x.decode("utf-8", "replace") if isinstance(x, bytes) else x for x in self.values or []])
        order = np.argsort(t, kind="stable")
        return t[order], v[order]


@dataclass
class Span:
    """Where a series has values: first .. last message (ns); a held one extends forward."""

    label: str
    first: int
    last: int
    held: bool
    count: int

    def end(self) -> float:
        return np.inf if self.held else self.last


def overlap(source: str, clock_label: str, t_clock: np.ndarray, spans: list[Span], t0: int):
    """Keep the clock times inside every span.

    Returns
    -------
    keep : array of bool, shape t_clock.shape
    notes : list of str
        What was dropped and which span cut it (empty when nothing was).

    Raises
    ------
    DataError
        When no clock time is left: names the span that cut the others, lists every span.
    """
    spans = list({s.label: s for s in spans}.values())
    first = max(spans, key=lambda s: s.first)
    last = min(spans, key=lambda s: s.end())
    keep = (t_clock >= first.first) & (t_clock <= last.end())
    sec = lambda ns: f"{(ns - t0) * _NS:.3f} s"  # noqa: E731
    notes = []
    before, after = int(np.sum(t_clock < first.first)), int(np.sum(t_clock > last.end()))
    if before:
        notes.append(f"{before} before {sec(first.first)} (the first message of {first.label})")
    if after:
        notes.append(f"{after} after {sec(last.last)} (the last message of {last.label})")
    if not keep.any():
        listing = "; ".join(f"{s.label}: {s.count} message(s) {sec(s.first)} .. "
                            + ("held on" if s.held else sec(s.last)) for s in spans)
        if first.first > last.end():
            why = (f"{last.label} ends ({sec(last.last)}) before {first.label} starts ({sec(first.first)})")
        else:
            why = f"the clock {clock_label} has no message between {sec(first.first)} and {sec(last.last)}"
        raise DataError(f"{source}: no sample of the clock {clock_label} lies inside the time span every topic "
                        f"covers: {why}. Spans: {listing}. Record the topics together, hold a topic published "
                        "once ([source] hold), or read fewer topics")
    return keep, notes
