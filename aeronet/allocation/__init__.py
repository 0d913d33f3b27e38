"""Per-slot bandwidth/power allocators of problem P2 (SPEC.md section 4).

Built-ins (registered by name in :mod:`aeronet.registry`, imported only when asked for; build one
with ``registry("allocator").build("exact", ctx)``):

- ``qos_heuristic`` -- :class:`aeronet.allocation.qos_heuristic.QoSHeuristic`, Algorithm 1;
- ``dual_ascent`` -- :class:`aeronet.allocation.dual_ascent.DualAscent`, the Lagrangian benchmark;
- ``exact`` -- :class:`aeronet.allocation.exact.ExactAllocator`, the KKT optimum of P2;
- ``equal`` -- :class:`aeronet.allocation.equal.EqualAllocator`, equal split;
- ``proportional_fair`` -- :class:`aeronet.allocation.proportional_fair.ProportionalFair`.

Shared math (the SNR-price map, the fronthaul cap, the constraint checker, the helpers every
allocator uses: ``normalize``, ``cap_rates``, ``slack_and_feasible``, ``finish``) lives in
:mod:`aeronet.allocation.common`; the rate itself in :mod:`aeronet.channel.rate`. Nothing is
imported here.
"""
