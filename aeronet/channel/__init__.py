"""The radio channel: line of sight (geometric or statistical), path loss and fading, rates.

- ``los_geometric``: exact LoS of every UAV-user link against the city's prisms (Section II-C).
- ``los_statistical``: Al-Hourani's sigmoid, the ITU-R P.1410 building-crossing model, always-LoS.
- ``fading``: ``beta_0 / d^alpha`` path loss with Rician (LoS) / Rayleigh (NLoS) fading (II-B).
- ``rate``: the Shannon rate of eq. (6) and the allocator's gain ``a_k = beta_k |g_k|^2 / N0``.
"""
