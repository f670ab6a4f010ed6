"""Declare ROS parameters once from a typed dataclass config (no rclpy import here).

Every node has one ``@dataclass`` config whose field docstrings (``#:`` comments in the
class body are not visible at run time, so each field carries ``metadata={'doc': ...}``)
become the parameter descriptions. ``declare_config(node, Config)`` declares them all in
``__init__`` and returns a filled config instance.
"""
from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar('T')


def doc_field(default: Any, doc: str) -> Any:
    """A dataclass field with a default and a description."""
    return dataclasses.field(default=default, metadata={'doc': doc})


def declare_config(node: Any, config_type: type[T]) -> T:
    """Declare one parameter per field of ``config_type`` on ``node``; return the values."""
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for field in dataclasses.fields(config_type):
        descriptor = ParameterDescriptor(description=field.metadata.get('doc', ''))
        param = node.declare_parameter(field.name, field.default, descriptor)
        values[field.name] = param.value
    return config_type(**values)


def guarded(error_code: int):
    """Decorate a service callback so an unexpected exception becomes an error response.

    A node must answer every request and keep serving; an exception escaping a callback
    would take the executor (and the node) down. The response gets ``success = False``,
    ``error_code`` and the exception text in ``error_msg``; the traceback is logged.
    """
    import functools
    import traceback

    def decorate(callback):
        @functools.wraps(callback)
        def wrapper(self, request, response):
            try:
                return callback(self, request, response)
            except Exception as err:  # noqa: BLE001 - turned into an error response
                self.get_logger().error(f'{callback.__name__} failed: {err}\n'
                                        + traceback.format_exc())
                response.success = False
                response.error_code = error_code
                response.error_msg = f'internal error: {type(err).__name__}: {err}'
                return response
        return wrapper
    return decorate
