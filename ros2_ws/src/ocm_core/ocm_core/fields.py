"""Documented dataclass fields: one way to give a config field its description and limits.

A field's description and constraints live in its ``dataclasses.field`` metadata, so they
are there at run time (a string literal or ``#:`` comment under a field is not). The
learner configs (``ocm_learner.algos.config``) and the ROS node configs
(``ocm_ros.node_config.declare_config``) read the same keys: ``doc``, ``low``, ``high``,
``low_open``, ``choices``, ``read_only``.

`Bound` is the one range rule of every config: a node config's field carries its range in
its metadata (`field_bound`); the learner configs, whose classes share their field names,
keep theirs in one table by name (``ocm_learner.algos.config.BOUNDS``) so that a name has
one range in every learner.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Sequence


def _number(value: float) -> str:
    """An integer bound in full (9223372036854675807, not 9.22337e+18), others short."""
    return str(value) if isinstance(value, int) else f'{value:g}'


@dataclasses.dataclass(frozen=True)
class Bound:
    """Accepted values of a numeric field: ``low <= value <= high`` (``low < value`` when
    ``low_open``); None leaves that side open."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False

    def describe(self, name: str) -> str:
        """``'0 < learning_rate <= 1'``: the range as `reason` words it."""
        low = '' if self.low is None else f'{_number(self.low)} {"<" if self.low_open else "<="} '
        high = '' if self.high is None else f' <= {_number(self.high)}'
        return f'{low}{name}{high}'

    def reason(self, name: str, value: float, subject: str | None = None) -> str | None:
        """None when ``value`` lies in the range, else why not, with the range: "<subject>
        must be 0 < name <= 1, got 2" (``subject``: ``'name'`` quoted by default)."""
        too_low = self.low is not None and (value <= self.low if self.low_open
                                            else value < self.low)
        too_high = self.high is not None and value > self.high
        if too_low or too_high:
            subject = repr(name) if subject is None else subject
            return f'{subject} must be {self.describe(name)}, got {value!r}'
        return None

    def check(self, name: str, value: float) -> None:
        """ValueError (`reason`) when ``value`` lies outside the range."""
        reason = self.reason(name, value)
        if reason is not None:
            raise ValueError(reason)


def doc_field(default: Any, doc: str, *, low: float | None = None,
              high: float | None = None, low_open: bool = False,
              choices: Sequence[Any] | None = None, read_only: bool = False) -> Any:
    """A dataclass field with a default, a description and optional constraints.

    ``low`` / ``high`` bound a number (inclusive; ``low_open``: ``low`` excluded),
    ``choices`` lists the accepted values, ``read_only`` marks values only read at start
    (ROS nodes refuse run-time changes).
    """
    return dataclasses.field(default=default, metadata={
        'doc': doc, 'low': low, 'high': high, 'low_open': low_open,
        'choices': None if choices is None else tuple(choices), 'read_only': read_only})


def field_bound(field: dataclasses.Field) -> Bound | None:
    """The `Bound` of a `doc_field` with ``low`` or ``high``; None when it has neither."""
    low, high = field.metadata.get('low'), field.metadata.get('high')
    if low is None and high is None:
        return None
    return Bound(low, high, bool(field.metadata.get('low_open')))


def field_docs(config_type: type) -> dict[str, str]:
    """Field name -> description of a dataclass built with `doc_field`, in field order."""
    return {f.name: f.metadata.get('doc', '') for f in dataclasses.fields(config_type)}
