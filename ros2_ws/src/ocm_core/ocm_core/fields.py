"""Documented dataclass fields: one way to give a config field its description and limits.

A field's description and constraints live in its ``dataclasses.field`` metadata, so they
are there at run time (a string literal or ``#:`` comment under a field is not). The
learner configs (``ocm_learner.algos.config``) and the ROS node configs
(``ocm_ros.node_config.declare_config``) read the same keys: ``doc``, ``low``, ``high``,
``choices``, ``read_only``.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Sequence


def doc_field(default: Any, doc: str, *, low: float | None = None,
              high: float | None = None, choices: Sequence[Any] | None = None,
              read_only: bool = False) -> Any:
    """A dataclass field with a default, a description and optional constraints.

    ``low`` / ``high`` bound a number (inclusive), ``choices`` lists the accepted values,
    ``read_only`` marks values only read at start (ROS nodes refuse run-time changes).
    """
    return dataclasses.field(default=default, metadata={
        'doc': doc, 'low': low, 'high': high,
        'choices': None if choices is None else tuple(choices), 'read_only': read_only})


def field_docs(config_type: type) -> dict[str, str]:
    """Field name -> description of a dataclass built with `doc_field`, in field order."""
    return {f.name: f.metadata.get('doc', '') for f in dataclasses.fields(config_type)}
