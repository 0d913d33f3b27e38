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

    def table(self, c: int) -> torch.Tensor:
        """``(F c, entries)`` contiguous: the first ``c`` columns of every field."""
        if c not in self._tables:
            self._tables[c] = self.fields[:, :c].reshape(self.fields.shape[0] * c, -1).contiguous()
        return self._tables[c]
