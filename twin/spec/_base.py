"""Shared base class of every specification model.

Every model forbids unknown keys and is immutable once validated. An unknown key is reported
with a "did you mean ..." suggestion computed with :mod:`difflib` from the model's own fields.
"""

from __future__ import annotations

import difflib
from typing import Any

from pydantic import BaseModel, ConfigDict, model_validator


class SpecModel(BaseModel):
    """Base of the spec models: ``extra="forbid"``, frozen, unknown keys get a suggestion."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @model_validator(mode="before")
    @classmethod
    def _reject_unknown_keys(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        allowed: set[str] = set()
        for name, info in cls.model_fields.items():
            allowed.add(name)
            if info.alias:
                allowed.add(info.alias)
        unknown = [k for k in data if isinstance(k, str) and k not in allowed]
        if unknown:
            parts = []
            for key in unknown:
                close = difflib.get_close_matches(key, sorted(allowed), n=1, cutoff=0.6)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                parts.append(f"unknown key {key!r}{hint}")
            raise ValueError(
                f"{'; '.join(parts)} (expected one of: {', '.join(sorted(allowed))})"
            )
        return data
