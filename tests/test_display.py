"""refgov.display: numbers as the command line shows them (four significant digits, no
float noise)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from refgov.display import number, values


@settings(max_examples=300)
@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e12, max_value=1e12))
def test_a_number_shows_four_significant_digits_without_float_noise(v):
    text = number(v)
    shown = float(text)
    # rounded to 4 significant digits: off by at most half a unit of the 4th digit
    assert abs(shown - v) <= 5e-4 * abs(v) + 1e-300, (v, text)
    if 1e-4 <= abs(v) < 1e6:
        assert "e" not in text, text
    mantissa = text.split("e")[0]
    digits = mantissa.lstrip("-").replace(".", "").lstrip("0")
    assert len(digits) <= 4 or ("." not in text and "e" not in text), text  # 12346
    assert not mantissa.endswith(".") and not ("." in mantissa and mantissa.endswith("0"))


def test_numbers_as_shown():
    assert number(1.1500000000000001) == "1.15"
    assert number(0.30000000000000004) == "0.3"
    assert number(225.0) == "225"
    assert number(-0.0) == "0" and number(0) == "0"
    assert number(3.2e-07) == "3.2e-7"
    assert number(math.inf) == "inf"
    assert values([0.32, None, 1806.7], none="never") == "[0.32, never, 1807]"
