"""Simulation side of mpm-monitor: the reference plant, its MPC and the scenarios.

Everything here is pure numerics with explicit state and explicit random
generators; nothing in ``sim`` talks to the network.
"""
