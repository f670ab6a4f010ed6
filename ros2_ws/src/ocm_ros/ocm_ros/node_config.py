"""Declare ROS parameters once from a typed dataclass config (no rclpy import at load).

Every node has one ``@dataclass`` config whose fields carry a description and, where it
applies, a range or a set of choices (``#:`` comments in the class body are not visible
at run time, so each field carries ``metadata``). ``declare_config(node, Config)``
declares them all in ``__init__``, refuses a bad value at start with a clear
``ValueError`` and refuses it at run time (``ros2 param set``) with the same reason, and
returns a filled config instance that follows accepted run-time changes.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, TypeVar

from ocm_core.fields import field_bound
from ocm_core.limits import clip_text
from ocm_ros.node_runtime import failure_text

T = TypeVar('T')


def check_value(field: dataclasses.Field, value: Any) -> str | None:
    """None when ``value`` satisfies the field's constraints, else the reason."""
    meta = field.metadata
    if isinstance(value, float) and not math.isfinite(value):
        return f'parameter {field.name} must be a finite number, got {value}'
    bound = field_bound(field)
    if bound is not None and isinstance(value, (int, float)) and not isinstance(value, bool):
        reason = bound.reason(field.name, value, subject=f'parameter {field.name}')
        if reason is not None:
            return reason
    choices = meta.get('choices')
    if choices is not None and value not in choices:
        return (f'parameter {field.name} must be one of {list(choices)}, '
                f'got {clip_text(value)}')
    if isinstance(value, str) and len(value) > 4096:
        return f'parameter {field.name} is {len(value)} characters long; the limit is 4096'
    return None


def _descriptor(field: dataclasses.Field):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    meta = field.metadata
    descriptor = ParameterDescriptor(description=meta.get('doc', ''),
                                     read_only=bool(meta.get('read_only')))
    low, high = meta.get('low'), meta.get('high')
    if low is not None or high is not None:
        if isinstance(field.default, bool):
            pass
        elif isinstance(field.default, int):
            descriptor.integer_range = [IntegerRange(
                from_value=int(-2**63 if low is None else low),
                to_value=int(2**63 - 1 if high is None else high), step=1)]
        elif isinstance(field.default, float):
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(-1e308 if low is None else low),
                to_value=float(1e308 if high is None else high), step=0.0)]
    if meta.get('choices') is not None:
        descriptor.additional_constraints = f"one of {list(meta['choices'])}"
    return descriptor


def declare_config(node: Any, config_type: type[T]) -> T:
    """Declare one parameter per field of ``config_type`` on ``node``; return the values.

    Raises ValueError (with the parameter's name, the bad value and the accepted range
    or type) when a value given at start is refused. Later ``set_parameters`` calls on
    these parameters are refused with the same reasons, and accepted ones update the
    returned config.
    """
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    fields = {f.name: f for f in dataclasses.fields(config_type)}
    values = {}
    for field in fields.values():
        try:
            param = node.declare_parameter(field.name, field.default, _descriptor(field))
        except InvalidParameterTypeException as err:
            raise ValueError(f'parameter {field.name} must be of type '
                             f'{type(field.default).__name__}: {err}') from None
        except InvalidParameterValueException as err:
            raise ValueError(f'parameter {field.name}: {err}') from None
        reason = check_value(field, param.value)
        if reason is not None:
            raise ValueError(reason)
        values[field.name] = param.value
    config = config_type(**values)

    def on_set(parameters):
        from rcl_interfaces.msg import SetParametersResult

        for parameter in parameters:
            field = fields.get(parameter.name)
            if field is None:
                continue
            reason = check_value(field, parameter.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        for parameter in parameters:
            if parameter.name in fields:
                setattr(config, parameter.name, parameter.value)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return config


def error_response(response: Any, error_code: int, message: str) -> Any:
    """A fresh response of ``response``'s type carrying only an error.

    Used when ``response`` itself is unusable (it failed to serialise, or a callback
    raised half-way through filling it).
    """
    fresh = type(response)()
    fresh.success = False
    fresh.error_code = error_code
    fresh.error_msg = message
    return fresh


def serialisation_error(message: Any) -> str | None:
    """None when ``message`` serialises (as rclpy will when it sends it), else why not.

    rclpy serialises a response *after* the callback returned, outside any try block:
    an out-of-range integer there escapes the executor and kills the node. Checking here,
    inside the callback, turns it into an error response instead.
    """
    from rclpy.serialization import serialize_message

    try:
        serialize_message(message)
    except Exception as err:  # noqa: BLE001 - any failure means "cannot be sent"
        return f'{type(err).__name__}: {clip_text(err, 200)}'
    return None


def guarded(error_code: int):
    """Decorate a service callback so that any failure becomes an error response.

    A node must answer every request and keep serving. An exception escaping a callback,
    or a response that cannot be serialised, would take the executor (and the node)
    down. Either gives ``success = False``, ``error_code`` and a short reason in
    ``error_msg``; the traceback is logged.
    """

    def decorate(callback):
        @functools.wraps(callback)
        def wrapper(self, request, response):
            try:
                result = callback(self, request, response)
            except Exception as err:  # noqa: BLE001 - turned into an error response
                self.get_logger().error(failure_text(callback.__name__, err))
                return error_response(
                    response, error_code,
                    f'internal error: {type(err).__name__}: {clip_text(err, 200)}')
            reason = serialisation_error(result)
            if reason is not None:
                self.get_logger().error(f'{callback.__name__}: response not sendable: '
                                        f'{reason}')
                return error_response(response, error_code,
                                      f'internal error: response not sendable: {reason}')
            return result
        return wrapper
    return decorate


def shutdown_context(context=None) -> None:
    """``rclpy.try_shutdown`` that survives losing the race to rclpy's signal handler.

    rclpy's SIGINT/SIGTERM handler shuts the rcl context down from its own thread without
    the Python context's lock. A signal between ``try_shutdown``'s ``ok()`` check and its
    ``shutdown()`` then makes rcl raise "rcl_shutdown already called", and a clean stop
    would exit with a traceback. A context that is down afterwards is what was wanted.
    """
    import rclpy  # here, not at load: this module is imported without ROS too
    from rclpy.impl.implementation_singleton import rclpy_implementation

    try:
        rclpy.try_shutdown(context=context)
    except rclpy_implementation.RCLError:
        if rclpy.ok(context=context):
            raise
