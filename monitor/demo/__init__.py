"""``mpm demo``: simulator, monitor and gate as child processes on one machine.

``run`` drives the children (``children``, reading their JSON lines with
``json_lines``), ``progress`` shows the stages and ``figures`` computes the settling
times the demo reports.
"""
