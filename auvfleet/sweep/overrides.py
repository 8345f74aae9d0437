"""``--set NAME=V1,V2,...``: one swept parameter, its values typed as the scenario's field they override."""

from __future__ import annotations

import re
import types
import typing
from typing import Any

from pydantic import BaseModel

from auvfleet.protocol.scenario import Scenario

from .grid import SHORT_NAMES, SPECIAL_NAMES, SweepError

__all__ = ["parse_set", "grid_param"]


_SEGMENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


_INT = re.compile(r"^[+-]?\d+$")


def _field_annotation(dotted: str) -> Any:
    """The type annotation of a dotted Scenario field, or None if it is not a model field."""
    model: Any = Scenario
    annotation: Any = None
    for part in dotted.split("."):
        if not (isinstance(model, type) and issubclass(model, BaseModel)) or part not in model.model_fields:
            return None
        annotation = model.model_fields[part].annotation
        model = _unwrap_model(annotation)
    return annotation


def _union_args(annotation: Any) -> tuple[Any, ...]:
    origin = typing.get_origin(annotation)
    if origin is typing.Union or origin is types.UnionType:
        return tuple(a for a in typing.get_args(annotation) if a is not type(None))
    if origin is typing.Annotated:
        return _union_args(typing.get_args(annotation)[0])
    return (annotation,)


def _unwrap_model(annotation: Any) -> Any:
    for a in _union_args(annotation):
        if isinstance(a, type) and issubclass(a, BaseModel):
            return a
    return None


def _parse_value(text: str, annotation: Any) -> Any:
    """One ``--set`` value: int, float, bool or str, steered by the field's type when known."""
    args = _union_args(annotation) if annotation is not None else ()
    if args and all(a is str or typing.get_origin(a) is typing.Literal for a in args):
        return text  # a string field: "1" stays "1"
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if _INT.match(text):
        value: Any = int(text)
        return float(value) if float in args and int not in args else value
    try:
        return float(text)
    except ValueError:
        return text


def parse_set(spec: str) -> tuple[str, list[Any]]:
    """Parse one ``--set NAME=V1,V2,...`` into the dotted field name and its values.

    Parameters
    ----------
    spec : str
        ``"epsilon=5,10,15,20"``. NAME is a short name (:data:`SHORT_NAMES`: the
        mission's epsilon, gamma, u_max, t_target of section 2.2; the radio's range,
        loss, latency; the comms listen_window, hold), ``strategy`` or
        ``dissemination`` (:data:`SPECIAL_NAMES`), or any dotted scenario path
        (``current.mean`` is not scalar; ``estimation.adaptive=true,false`` is).

    Returns
    -------
    tuple[str, list]
        ``("mission.epsilon", [5.0, 10.0, 15.0, 20.0])``. Values parse as int,
        float, bool (``true``/``false``) or str; an integer given for a float field
        of the scenario becomes a float. Strategy and dissemination values stay
        strings and must be among the allowed ones.

    Raises
    ------
    SweepError
        No ``=``, an empty or unknown name, an empty or repeated value, or a
        strategy/dissemination the engine does not know.
    """
    if not isinstance(spec, str) or "=" not in spec:
        raise SweepError(f"--set {spec!r}: expected NAME=V1,V2,... (e.g. epsilon=5,10,15)")
    raw_name, _, raw_values = spec.partition("=")
    name = raw_name.strip()
    if not name:
        raise SweepError(f"--set {spec!r}: the parameter name before '=' is empty")
    items = [v.strip() for v in raw_values.split(",")]
    if not raw_values.strip():
        raise SweepError(f"--set {spec!r}: no values after '='")
    if any(not v for v in items):
        raise SweepError(f"--set {spec!r}: empty value in the list (check for a stray comma)")
    if name in SPECIAL_NAMES:
        allowed = SPECIAL_NAMES[name]
        bad = [v for v in items if v not in allowed]
        if bad:
            raise SweepError(f"--set {spec!r}: unknown {name} {bad}; choose from {list(allowed)}")
        dotted, values = name, list(items)
    else:
        if "." in name:
            dotted = name
            if not all(_SEGMENT.match(p) for p in dotted.split(".")):
                raise SweepError(f"--set {spec!r}: {name!r} is not a dotted field path like mission.epsilon")
        elif name in SHORT_NAMES:
            dotted = SHORT_NAMES[name]
        else:
            known = sorted([*SHORT_NAMES, *SPECIAL_NAMES])
            raise SweepError(f"--set {spec!r}: unknown parameter {name!r}; use one of {known} or a dotted path")
        annotation = _field_annotation(dotted)
        values = [_parse_value(v, annotation) for v in items]
    _distinct(values, f"--set {spec!r}")
    return dotted, values


def grid_param(name: str, values: Any) -> tuple[str, list[Any]]:
    """One entry of ``auvfleet.sweep(grid={NAME: [V1, V2, ...]})``, as :func:`parse_set` makes ``--set NAME=V1,V2``.

    The same names (short, dotted, ``strategy``, ``dissemination``) and the same typing
    of values that are already Python values: an int given for a float field becomes a
    float (``{"mission.epsilon": [10, 20]}`` sweeps 10.0 and 20.0, as ``--set
    epsilon=10,20`` does), so the rows are those of the CLI's sweep.csv.

    Raises
    ------
    SweepError
        An empty or unknown name, no values, a repeated value, or a strategy or
        dissemination the engine does not know; names the entry.
    """
    where = f"grid {name!r}"
    if not isinstance(name, str) or not name.strip():
        raise SweepError(f"{where}: the parameter name is empty")
    if isinstance(values, (str, bytes)) or not isinstance(values, (list, tuple)):
        raise SweepError(f"{where}: give its values as a list, e.g. [10, 20], got {values!r}")
    if not values:
        raise SweepError(f"{where}: no values")
    if name in SPECIAL_NAMES:
        bad = [v for v in values if v not in SPECIAL_NAMES[name]]
        if bad:
            raise SweepError(f"{where}: unknown {name} {bad}; choose from {list(SPECIAL_NAMES[name])}")
        dotted, typed = name, list(values)
    else:
        if "." in name:
            if not all(_SEGMENT.match(p) for p in name.split(".")):
                raise SweepError(f"{where}: not a dotted field path like mission.epsilon")
            dotted = name
        elif name in SHORT_NAMES:
            dotted = SHORT_NAMES[name]
        else:
            known = sorted([*SHORT_NAMES, *SPECIAL_NAMES])
            raise SweepError(f"{where}: unknown parameter; use one of {known} or a dotted path")
        args = _union_args(_field_annotation(dotted)) if _field_annotation(dotted) is not None else ()
        floats = float in args and int not in args
        typed = [float(v) if floats and isinstance(v, int) and not isinstance(v, bool) else v for v in values]
    _distinct(typed, where)
    return dotted, typed


def _distinct(values: list[Any], where: str) -> None:
    """SweepError if a grid value is repeated (1 and 1.0 are different values: their types differ)."""
    seen: list[Any] = []
    for v in values:
        if any(type(v) is type(s) and v == s for s in seen):
            raise SweepError(f"{where}: value {v!r} is repeated")
        seen.append(v)
