"""The simulated task: the path-tracking crowd environment, its configuration and snapshots.

Composes the layers below it (the crowd in :mod:`drmpc.sim`, the MPC in :mod:`drmpc.control`,
observations in :mod:`drmpc.obs`, scenarios in :mod:`drmpc.scenario`) into one gymnasium
environment; numpy only.
"""
