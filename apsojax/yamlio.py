"""The one YAML reader: every YAML file apsojax reads (configuration, thresholds, body, calibration, sequence
metadata, initial poses) goes through :func:`load_yaml` or :func:`parse_yaml`.

Beyond ``yaml.safe_load`` it refuses duplicate keys at any depth (PyYAML lets the last one win silently: a
repeated ``cam0:`` would track with the wrong camera), and every problem is one line that names the file and,
where there is one, the line and column, raised as the caller's error class (``ConfigError``,
``CalibrationError``, ...) so that the caller's ``except`` clauses keep working. Text is UTF-8, with or without
a byte-order mark.
"""

from __future__ import annotations

import codecs
from pathlib import Path
from typing import Any

import yaml

__all__ = ["DuplicateKeyError", "UniqueKeyLoader", "load_yaml", "parse_yaml", "read_text"]

_MERGE_TAG = "tag:yaml.org,2002:merge"


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A mapping holds the same key twice; `first_mark` and `problem_mark` are where."""

    def __init__(self, key: Any, first_mark, mark):
        super().__init__(None, None, f"duplicate key {key!r}", mark)
        self.key, self.first_mark = key, first_mark


class UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that raises :class:`DuplicateKeyError` on a key given twice in one mapping.

    Keys are compared as the values they load to (``1`` and ``1.0``, ``yes`` and ``true`` collide, as they
    would in the dict). Merge keys (``<<: *base``) are not duplicates: a key written beside them overrides the
    merged one, as YAML says.
    """

    def __init__(self, stream):
        super().__init__(stream)
        self._checked: set[yaml.MappingNode] = set()

    def compose_document(self):
        node = super().compose_document()
        if node is not None and _expanded_size(node, {}, set()) > MAX_NODES:
            raise yaml.composer.ComposerError(
                None,
                None,
                f"the document expands to more than {MAX_NODES:,} values through its aliases (a YAML bomb?); "
                "write the values out",
                node.start_mark,
            )
        return node

    def flatten_mapping(self, node):
        # Called on every mapping before its keys are constructed (and on merge sources before they are
        # merged), so the first call sees the keys written in the file; later calls see merged ones too.
        if node not in self._checked:
            self._check(node)
            self._checked.add(node)
        super().flatten_mapping(node)

    def _check(self, node) -> None:
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE_TAG:
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.setdefault(key, key_node.start_mark)
            except TypeError:  # unhashable: PyYAML's own error follows
                continue
            if first is not key_node.start_mark:
                raise DuplicateKeyError(key, first, key_node.start_mark)


MAX_NODES = 1_000_000
"""The most values a document may expand to through its aliases (``*a``): a "billion laughs" document of a few
lines would otherwise expand to 10^9 values when printed or walked."""


def _expanded_size(node, memo: dict[int, int], active: set[int]) -> int:
    """How many nodes ``node`` stands for once every alias is expanded (an alias to an enclosing node, a cycle,
    counts once); linear in the document's distinct nodes."""
    key = id(node)
    if key in memo:
        return memo[key]
    if key in active:
        return 1
    active.add(key)
    n = 1
    if isinstance(node, yaml.SequenceNode):
        for child in node.value:
            n += _expanded_size(child, memo, active)
            if n > MAX_NODES:
                break
    elif isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            n += _expanded_size(k, memo, active) + _expanded_size(v, memo, active)
            if n > MAX_NODES:
                break
    active.discard(key)
    memo[key] = n
    return n


def _line_col(text: str, position: int) -> str:
    """'line L, column C' (1-based) of character ``position`` of ``text``."""
    line, line_start = text.count("\n", 0, position) + 1, text.rfind("\n", 0, position) + 1
    return f"line {line}, column {position - line_start + 1}"


def parse_yaml(text: str, source: str | Path, error: type[Exception] = ValueError) -> Any:
    """The value of the YAML document ``text`` (None if empty), read from ``source`` (named in messages).

    Raises ``error`` with one line: the source, the line and column, and the problem.
    """
    try:
        return yaml.load(text, Loader=UniqueKeyLoader)  # a SafeLoader: no arbitrary objects
    except DuplicateKeyError as e:
        cols = e.first_mark.line == e.problem_mark.line  # on one line, the columns tell them apart
        at = [
            f"line {m.line + 1}" + (f", column {m.column + 1}" if cols else "") for m in (e.problem_mark, e.first_mark)
        ]
        raise error(
            f"{source}: duplicate key {e.key!r:.80} at {at[0]} (first at {at[1]}); each key may appear once per mapping"
        ) from e
    except yaml.reader.ReaderError as e:  # a character YAML does not allow (NUL, most control characters)
        raise error(
            f"{source}: not valid YAML ({_line_col(text, e.position)}): character "
            f"{chr(e.character)!r} is not allowed in YAML text"
        ) from e
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        problem = e.problem or e.context or str(e)
        if e.context and problem.startswith("but "):  # "expected a single document in the stream, but found ..."
            problem = f"{e.context}, {problem}"
        problem = " ".join(problem.split())
        raise error(f"{source}: not valid YAML{where}: {problem}") from e
    except yaml.YAMLError as e:
        raise error(f"{source}: not valid YAML: {' '.join(str(e).split())}") from e
    except RecursionError as e:
        raise error(f"{source}: not valid YAML: nested too deeply") from e


def read_text(path: str | Path, error: type[Exception] = ValueError, what: str = "file") -> str:
    """The UTF-8 text of ``path`` (a byte-order mark dropped); ``error`` names the path if it is missing, not
    a file, unreadable or not UTF-8."""
    path = Path(path)
    if not path.exists():
        raise error(f"{path}: {what} not found")
    if not path.is_file():
        raise error(f"{path}: not a file")
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise error(f"{path}: could not read: {e.strerror or e}") from e
    if raw.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        raise error(f"{path}: could not read: it starts with a UTF-16 byte-order mark; save it as UTF-8 text")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        head = raw[: e.start].decode("utf-8", errors="replace")
        raise error(
            f"{path}: could not read as UTF-8 text: byte 0x{raw[e.start]:02x} at "
            f"{_line_col(head, len(head))} is not UTF-8"
        ) from e


def load_yaml(path: str | Path, error: type[Exception] = ValueError, what: str = "file") -> Any:
    """Read the YAML file ``path``: its value, or None if it is empty (comments only).

    Duplicate keys are refused; ``error`` (the caller's error class) is raised with one line naming the file
    and the problem: ``"<path>: <what> not found"``, not UTF-8, a syntax error with its line and column, or a
    duplicate key with both lines.
    """
    return parse_yaml(read_text(path, error, what), path, error)
