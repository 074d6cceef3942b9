"""The wire contract: what the plant side and the monitor say to each other on the bus.

``names`` holds the plant's signal and element names, ``schema`` the versioned payload
types, ``checks`` what a well-typed payload may still get wrong, ``payload`` the codecs
(the module to import payloads from) and ``transport`` the Zenoh session settings and
key layout. Both ``sim`` and the monitor's runtime import this room; it imports neither
(only :mod:`monitor.errors` and :mod:`monitor.tomlcheck`).
"""
