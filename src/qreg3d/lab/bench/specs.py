"""Method specs: ``NAME`` or ``NAME:key=value,...``, the values parsed by the estimator's ``Options`` types."""
from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass

from ...estimators import check_method, get_estimator, methods, required_options

__all__ = ["HARNESS_OPTIONS", "MethodSpec", "parse_method_spec", "split_methods"]


# estimator options the harness gives per pair: lgr's patch ids, and the pose a dataset stores with a pair ("file")
HARNESS_OPTIONS = ("groups", "transformation")
BOOLEANS = {  # the words a spec may use for a bool option
    "1": True, "true": True, "yes": True, "on": True, "0": False, "false": False, "no": False, "off": False}


# ----------------------------------------------------------------------------- method specs
@dataclass(frozen=True)
class MethodSpec:
    """One method of a run: ``label`` (the spec string, used in tables and file names), the registered
    estimator ``name`` and its ``options`` (keyword arguments of ``qreg3d.register``)."""

    label: str
    name: str
    options: dict


def split_methods(text: str) -> list[str]:
    """``"qreg,open3d-ransac:iterations=1000,confidence=0.99;q"`` -> the spec strings.  Specs are separated by
    ';', or by ',' where the next item is not a ``key=value`` of the spec before it."""
    if ";" in text:
        return [s.strip() for s in text.split(";") if s.strip()]
    out = []
    for item in (s.strip() for s in text.split(",")):
        if out and "=" in item and ":" not in item and ":" in out[-1]:
            out[-1] += "," + item
        elif item:
            out.append(item)
    return out


def _field_types(options_cls) -> dict:
    try:
        hints = typing.get_type_hints(options_cls)
    except Exception:  # noqa: BLE001 - an annotation that cannot be resolved: fall back to the default's type
        hints = {}
    out = {}
    for f in dataclasses.fields(options_cls):
        t = hints.get(f.name, f.type)
        if not isinstance(t, type) and typing.get_origin(t) is None and f.default is not dataclasses.MISSING:
            t = type(f.default)
        out[f.name] = t
    return out


def _parse_value(text: str, kind, what: str):
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if args:  # a union such as int | None
        if text.lower() == "none" and type(None) in typing.get_args(kind):
            return None
        for a in args:
            try:
                return _parse_value(text, a, what)
            except ValueError:
                pass
        raise ValueError(f"{what}: cannot read {text!r} as {' or '.join(a.__name__ for a in args)}")
    if kind is bool:
        if text.lower() not in BOOLEANS:
            raise ValueError(f"{what}: expected true or false, got {text!r}")
        return BOOLEANS[text.lower()]
    if kind in (int, float, str):
        try:
            return kind(text)
        except ValueError:
            raise ValueError(f"{what}: expected {'an integer' if kind is int else 'a number'}, "
                             f"got {text!r}") from None
    raise ValueError(f"{what}: an option of type {getattr(kind, '__name__', kind)} cannot be given in a "
                     f"method spec (Python API only)")


def parse_method_spec(spec: str) -> MethodSpec:
    """``"name"`` or ``"name:key=value,key=value"`` -> :class:`MethodSpec`.

    Values are parsed by the type of the estimator's ``Options`` field (int, float, bool, str); ValueError naming
    the spec and the option for an unknown method or option, a malformed item, a value of the wrong type, an
    option the harness gives itself (lgr's ``groups``), or a method needing options the harness cannot give."""
    name, _, rest = spec.strip().partition(":")
    name = name.strip()
    if name not in methods():
        check_method(name)  # raises: unknown method, with the list of names
    need = [o for o in required_options(name) if o not in HARNESS_OPTIONS]
    if need:
        check_method(name)  # raises: needs options only the Python API can give
    types = _field_types(get_estimator(name).Options)
    options = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = (s.strip() for s in item.partition("="))
        where = f"method {spec!r}"
        if not eq or not key:
            raise ValueError(f"{where}: expected key=value, got {item!r}")
        if key not in types:
            raise ValueError(f"{where}: {name!r} has no option {key!r}; its options are: {', '.join(types)}")
        if key in HARNESS_OPTIONS:
            raise ValueError(f"{where}: option {key!r} is given by the harness per pair (groups: see --superpoint; "
                             "transformation: the pose the dataset stores with the pair)")
        if key in options:
            raise ValueError(f"{where}: option {key!r} given twice")
        options[key] = _parse_value(value, types[key], f"{where}, option {key}")
    try:  # the values' ranges: an estimator's Options check them when built
        get_estimator(name).Options(**options)
    except ValueError as e:
        raise ValueError(f"method {spec!r}: {e}") from None
    return MethodSpec(spec.strip(), name, options)
