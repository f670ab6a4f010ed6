"""The bounds every node applies to what it echoes back (ocm_core.limits)."""
from __future__ import annotations

import pytest

from ocm_core.limits import check_finite, check_name, clip_text, MAX_ECHO_CHARS


@pytest.mark.parametrize('text', ['x' * 10_000, '\U000e0077' * 10_000, '\0\n\t' * 5000,
                                  "'\"" * 5000])
def test_clip_text_is_short_whatever_the_escapes(text):
    # Regression: the cut was made before repr(), so 80 characters that each escape to
    # 10 (\U000e0077) came back as 800 and pushed error messages past their limit.
    shown = clip_text(text)
    assert len(shown) <= MAX_ECHO_CHARS + 40
    assert f'({len(text)} chars)' in shown


def test_clip_text_keeps_short_text_whole():
    assert clip_text('yellow_cube') == "'yellow_cube'"
    assert clip_text(3) == "'3'"


def test_check_name_and_check_finite_give_reasons():
    assert check_name('ok', 'id') is None
    assert 'limit is 4' in check_name('toolong', 'id', limit=4)
    assert 'NUL' in check_name('a\0b', 'id')
    assert check_finite(1.0, 'x', 0.0, 2.0) is None
    assert 'finite' in check_finite(float('nan'), 'x', 0.0, 2.0)
    assert 'must lie in' in check_finite(5.0, 'x', 0.0, 2.0)


def test_node_and_learner_configs_check_ranges_with_one_rule():
    """`ocm_core.fields.Bound` is the range rule of the node configs (`doc_field` metadata,
    `ocm_ros.node_config.check_value`) and of the learner configs (`BOUNDS`): the same
    edges, an open low end, the range in the reason."""
    import dataclasses

    from ocm_core.fields import Bound, doc_field, field_bound
    from ocm_ros.node_config import check_value

    @dataclasses.dataclass
    class Config:
        rate: float = doc_field(1.0, 'A rate.', low=0.0, high=10.0, low_open=True)
        count: int = doc_field(1, 'A count.', low=1)
        name: str = doc_field('x', 'A name.')

    rate, count, name = dataclasses.fields(Config)
    assert field_bound(rate) == Bound(0.0, 10.0, low_open=True) and field_bound(name) is None
    assert check_value(rate, 10.0) is None and check_value(count, 10**9) is None
    assert check_value(rate, 0.0) == 'parameter rate must be 0 < rate <= 10, got 0.0'
    assert 'rate <= 10' in check_value(rate, 10.5) and '1 <= count' in check_value(count, 0)
    assert check_value(rate, float('nan')).endswith('must be a finite number, got nan')
    with pytest.raises(ValueError, match=r"'gamma' must be 0 <= gamma <= 1, got 2"):
        Bound(0.0, 1.0).check('gamma', 2)
