"""Field addresses of ROS messages and the values they name.

An address is ``"/topic.field.sub[selector]..."``: the topic, then the message's fields
separated by dots, each followed by any number of selectors:

* ``[i]`` -- element i of an array (from 0);
* ``[key=value]`` -- the one element whose ``key`` reads ``value``.  When the array holds
  messages, ``key`` is a field of each element (``transforms[child_frame_id=hand]``, a dotted
  key such as ``[header.frame_id=base]`` goes deeper); when it holds numbers, ``key`` is the
  sibling array of the same message whose element at that position reads ``value``
  (``position[name=panda_joint1]``: the position at the index where ``name`` is
  ``panda_joint1``).  Frame names (keys ending in ``frame_id``) compare without a leading
  ``/``, as ROS 1 often writes them.

A message without such an element gives no value (``/tf`` messages of another publisher
carry other frames); a message with two is ambiguous and an error.  A position ``[i]`` into
an array whose elements have identities (``child_frame_id``, or a sibling ``name`` array)
must name the same element in every message, otherwise it is an error that says to select by
value: it would alternate between publishers.

Header times: the stamp of a value is that of the nearest ``header`` on its path (a
``TFMessage``'s stamps are those of its transforms), or none when the path has no header.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from contacthmm.errors import DataError

__all__ = ["Address", "NO_MATCH", "parse_address"]

_SEGMENT_RE = re.compile(r"^(?P<attr>[A-Za-z_][A-Za-z0-9_]*)(?P<sel>(?:\[[^\[\]]+\])*)$")
_SELECTOR_RE = re.compile(r"\[([^\[\]]+)\]")
_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*$")
_NS = 1_000_000_000

#: What :meth:`Address.value` returns for a message that holds no selected element.
NO_MATCH = object()


def _split_dots(text: str) -> list[str]:
    """Split on dots outside brackets (a selector's key or value may hold dots)."""
    out, depth, cur = [], 0, []
    for ch in text:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        if ch == "." and depth == 0:
            out.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur))
    return out


@dataclass(frozen=True)
class Address:
    """A parsed field address.

    Attributes
    ----------
    text : str
        The address as written (with any index the map added).
    topic : str
    path : tuple of (attribute, tuple of selectors)
        A selector is an int (a position) or a (key path tuple, value text) pair.
    """

    text: str
    topic: str
    path: tuple

    @property
    def selects(self) -> bool:
        """True when some selector picks an element by value."""
        return any(not isinstance(s, int) for _, sels in self.path for s in sels)

    @property
    def series_label(self) -> str:
        """The part of the address that decides which messages give a value (for spans)."""
        if not self.selects:
            return self.topic
        last = max(i for i, (_, sels) in enumerate(self.path) if any(not isinstance(s, int) for s in sels))
        return self.topic + "." + ".".join(_segment_text(a, s) for a, s in self.path[:last + 1])

    def value(self, msg, where: str, source: str, identities: dict):
        """(value, header stamp in ns or None) of one message, or (NO_MATCH, None).

        ``identities`` remembers, per positional selector, the identity of the element it named
        in the first message (to refuse alternating elements).
        """
        v, stamp = msg, _stamp(msg)
        for depth, (attr, sels) in enumerate(self.path):
            parent = v
            if not hasattr(v, attr):
                raise DataError(f"{source}: {where}: {self.text!r}: the message has no field {attr!r}; it has "
                                f"{_fields_of(v)}; fix the map")
            v = getattr(v, attr)
            for k, sel in enumerate(sels):
                n = _length(v, attr, where, self.text, source)
                if isinstance(sel, int):
                    if sel >= n:
                        raise DataError(f"{source}: {where}: {self.text!r}: index {sel} is out of range for "
                                        f"{attr!r} (length {n}); fix the index in the map")
                    ident = _identity(v, parent if k == 0 else None, sel)
                    if ident is not None:
                        first = identities.setdefault((depth, k), ident)
                        if first != ident:
                            key, _ = ident
                            raise DataError(
                                f"{source}: {where}: {self.text!r} is ambiguous: element {sel} of {attr!r} is "
                                f"{key}={first[1]!r} in some messages and {key}={ident[1]!r} in others (several "
                                f"publishers, or a changing order); select it by value, e.g. "
                                f"{attr}[{key}={first[1]}]")
                    v = v[sel]
                else:
                    keys, want = sel
                    hits = _matches(v, parent if k == 0 else None, keys, want, attr, where, self.text, source)
                    if not hits:
                        return NO_MATCH, None
                    if len(hits) > 1:
                        raise DataError(f"{source}: {where}: {self.text!r} is ambiguous: {len(hits)} elements of "
                                        f"{attr!r} have {'.'.join(keys)}={want!r} in one message (positions "
                                        f"{hits[:5]}); the selection must name exactly one")
                    v = v[hits[0]]
            s = _stamp(v)
            if s is not None:
                stamp = s
        return v, stamp


def _segment_text(attr, sels) -> str:
    return attr + "".join(f"[{s}]" if isinstance(s, int) else f"[{'.'.join(s[0])}={s[1]}]" for s in sels)


def parse_address(text: str, error) -> Address:
    """Parse ``"/topic.field[sel]..."``; ``error(rule, fix)`` makes the exception to raise."""
    topic, dot, rest = text.partition(".")
    if not topic.startswith("/") or not dot or not rest:
        raise error(f"{text!r} is not a bag field", 'write "/topic.field", e.g. "/joint_states.position[0]"')
    path = []
    for seg in _split_dots(rest):
        match = _SEGMENT_RE.match(seg)
        if not match:
            raise error(f"{seg!r} in {text!r} is not a message field",
                        'write "/topic.field.sub[index]" or "/topic.field[key=value]"')
        sels = []
        for body in _SELECTOR_RE.findall(match["sel"]):
            if body.isdigit():
                sels.append(int(body))
                continue
            key, eq, want = body.partition("=")
            if not eq or not _KEY_RE.match(key.strip()) or not want.strip():
                raise error(f"[{body}] in {text!r} is neither an index nor a selection",
                            "write [3] (a position from 0) or [child_frame_id=hand] (the element whose field "
                            "reads that value)")
            sels.append((tuple(key.strip().split(".")), want.strip()))
        path.append((match["attr"], tuple(sels)))
    return Address(text, topic, tuple(path))


def _stamp(v):
    h = getattr(v, "header", None)
    st = getattr(h, "stamp", None) if h is not None else None
    if st is None:
        return None
    # ROS 2 builtin_interfaces/Time (sec, nanosec); ROS 1 time (sec, nsec) in rosbags' types
    nsec = getattr(st, "nanosec", None)
    if nsec is None:
        nsec = getattr(st, "nsec", 0)
    return int(st.sec) * _NS + int(nsec)


def _fields_of(v) -> list[str]:
    names = getattr(v, "__dataclass_fields__", None)
    if names is None:
        names = getattr(v, "__slots__", None) or [a for a in dir(v) if not a.startswith("_")]
    return sorted(a for a in names if not a.startswith("_"))


def _length(v, attr, where, text, source) -> int:
    try:
        return len(v)
    except TypeError:
        raise DataError(f"{source}: {where}: {text!r}: {attr!r} is a single {type(v).__name__}, not an array; "
                        "drop the brackets after it") from None


def _identity(array, parent, i):
    """(key, value) saying which element position i of ``array`` is, or None when unknown."""
    el = array[i]
    cid = getattr(el, "child_frame_id", None)
    if isinstance(cid, str):
        return ("child_frame_id", cid)
    names = getattr(parent, "name", None) if parent is not None else None
    if isinstance(names, (list, tuple)) and len(names) == len(array) and names is not array:
        return ("name", str(names[i]))
    return None


def _matches(array, parent, keys, want, attr, where, text, source) -> list[int]:
    if len(array) == 0:
        return []
    first = array[0]
    if hasattr(first, keys[0]):
        out = []
        for i, el in enumerate(array):
            v = el
            for k in keys:
                if not hasattr(v, k):
                    raise DataError(f"{source}: {where}: {text!r}: the elements of {attr!r} have no field {k!r}; "
                                    f"they have {_fields_of(v)}; fix the selection")
                v = getattr(v, k)
            if _text(v) == want or keys[-1].endswith("frame_id") and _text(v).lstrip("/") == want.lstrip("/"):
                out.append(i)  # frame names compare without ROS 1's leading '/'
        return out
    if len(keys) != 1 or parent is None or not hasattr(parent, keys[0]):
        have = _fields_of(parent) if parent is not None else []
        raise DataError(f"{source}: {where}: {text!r}: {'.'.join(keys)!r} is neither a field of the elements of "
                        f"{attr!r} nor an array beside it (the message has {have}); fix the selection")
    sibling = getattr(parent, keys[0])
    try:
        n = len(sibling)
    except TypeError:
        n = -1
    if n != len(array):
        raise DataError(f"{source}: {where}: {text!r}: {keys[0]!r} has {n} elements but {attr!r} has {len(array)}; "
                        "a selection by a sibling array needs one element of it per element of the array")
    return [i for i, s in enumerate(sibling) if _text(s) == want]


def _text(v) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, float) and v.is_integer():
        return repr(v)
    return str(v)
