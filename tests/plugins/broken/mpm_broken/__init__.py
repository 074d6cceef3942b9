"""Test-only plugins that fail in different ways; each is its own entry point."""
