"""What the LoS and the segment candidate indices share: per-column tables of their fields."""

from __future__ import annotations

import torch


class ColumnTables:
    """Mixin for an index dataclass with ``fields (F, max_columns, entries)`` and a
    ``_tables`` cache dict: the first ``c`` columns of every field as one contiguous
    ``(F c, entries)`` table (queries gather from it in one call)."""

    fields: torch.Tensor
    _tables: dict

    @property
    def max_columns(self) -> int:
        return self.fields.shape[1]

    def table(self, c: int, start: int = 0) -> torch.Tensor:
        """``(F (c - start), entries)`` contiguous: columns ``start .. c - 1`` of every field."""
        key = (start, c)
        if key not in self._tables:
            cols = self.fields[:, start:c]
            self._tables[key] = cols.reshape(self.fields.shape[0] * (c - start), -1).contiguous()
        return self._tables[key]
