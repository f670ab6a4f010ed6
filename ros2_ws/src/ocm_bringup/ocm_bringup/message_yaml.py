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

#: Inclusive value range of each integer type of the ROS IDL.
_INT_RANGES = {
    'byte': (0, 2**8 - 1), 'octet': (0, 2**8 - 1), 'char': (0, 2**8 - 1),
    'int8': (-2**7, 2**7 - 1), 'uint8': (0, 2**8 - 1),
    'int16': (-2**15, 2**15 - 1), 'uint16': (0, 2**16 - 1),
    'int32': (-2**31, 2**31 - 1), 'uint32': (0, 2**32 - 1),
    'int64': (-2**63, 2**63 - 1), 'uint64': (0, 2**64 - 1),
}
#: Largest finite value of each floating-point type (float32 would turn bigger ones to inf).
_FLOAT_MAX = {'float': 3.4028234663852886e38, 'float32': 3.4028234663852886e38,
              'double': 1.7976931348623157e308, 'float64': 1.7976931348623157e308}
#: Spellings of the non-finite values a float field takes as text (YAML: .nan, .inf).
_NON_FINITE_TEXT = {'nan': math.nan, '+nan': math.nan, '-nan': math.nan, '.nan': math.nan,
                    'inf': math.inf, '+inf': math.inf, 'infinity': math.inf,
                    '+infinity': math.inf, '.inf': math.inf, '+.inf': math.inf,
                    '-inf': -math.inf, '-infinity': -math.inf, '-.inf': -math.inf}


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
        # One line: PyYAML's own text spans several and quotes the input.
        problem = getattr(err, 'problem', None) or str(err).splitlines()[0]
        mark = getattr(err, 'problem_mark', None)
        where = f' (line {mark.line + 1}, column {mark.column + 1})' if mark else ''
        raise MessageFieldError(f'request is not valid YAML: {problem}{where}') from err
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise MessageFieldError(f'request must be a YAML mapping, got {type(values).__name__}')
    return values


def build_message(type_name: str, part: str, text: str | None) -> tuple[Any, Any]:
    """``(interface, message)``: the ``part`` (``Request``, ``Goal``, ...) of interface
    ``type_name`` filled from YAML ``text``, checked to serialise.

    Raises MessageFieldError with a one-line reason for anything that does not fit.
    """
    from rclpy.serialization import serialize_message

    interface = import_interface(type_name)
    if not hasattr(interface, part):
        kind = {'Request': 'a service', 'Goal': 'an action'}.get(part, f'a {part}')
        raise MessageFieldError(f"'{type_name}' is not {kind} type")
    message = set_message_fields(getattr(interface, part)(), parse_yaml_values(text))
    try:
        # Whatever the checks above missed fails here, not as a traceback in the call.
        serialize_message(message)
    except Exception as err:  # noqa: BLE001 - rclpy raises SystemError and others
        reason = ' '.join(str(err.__cause__ or err).split())
        raise MessageFieldError(f'the {part.lower()} cannot be serialised: '
                                f'{reason[:200]}') from err
    return interface, message


def split_field_type(field_type: str) -> tuple[str, str, int | None]:
    """``(base type, container, bound)`` of a field type string of rosidl.

    container is '' (a single value), 'sequence' (bound: max length or None) or 'array'
    (bound: exact length). ``'sequence<double, 3>'`` -> ``('double', 'sequence', 3)``,
    ``'double[36]'`` -> ``('double', 'array', 36)``, ``'string<=8'`` -> ``('string<=8', '',
    None)``.
    """
    if field_type.startswith('sequence<') and field_type.endswith('>'):
        inner = field_type[len('sequence<'):-1]
        head, comma, tail = inner.rpartition(', ')
        if comma and tail.strip().isdigit():
            return head, 'sequence', int(tail)
        return inner, 'sequence', None
    if field_type.endswith(']') and '[' in field_type:
        head, _, size = field_type[:-1].rpartition('[')
        if size.isdigit():
            return head, 'array', int(size)
    return field_type, '', None


def set_message_fields(msg: Any, values: dict, path: str = '') -> Any:
    """Fill ``msg`` from a nested dict, checking names, types and ranges. Returns ``msg``.

    Raises MessageFieldError naming the field for anything the message type cannot hold.
    """
    if not isinstance(values, dict):
        raise MessageFieldError(f"'{path.rstrip('.') or 'request'}' must be a mapping of "
                                f'{type(msg).__name__}')
    fields = msg.get_fields_and_field_types()
    for key, value in values.items():
        where = f'{path}{key}'
        if key not in fields:
            raise MessageFieldError(
                f'{clip(where)} is not a field of {type(msg).__name__}; fields: '
                + ', '.join(fields))
        field_type = fields[key]
        base, container, bound = split_field_type(field_type)
        try:
            if container:
                if not isinstance(value, list):
                    raise TypeError(f'expected a list, got {clip(value)}')
                if container == 'array' and len(value) != bound:
                    raise ValueError(f'expected exactly {bound} items, got {len(value)}')
                if bound is not None and len(value) > bound:
                    raise ValueError(f'expected at most {bound} items, got {len(value)}')
                if '/' in base:
                    element_type = import_interface(base)
                    items = [set_message_fields(element_type(), item, f'{where}[{i}].')
                             for i, item in enumerate(value)]
                else:
                    items = [_coerce(item, base) for item in value]
                    if base in ('byte', 'octet'):
                        items = b''.join(items)
                setattr(msg, key, items)
            elif '/' in base:
                set_message_fields(getattr(msg, key), value, where + '.')
            else:
                setattr(msg, key, _coerce(value, base))
        except MessageFieldError:
            raise
        except (TypeError, ValueError, AssertionError, OverflowError) as err:
            raise MessageFieldError(f"'{where}' ({field_type}): {err}") from err
    return msg


def clip(value: Any, limit: int = 60) -> str:
    """Short repr of a request value for an error message."""
    text = repr(value)
    return text if len(text) <= limit else f'{text[:limit]}... ({len(text)} characters)'


def _coerce(value: Any, base: str) -> Any:
    """One scalar of primitive type ``base`` from a YAML value, or TypeError/ValueError."""
    if base in _FLOAT_MAX:
        return _to_float(value, base)
    if base in _INT_RANGES:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f'expected an integer, got {clip(value)}')
        low, high = _INT_RANGES[base]
        if not low <= value <= high:
            raise ValueError(f'{clip(value)} is out of range [{low}, {high}]')
        return bytes([value]) if base in ('byte', 'octet') else value
    if base == 'boolean':
        if not isinstance(value, bool):
            raise TypeError(f'expected true or false, got {clip(value)}')
        return value
    if base.startswith(('string', 'wstring')):
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise TypeError(f'expected a string, got {clip(value)} (quote it)')
        text = value if isinstance(value, str) else str(value)
        _, _, limit = base.partition('<=')
        if limit.isdigit() and len(text) > int(limit):
            raise ValueError(f'at most {limit} characters, got {len(text)}')
        return text
    raise TypeError(f'unsupported field type {base}')


def _to_float(value: Any, base: str) -> float:
    """A float field's value: a YAML number, or text such as ``1e3`` (YAML 1.1 reads it as
    a string), ``nan`` or ``-inf``; finite values must fit the type."""
    if isinstance(value, bool):
        raise TypeError(f'expected a number, got {value!r}')
    if isinstance(value, str):
        text = value.strip()
        if text.lower() in _NON_FINITE_TEXT:
            return _NON_FINITE_TEXT[text.lower()]
        try:
            number = float(text)
        except ValueError:
            raise TypeError(f'expected a number, got {clip(value)}') from None
    elif isinstance(value, (int, float)):
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if isinstance(value, float) and not math.isfinite(value):
            return value  # .nan / .inf / -.inf, which a float field can hold
    else:
        raise TypeError(f'expected a number, got {clip(value)}')
    if not math.isfinite(number) or abs(number) > _FLOAT_MAX[base]:
        raise ValueError(f'{clip(value)} is out of range for {base} (largest '
                         f'{_FLOAT_MAX[base]:.7g}; write inf for infinity)')
    return number


def message_to_dict(msg: Any, brief: bool = False) -> Any:
    """Convert a message (recursively) to plain python types for YAML output.

    ``brief``: fields that hold messages or lists of messages are replaced by a short
    note (the full content is for ``--verbose``).
    """
    if hasattr(msg, 'get_fields_and_field_types'):
        out = {}
        for name, field_type in msg.get_fields_and_field_types().items():
            value = getattr(msg, name)
            base, container, _ = split_field_type(field_type)
            if brief and '/' in base:
                out[name] = (f'<{len(value)} x {base}>' if container
                             else f'<{base}, --verbose prints it>')
            else:
                out[name] = message_to_dict(value)
        return out
    if isinstance(msg, (list, tuple, array.array)) or type(msg).__name__ == 'ndarray':
        return [message_to_dict(v) for v in msg]
    if isinstance(msg, float) and not math.isfinite(msg):
        return str(msg)
    if isinstance(msg, bytes):
        return list(msg)
    return msg


def message_to_yaml(msg: Any, brief: bool = False) -> str:
    """YAML text of a message, in field order, as ros2cli prints it (``brief``: see
    `message_to_dict`)."""
    return yaml.safe_dump(message_to_dict(msg, brief), sort_keys=False,
                          default_flow_style=False)


def message_to_flow_yaml(msg: Any, brief: bool = False) -> str:
    """One-line YAML of a message, for logs of requests and feedback."""
    return yaml.safe_dump(message_to_dict(msg, brief), sort_keys=False,
                          default_flow_style=True, width=10**6).strip()
