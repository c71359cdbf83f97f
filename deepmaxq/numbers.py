"""Numbers as config files write them: YAML 1.1 reads ``1e3`` (no dot) and ``1.5e3`` (no
exponent sign) as strings, which for a count mean the integer they denote."""

from __future__ import annotations

import re
from decimal import Decimal
from typing import Any

_SCIENTIFIC = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


def integral(v: Any) -> Any:
    """``"1e3"`` / ``"1.5e3"`` -> 1000 / 1500 (exactly, through Decimal); anything else as given,
    so ``"1e3.5"`` and ``10.5`` still fail as integers do (pydantic already takes ``1000.0``)."""
    if isinstance(v, str) and _SCIENTIFIC.match(v.strip()):
        d = Decimal(v.strip())
        if d.adjusted() <= 18 and d == d.to_integral_value():  # 1e999999999 stays a string
            return int(d)
    return v
