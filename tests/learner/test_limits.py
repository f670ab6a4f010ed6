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
