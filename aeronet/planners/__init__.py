"""Planners (the user's "agents"): every way to fly the UAVs, behind one interface.

A planner is built as ``cls(params, ctx, sim)`` and returns displacements ``(E, U, 2)`` in
metres from :meth:`act`; the simulator clips them to ``v_max * dt`` and applies the motion
rules. See :func:`aeronet.planners.base.make_planner`.
"""
