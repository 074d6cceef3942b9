"""Every element's ``sensitivity`` verdict on every scenario file of a directory.

``python tests/engine/all_verdicts.py DIR OUT.json`` (with ``PYTHONPATH`` set to the
checkout to run) simulates each ``*.toml`` of ``DIR`` as ``mpm compare --random`` does
and writes ``{file: {element: verdict}}``; ``--diff OLD.json NEW.json`` lists every
element whose verdict differs (the compare JSON keeps the truth elements' only).
"""

from __future__ import annotations

import json
import sys
from multiprocessing import Pool
from pathlib import Path
from typing import Any

_WORKER: dict[str, Any] = {}


def _init() -> None:
    from monitor.config import load_config
    from monitor.plugin_manager import get_plugin_manager

    config = load_config()
    host = get_plugin_manager()
    name = config.analysis.excitation
    check_options = config.analysis.options_for("excitation_checks", name)
    options = config.analysis.options_for("detectors", "sensitivity")
    _WORKER.update(
        config=config,
        check=host.build_excitation_check(name, check_options),
        detector=host.build_detector("sensitivity", options),
    )


def _verdicts(path: str) -> tuple[str, dict[str, str]]:
    from monitor.study import run_streams, simulate_run
    from monitor.window import Window
    from sim.model import paper_model
    from sim.operating_point import PAPER_OPERATING_POINT as OP
    from sim.scenario import load_scenario

    model, scenario = paper_model(), load_scenario(path)
    plant = scenario.plant_model(model)
    rng = run_streams(scenario.seed)[1]
    traj = simulate_run(scenario, plant, model, _WORKER["config"], rng)
    window = Window.from_trajectory(traj, model, OP)
    result = _WORKER["detector"].detect(window, _WORKER["check"].check(window))
    return Path(path).name, {k: v.verdict for k, v in result.elements.items()}


def main() -> int:
    if sys.argv[1] == "--diff":
        old, new = (json.loads(Path(p).read_text()) for p in sys.argv[2:4])
        lines = [
            f"{f} {e}: {v} -> {new[f][e]}"
            for f in sorted(old)
            for e, v in old[f].items()
            if new[f][e] != v
        ]
        print("\n".join([*lines, f"{len(old)} windows: {len(lines)} verdicts differ"]))
        return 1 if lines else 0
    files = sorted(str(p) for p in Path(sys.argv[1]).glob("*.toml"))
    with Pool(2, initializer=_init) as pool:
        out = dict(pool.map(_verdicts, files))
    Path(sys.argv[2]).write_text(json.dumps(out, indent=0, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
