"""Optional C kernels for the CPU hot spots that per-call overhead dominates (see
:mod:`aeronet.native.build`). Each one reproduces its numpy reference bit for bit, checks
that on first use, and falls back to it otherwise."""
