"""Built-in plugins of mpm-monitor: detectors, updaters and excitation checks."""
