"""YAML <-> ROS message conversion for the command line, without ros2cli.

`ros2 service call` and `ros2 action send_goal` take the request as YAML text and print
the response as YAML; these helpers do the same for our pip install, where ros2cli and
rosidl_runtime_py are not available. Errors name the field that is wrong.
"""
from __future__ import annotations

import array
import importlib
import math
from typing import Any

import yaml

_INT_TYPES = {'byte', 'octet', 'char', 'int8', 'uint8', 'int16', 'uint16', 'int32', 'uint32',
              'int64', 'uint64'}
_FLOAT_TYPES = {'float', 'double', 'float32', 'float64'}


class MessageFieldError(ValueError):
    """A request value does not fit the message type; the text names the field."""


def import_interface(type_name: str) -> Any:
    """Import an interface class from its full name, e.g. ``ocm_interfaces/srv/RunSkill``.

    Accepts the ``pkg/kind/Name`` form of ros2cli and the short ``pkg/Name`` form when the
    name is unambiguous.
    """
    parts = type_name.strip().split('/')
    if len(parts) == 2:
        candidates = [(parts[0], kind, parts[1]) for kind in ('msg', 'srv', 'action')]
    elif len(parts) == 3:
        candidates = [tuple(parts)]
    else:
        raise MessageFieldError(
            f"interface type '{type_name}' must look like 'package/srv/Name'")
    found = []
    for package, kind, name in candidates:
        try:
            module = importlib.import_module(f'{package}.{kind}')
        except ImportError:
            continue
        if hasattr(module, name):
            found.append(getattr(module, name))
    if len(found) != 1:
        problem = 'not found' if not found else 'ambiguous'
        raise MessageFieldError(f"interface type '{type_name}' {problem} (is the workspace "
                                'sourced and the package built?)')
    return found[0]


def parse_yaml_values(text: str | None) -> dict:
    """Parse the YAML argument of a call; empty text means an empty request."""
    if text is None or not text.strip():
        return {}
    try:
        values = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise MessageFieldError(f'request is not valid YAML: {err}') from err
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise MessageFieldError(f'request must be a YAML mapping, got {type(values).__name__}')
    return values


def set_message_fields(msg: Any, values: dict, path: str = '') -> Any:
    """Fill ``msg`` from a nested dict, checking names and types. Returns ``msg``."""
    fields = msg.get_fields_and_field_types()
    for key, value in values.items():
        where = f'{path}{key}'
        if key not in fields:
            raise MessageFieldError(
                f"'{where}' is not a field of {type(msg).__name__}; fields: "
                + ', '.join(fields))
        field_type = fields[key]
        current = getattr(msg, key)
        if hasattr(current, 'get_fields_and_field_types'):
            if not isinstance(value, dict):
                raise MessageFieldError(f"'{where}' must be a mapping of {field_type}")
            set_message_fields(current, value, where + '.')
            continue
        if field_type.startswith('sequence<') and '/' in field_type:
            if not isinstance(value, list):
                raise MessageFieldError(f"'{where}' must be a list")
            element_type = import_interface(field_type[len('sequence<'):-1].split(',')[0])
            setattr(msg, key, [set_message_fields(element_type(), item, f'{where}[{i}].')
                               for i, item in enumerate(value)])
            continue
        try:
            setattr(msg, key, _coerce(value, field_type))
        except (TypeError, ValueError, AssertionError) as err:
            raise MessageFieldError(f"'{where}' ({field_type}): {err}") from err
    return msg


def _coerce(value: Any, field_type: str) -> Any:
    base = field_type.split('<')[-1].rstrip('>').split(',')[0]
    if field_type.startswith('sequence<') or field_type.endswith(']'):
        if not isinstance(value, list):
            raise TypeError('expected a list')
        return [_coerce(v, base) for v in value]
    if base in _FLOAT_TYPES:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f'expected a number, got {value!r}')
        return float(value)
    if base in _INT_TYPES:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f'expected an integer, got {value!r}')
        return value
    if base == 'boolean':
        if not isinstance(value, bool):
            raise TypeError(f'expected true or false, got {value!r}')
        return value
    if base.startswith('string'):
        return str(value)
    return value


def message_to_dict(msg: Any) -> Any:
    """Convert a message (recursively) to plain python types for YAML output."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: message_to_dict(getattr(msg, name))
                for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple, array.array)) or type(msg).__name__ == 'ndarray':
        return [message_to_dict(v) for v in msg]
    if isinstance(msg, float) and not math.isfinite(msg):
        return str(msg)
    if isinstance(msg, bytes):
        return list(msg)
    return msg


def message_to_yaml(msg: Any) -> str:
    """YAML text of a message, in field order, as ros2cli prints it."""
    return yaml.safe_dump(message_to_dict(msg), sort_keys=False, default_flow_style=False)


def message_to_flow_yaml(msg: Any) -> str:
    """One-line YAML of a message, for logs of requests and feedback."""
    return yaml.safe_dump(message_to_dict(msg), sort_keys=False, default_flow_style=True,
                          width=10**6).strip()
