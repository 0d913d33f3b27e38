"""Ground-user mobility: the shared motion rule, the hybrid RPGM/random-walk model, join/leave
rules (their own plugin kind, ``membership``) and a static baseline.

- :mod:`aeronet.core.motion`: ``move`` (velocity update, boundary reflection, rejection of
  moves into buildings with bounded retries), used by users, group reference points and UAVs.
- :mod:`aeronet.mobility.hybrid`: ``HybridRpgm`` (Section II-A of the paper, SPEC section 2).
- :mod:`aeronet.mobility.membership`: ``DistanceProbabilistic`` and ``FixedMembership``.
- :mod:`aeronet.mobility.static`: ``StaticUsers``.
"""
