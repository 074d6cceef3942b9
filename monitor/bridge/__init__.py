"""Bridges from a site's own systems onto the plant's Zenoh keys (OPC UA)."""
