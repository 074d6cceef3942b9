"""``mpm model``: check a model file, export an approved model, show the built-in one.

``mpm model check FILE`` reads a model file as the monitor would and prints what it
understood (signals, units, sample time, elements in hours) or one line naming the
file and key (exit 2). ``mpm model export ID --out DIR`` writes an approved proposal
as a model file with its approval record beside it; ``mpm model builtin`` prints the
path of the milling circuit's model file.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from monitor.cli.service import add_state_dir, state_dir

__all__ = ["add_model_command"]


def _summary(path: str) -> dict[str, Any]:
    from sim.model_file import read_model_file

    mf = read_model_file(path)
    m = mf.model
    out: dict[str, Any] = {
        "file": path,
        "plant": mf.plant,
        "shape": list(m.shape),
        "sample_time_s": m.sample_time_h * 3600.0,
        "version": m.version,
        "cvs": {c: m.cv_units.get(c, "") for c in m.cv_names},
        "mvs": {v: m.mv_units.get(v, "") for v in m.mv_names},
        "elements": {
            f"g{i + 1}{j + 1}": e.as_dict()
            for i, row in enumerate(m.elements)
            for j, e in enumerate(row)
        },
        "operating_point": mf.operating_point is not None,
        "approval": sorted(mf.approval),
    }
    return out


def _cmd_check(args: argparse.Namespace) -> int:
    s = _summary(args.file)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    n_cv, n_mv = s["shape"]
    print(
        f"{s['file']}: {n_cv}x{n_mv} model of {s['plant'] or '(no plant name)'}, "
        f"version {s['version']}, sample time {s['sample_time_s']:g} s"
    )
    print("  CVs: " + ", ".join(f"{c} [{u}]" for c, u in s["cvs"].items()))
    print("  MVs: " + ", ".join(f"{v} [{u}]" for v, u in s["mvs"].items()))
    for name, e in s["elements"].items():
        print(f"  {name}: k {e['k']:.6g}, a {e['a']:.6g} 1/h, th {e['th']:.6g} h")
    if not s["operating_point"]:
        print("  no operating point or limits (a plain model JSON): the bridge needs a full file")
    if s["approval"]:
        print("  approval record: " + ", ".join(s["approval"]))
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from monitor.gate.export import export_approved
    from monitor.store.database import Store

    with Store(state_dir(args)) as store:
        path = export_approved(store, args.id, args.out)
    print(path)
    return 0


def _cmd_builtin(args: argparse.Namespace) -> int:
    from sim.model_file import builtin_model_path

    print(builtin_model_path(args.name))
    return 0


def add_model_command(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``model`` (check, export, builtin) to ``subparsers``."""
    parser = subparsers.add_parser("model", help="model files: check, export an approved model")
    sub = parser.add_subparsers(dest="model_command", required=True)
    c = sub.add_parser("check", help="read a model file and print what it holds")
    c.add_argument("file", help="model file (.json or .toml)")
    c.add_argument("--json", action="store_true", help="print JSON")
    c.set_defaults(func=_cmd_check)
    e = sub.add_parser("export", help="write an approved proposal as a model file")
    e.add_argument("id", help="proposal id (approved or applied)")
    e.add_argument("--out", required=True, help="directory to write the model file into")
    add_state_dir(e)
    e.set_defaults(func=_cmd_export)
    b = sub.add_parser("builtin", help="print the path of a built-in model file")
    b.add_argument("name", nargs="?", default="milling", help="built-in model (default milling)")
    b.set_defaults(func=_cmd_builtin)
    return parser
