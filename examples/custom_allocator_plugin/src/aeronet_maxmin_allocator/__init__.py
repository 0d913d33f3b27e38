"""An example AeroNet allocator plugin (see docs/plugins.md for the walk-through)."""
