"""The import map (``MAP.toml``): which source fields become which trajectory columns.

Schema (every section but ``[state]`` optional; ``docs/importing.md`` has one full map per
format)::

    [state]                        # state:<name> = a field of the source
    hand = "observation.state[0]"  # "<field>" (a scalar) or "<field>[<index>]" (one dimension)
    box = { field = "observation.state[1]", scale = 0.001 }   # optional unit factor
    "*" = ["observation.velocity"] # every dimension of these fields, named from the source
    [command]                      # absolute commanded values: command:<name>, and
    desired = "action[0]"          # action:<name> = its change from one frame to the next
    x = { integrate = "actions[0]", scale = 0.05, start = "obs/robot0_eef_pos[0]" }
                                   # delta actions summed into a set point (see Field)
    [action]                       # per-step deltas given as such: action:<name>
    [meta]                         # meta:<name>; "episode:<key>" takes an episode attribute
    start = "observation.start[0]"
    [mass]                         # exactly one of:
    feature = "observation.mass[0]"  # a per-frame field, constant within an episode
    # value = 1.1                    # one mass for every episode (kg)
    # episode = "mass"               # an attribute of the episode's metadata
    [frames]                       # ROS bags: a frame's pose along the /tf tree, read as
    hand = { parent = "world", child = "hand_link" }   # "frame:hand.x" (x y z qx qy qz qw)
    [source]                       # options of the format's reader (see each reader)

A ``[command]`` entry gives ``command[t+1] = command[t] + action[t]`` by construction: the
action is the difference of consecutive commands, and the last frame (which has no next
frame) has no action.  Every problem is a :class:`MapError` naming the map, the entry and
the fix.
"""

from __future__ import annotations

import codecs
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from typing import Any

from contacthmm.data.guard import guarded
from contacthmm.data.trajectory import NAME_RE, RESERVED_NAMES
from contacthmm.errors import DataError

__all__ = ["Field", "ImportMap", "MapError", "load_map", "sanitize_name"]

SECTIONS = ("state", "command", "action", "meta", "mass", "frames", "source")
MASS_KINDS = ("feature", "value", "episode")
EXPAND_KEY = "*"
EPISODE_PREFIX = "episode:"
FRAME_PREFIX = "frame:"
#: The components of a ``frame:<name>.<component>`` field: translation, then the unit quaternion.
FRAME_COMPONENTS = ("x", "y", "z", "qx", "qy", "qz", "qw")

# "<field>" or "<field>[<index>]": the index is the last bracket only, so that a bag's
# "/tf.transforms[0].transform.translation.x" stays one field name.
_ADDRESS_RE = re.compile(r"^(?P<name>.*?)(?:\[(?P<index>-?[0-9]+)\])?$")
# a bag field may end in a selection by value, "/joint_states.position[name=panda_joint1]"
_SELECTOR_END_RE = re.compile(r"\[[A-Za-z_][A-Za-z0-9_.]*=[^\[\]=]+\]$")


class MapError(DataError):
    """The import map is malformed or does not fit the source."""


@dataclass(frozen=True)
class Field:
    """One source value a map entry names.

    Attributes
    ----------
    text : str
        The address as written (``"observation.state[0]"``).
    name : str
        The source field (``"observation.state"``).
    index : int or None
        The dimension of a list-valued field, None for a scalar field.
    scale : float
        Factor applied to the values (unit conversion), 1.0 by default.
    integrate : bool
        A ``[command]`` entry ``{ integrate = "<field>", scale = s, start = ... }``: the field
        holds per-step deltas a_t (robomimic's delta actions), summed into the absolute set
        point  c_0 = start,  c_t+1 = c_t + s a_t  (the last frame's delta leads nowhere and is
        not used).
    start : Field, float or None
        The set point's value at an episode's first frame: a field (its value there) or a
        number; 0.0 when not given.
    """

    text: str
    name: str
    index: int | None = None
    scale: float = 1.0
    integrate: bool = False
    start: "Field | float | None" = None


@dataclass
class ImportMap:
    """A validated import map.

    Attributes
    ----------
    state, command, action : dict str -> Field
        Column name (after the prefix) -> source field, in map order.
    expand : dict str -> list of str
        Section -> fields whose every dimension becomes a column (the ``"*"`` entry).
    meta : dict str -> Field or str
        Meta name -> a field, or the episode attribute named by ``"episode:<key>"`` (a str).
    mass_kind : {"feature", "value", "episode"} or None
    mass : Field, float or str or None
        The mass field, constant, or episode attribute name.
    frames : dict str -> (str, str)
        ``[frames]``: name -> (parent frame, child frame), read by the ROS bag reader only.
    source : dict
        The ``[source]`` options, checked by the reader.
    path : str
        Where the map came from (``"<dict>"`` for a dict), for messages.
    """

    state: dict[str, Field] = field(default_factory=dict)
    command: dict[str, Field] = field(default_factory=dict)
    action: dict[str, Field] = field(default_factory=dict)
    expand: dict[str, list[str]] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    mass_kind: str | None = None
    mass: Any = None
    frames: dict[str, tuple[str, str]] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)
    path: str = "<dict>"

    def error(self, where: str, rule: str, fix: str) -> MapError:
        return MapError(f"{self.path}: {where}: {rule}; {fix}")

    def fields(self) -> list[tuple[str, Field]]:
        """Every (``section.name``, Field) the map reads per frame (not the expansions)."""
        out = [(f"{s}.{n}", f) for s in ("state", "command", "action") for n, f in getattr(self, s).items()]
        out += [(f"command.{n}.start", f.start) for n, f in self.command.items() if isinstance(f.start, Field)]
        out += [(f"meta.{n}", f) for n, f in self.meta.items() if isinstance(f, Field)]
        if self.mass_kind == "feature":
            out.append(("mass.feature", self.mass))
        return out

    def check_source_options(self, allowed: dict[str, type | tuple], fmt: str) -> dict[str, Any]:
        """The ``[source]`` options, checked against a reader's ``{key: type}``."""
        if self.frames and fmt != "ROS bag":
            raise self.error("[frames]", f"{fmt} sources have no transform tree", "drop the [frames] section")
        for key, value in self.source.items():
            if key not in allowed:
                known = ", ".join(sorted(allowed)) or "none"
                raise self.error(f"[source] {key}", f"unknown option for {fmt} sources",
                                 f"use one of: {known}")
            if not isinstance(value, allowed[key]) or isinstance(value, bool) and allowed[key] is not bool:
                raise self.error(f"[source] {key}", f"has the wrong type ({type(value).__name__})",
                                 f"give a {_type_names(allowed[key])}")
        return dict(self.source)


def describe(where: str, f: Field) -> str:
    """``"[state] hand = 'observation.state[0]'"`` from ``ImportMap.fields()``'s ``"state.hand"``."""
    section, _, name = where.partition(".")
    return f"[{section}] {name} = {f.text!r}"


def _type_names(t) -> str:
    ts = t if isinstance(t, tuple) else (t,)
    return " or ".join({"str": "string", "int": "integer", "float": "number", "list": "list",
                        "bool": "true/false"}.get(x.__name__, x.__name__) for x in ts)


def sanitize_name(text: str) -> str:
    """A column name from free text: every run of characters outside ``[A-Za-z0-9_]`` becomes
    ``_``, leading/trailing ``_`` from that are dropped, and a leading digit gets a ``_``."""
    name = re.sub(r"[^A-Za-z0-9_]+", "_", str(text)).strip("_")
    if not name:
        return "_"
    return "_" + name if name[0].isdigit() else name


def load_map(mapping, *, what: str = "map") -> ImportMap:
    """Read and validate an import map.

    Parameters
    ----------
    mapping : str, path-like, dict or ImportMap
        A ``MAP.toml`` file, or the same content as a dict.

    Returns
    -------
    ImportMap

    Raises
    ------
    MapError
        When the file cannot be read, is not TOML, or breaks the schema (message: the map, the
        entry, the rule and the fix).
    """
    if isinstance(mapping, ImportMap):
        return mapping
    if isinstance(mapping, (str, os.PathLike)):
        path = str(mapping)
        try:
            with open(mapping, "rb") as fh:
                raw = fh.read()
            # an editor's UTF-8 byte-order mark is not part of the text (TOML itself has none)
            data = tomllib.loads(raw.removeprefix(codecs.BOM_UTF8).decode("utf-8"))
        except FileNotFoundError:
            raise MapError(f"cannot read the {what} {path}: no such file") from None
        except IsADirectoryError:
            raise MapError(f"cannot read the {what} {path}: it is a folder, give the MAP.toml file") from None
        except OSError as exc:
            raise MapError(f"cannot read the {what} {path}: {exc.strerror or exc}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
            raise MapError(f"{path}: not valid TOML ({exc}); fix the syntax (strings in double quotes, "
                           "one [section] header per table)") from None
    elif isinstance(mapping, dict):
        path, data = "<dict>", mapping
    else:
        raise MapError(f"the {what} must be a MAP.toml path or a dict, got {type(mapping).__name__}")
    with guarded(path, "an import map ([state], [command], ... tables of field addresses)", error=MapError):
        return _parse(data, path)  # a dict of unexpected types: one MapError, never a TypeError


def _parse(data: dict, path: str) -> ImportMap:
    m = ImportMap(path=path)
    for key in data:
        if key not in SECTIONS:
            raise m.error(f"[{key}]", "unknown section", f"sections are {', '.join('[' + s + ']' for s in SECTIONS)}")
        if not isinstance(data[key], dict):
            raise m.error(key, "must be a table", f"write it as a [{key}] section")
    for section in ("state", "command", "action"):
        for name, value in data.get(section, {}).items():
            where = f"[{section}] {name}"
            if name == EXPAND_KEY:
                if not (isinstance(value, list) and value and all(isinstance(v, str) and v for v in value)):
                    raise m.error(where, "must be a list of field names",
                                  'write e.g. "*" = ["observation.state"]')
                m.expand[section] = list(value)
                continue
            _check_name(m, section, name)
            if section == "command" and isinstance(value, dict) and "integrate" in value:
                getattr(m, section)[name] = _integrated(m, where, value)
            else:
                getattr(m, section)[name] = _field(m, where, value)
    for name, value in data.get("meta", {}).items():
        where = f"[meta] {name}"
        if not NAME_RE.match(name):
            raise m.error(where, "the name must match [A-Za-z_][A-Za-z0-9_]*", "rename the entry")
        if isinstance(value, str) and value.startswith(EPISODE_PREFIX):
            key = value[len(EPISODE_PREFIX):]
            if not key:
                raise m.error(where, "'episode:' needs an attribute name", 'write e.g. "episode:tasks"')
            m.meta[name] = key
        else:
            m.meta[name] = _field(m, where, value)
    mass = data.get("mass", {})
    given = [k for k in mass if k in MASS_KINDS]
    unknown = [k for k in mass if k not in MASS_KINDS]
    if unknown:
        raise m.error(f"[mass] {unknown[0]}", "unknown key", "give exactly one of feature, value, episode")
    if len(given) > 1:
        raise m.error("[mass]", f"gives {' and '.join(given)}", "give exactly one of feature, value, episode")
    if given:
        kind = given[0]
        value = mass[kind]
        if kind == "feature":
            m.mass = _field(m, "[mass] feature", value)
        elif kind == "value":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise m.error("[mass] value", f"is {value!r}", "give the mass in kg as a number >= 0")
            m.mass = float(value)
        else:
            if not isinstance(value, str) or not value:
                raise m.error("[mass] episode", f"is {value!r}", "name the episode attribute as a string")
            m.mass = value
        m.mass_kind = kind
    for name, value in data.get("frames", {}).items():
        where = f"[frames] {name}"
        if not NAME_RE.match(name):
            raise m.error(where, "the name must match [A-Za-z_][A-Za-z0-9_]*", "rename the entry")
        ok = isinstance(value, dict) and set(value) == {"parent", "child"} and all(
            isinstance(value[k], str) and value[k].strip("/") for k in ("parent", "child"))
        if not ok:
            raise m.error(where, f"is {value!r}", 'write e.g. { parent = "world", child = "hand_link" }')
        m.frames[name] = (value["parent"], value["child"])
    m.source = dict(data.get("source", {}))
    if not m.state and "state" not in m.expand:
        raise m.error("[state]", "the map has no state entry (at least one is required)",
                      'add e.g. [state] hand = "observation.state[0]"')
    if not (m.command or m.action or "command" in m.expand or "action" in m.expand):
        raise m.error("[command]/[action]", "the map has neither a command nor an action entry",
                      'add e.g. [command] desired = "action[0]" (absolute) or [action] dx = "action[0]" (deltas)')
    check_names(m, list(m.state), list(m.command), list(m.action))
    return m


def check_names(m: ImportMap, states: list[str], commands: list[str], actions: list[str]) -> None:
    """Names must be unique across the sections: a command's name is also its action's."""
    for a, b, why in ((states, commands, "a state and a command"), (commands, actions, "a command and an action "
                      "(a command makes the action of its name)")):
        clash = sorted(set(a) & set(b))
        if clash:
            raise m.error(clash[0], f"is both {why}", "rename one of them")
    for names, what in ((states, "state"), (commands, "command"), (actions, "action")):
        seen = set()
        for n in names:
            if n in seen:
                raise m.error(f"[{what}] {n}", "appears twice (an expanded field gives the same name)",
                              "rename the entry or drop the expansion")
            seen.add(n)


def _check_name(m: ImportMap, section: str, name: str) -> None:
    where = f"[{section}] {name}"
    if not NAME_RE.match(name):
        raise m.error(where, "the name must match [A-Za-z_][A-Za-z0-9_]*", "rename the entry")
    if section in ("state", "command") and name in RESERVED_NAMES:
        raise m.error(where, f"{name!r} is reserved (feature expressions use it for the object's mass)",
                      "rename the entry; the mass itself comes from the [mass] section")


def _integrated(m: ImportMap, where: str, value: dict) -> Field:
    """``{ integrate = "<field>", scale = s, start = "<field>" | number }`` of a [command] entry."""
    extra = sorted(set(value) - {"integrate", "scale", "start"})
    if extra:
        raise m.error(where, f"an integrated command takes the keys integrate, scale and start, not {extra[0]!r}",
                      'write e.g. { integrate = "actions[0]", scale = 0.05, start = "obs/robot0_eef_pos[0]" }')
    f = _field(m, where, {"field": value["integrate"], "scale": value.get("scale", 1.0)})
    start = value.get("start", 0.0)
    if isinstance(start, str):
        start = _field(m, f"{where} (start)", start)
    elif isinstance(start, bool) or not isinstance(start, (int, float)) or not math.isfinite(start):
        raise m.error(where, f"start is {start!r}", "give the set point's first value as a field or a number")
    else:
        start = float(start)
    return Field(f.text, f.name, f.index, f.scale, integrate=True, start=start)


def _field(m: ImportMap, where: str, value) -> Field:
    scale = 1.0
    if isinstance(value, dict):
        extra = sorted(set(value) - {"field", "scale"})
        if extra or "field" not in value:
            raise m.error(where, "an inline table takes the keys field and scale",
                          'write e.g. { field = "observation.state[0]", scale = 0.001 }')
        scale = value.get("scale", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale):
            raise m.error(where, f"scale is {scale!r}", "give a finite number")
        value = value["field"]
    if not isinstance(value, str) or not value.strip():
        raise m.error(where, f"is {value!r}, not a field address",
                      'write "<field>" or "<field>[<index>]" in double quotes')
    match = _ADDRESS_RE.match(value.strip())
    name, index = match["name"], match["index"]
    if not name or "[" in name and name.endswith("]") and not _SELECTOR_END_RE.search(name):
        raise m.error(where, f"{value!r} is not a field address", 'write "<field>" or "<field>[<index>]"')
    if index is not None and int(index) < 0:
        raise m.error(where, f"index {index} is negative", "indices count from 0")
    return Field(value.strip(), name, None if index is None else int(index), float(scale))
