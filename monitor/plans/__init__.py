"""Excitation plans: proposals for tests that settle inconclusive elements."""
