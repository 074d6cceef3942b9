"""The always-on service: payloads and transport shared by the plant side and the monitor.

``payload`` fixes what travels on the bus (versioned, validated on decode);
``transport`` turns the ``[zenoh]`` configuration into sessions and key expressions.
"""
