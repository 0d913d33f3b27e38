"""The batched tensor core: state, counter-based RNG, simulator."""
