"""Reading YAML safely: YAML 1.2 numbers, limits checked before any object is built,
and the line of every field.

PyYAML follows YAML 1.1, where a float needs a dot (``1e-6`` is a string); the
loader here adds the YAML 1.2 forms (``1e-6``, ``1E+3``, ``.5``, ``-2e3``). Before
it composes the node graph (which recurses once per nesting level) or builds a
Python object, it walks the parser's event stream, which needs no recursion,
and refuses a document nested deeper than :data:`MAX_DEPTH`, with more than
:data:`MAX_ALIASES` aliases, or whose expansion (every alias counted at the size
of its anchor) has more than :data:`MAX_NODES` nodes: the "billion laughs".
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import yaml

from ..errors import ProblemFileError

__all__ = ["MAX_DEPTH", "MAX_ALIASES", "MAX_NODES", "MAX_DIGITS", "Overlong", "Loader", "read_yaml"]

#: Deepest nesting of mappings and sequences accepted (a problem file needs about 5).
MAX_DEPTH = 64
#: Most aliases (``*name``) accepted in one file.
MAX_ALIASES = 1_000
#: Most nodes of the document with every alias expanded.
MAX_NODES = 1_000_000

_FLOAT_12 = re.compile(r"""^(?:
    [-+]?(?:[0-9][0-9_]*)?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
  | [-+]?[0-9][0-9_]*\.(?:[0-9_]*)?(?:[eE][-+]?[0-9]+)?
  | [-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
  | [-+]?\.(?:inf|Inf|INF)
  | \.(?:nan|NaN|NAN)
)$""", re.VERBOSE)


class Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats (``1e-6``, ``.5``, ``1E+3``)."""

    yaml_implicit_resolvers = {
        first: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:float"]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }


Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12,
                             list("-+0123456789."))

#: Longest integer literal converted (Python refuses more than 4300 digits).
MAX_DIGITS = 400


class Overlong:
    """Stands for an integer literal of more than :data:`MAX_DIGITS` digits (never converted),
    so the reader names its field: ``expected a finite number, got an integer of 5000 digits``."""

    def __init__(self, digits: int) -> None:
        self.digits = digits

    def __repr__(self) -> str:
        return f"of {self.digits} digits"


def _construct_int(loader: Loader, node: yaml.ScalarNode) -> int | Overlong:
    digits = len(node.value.lstrip("+-").replace("_", ""))
    if digits > MAX_DIGITS:
        return Overlong(digits)
    return yaml.SafeLoader.construct_yaml_int(loader, node)


Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)


#: The event pre-scan needs no resolver: libyaml's parser where it is built (fast, and it
#: stops at 1000 levels itself), else PyYAML's (linear per event but quadratic in the depth
#: of flow collections, which the depth limit bounds).
_EventLoader = getattr(yaml, "CSafeLoader", Loader)


def _yaml_error(err: yaml.YAMLError, file: str | None) -> ProblemFileError:
    mark = getattr(err, "problem_mark", None)
    line = mark.line + 1 if mark is not None else None
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    context, cmark = getattr(err, "context", None), getattr(err, "context_mark", None)
    if context and cmark is not None and cmark.line + 1 != line:
        problem += f" ({context} started at line {cmark.line + 1})"
    return ProblemFileError(f"YAML syntax error: {problem}", file=file, line=line)


def _check_limits(events: Iterator[yaml.Event], file: str | None) -> None:
    """Walk the event stream; raise before the nesting, aliases or expansion grow too big."""
    stack: list[list[Any]] = [[0, None]]  # per open collection: [expanded size, anchor]
    anchors: dict[str, int] = {}
    aliases = 0

    def add(size: int, anchor: str | None, event: yaml.Event) -> None:
        if anchor is not None:
            anchors[anchor] = size
        stack[-1][0] += size
        if stack[-1][0] > MAX_NODES:
            raise ProblemFileError(
                f"the document expands to more than {MAX_NODES:,} nodes (an alias bomb?)",
                file=file, line=event.start_mark.line + 1)

    for event in events:
        if isinstance(event, yaml.CollectionStartEvent):
            stack.append([1, event.anchor])
            if len(stack) - 1 > MAX_DEPTH:
                raise ProblemFileError(f"nested more than {MAX_DEPTH} levels deep", file=file,
                                       line=event.start_mark.line + 1)
        elif isinstance(event, yaml.CollectionEndEvent):
            size, anchor = stack.pop()
            add(size, anchor, event)
        elif isinstance(event, yaml.ScalarEvent):
            add(1, event.anchor, event)
        elif isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_ALIASES:
                raise ProblemFileError(f"more than {MAX_ALIASES} aliases", file=file,
                                       line=event.start_mark.line + 1)
            add(anchors.get(event.anchor, 1), None, event)
        elif isinstance(event, yaml.DocumentEndEvent):
            stack = [[0, None]]


def read_yaml(text: str, file: str | None) -> tuple[Any, yaml.Node | None]:
    """Check the limits, then compose and construct one YAML document.

    Returns
    -------
    data : object
        The constructed document (None for an empty one).
    node : yaml.Node or None
        Its node graph, for line numbers.

    Raises
    ------
    ProblemFileError
        On a syntax error or a document over the limits (with its line).
    """
    try:
        try:
            _check_limits(yaml.parse(text, Loader=_EventLoader), file)
        except yaml.YAMLError as err:
            if _EventLoader is Loader or "nesting depth" in str(err):
                raise
            # PyYAML's messages name the character; rescan to report the same error its way
            _check_limits(yaml.parse(text, Loader=Loader), file)
        loader = Loader(text)
        try:
            node = loader.get_single_node()
            data = loader.construct_document(node) if node is not None else None
        finally:
            loader.dispose()
    except yaml.YAMLError as err:
        raise _yaml_error(err, file) from err
    return data, node
