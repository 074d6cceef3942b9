"""Compare two ``mpm compare --random ... --json`` outputs draw by draw.

``python tests/engine/compare_verdicts.py REFERENCE.json NEW.json`` prints every draw whose
flags, verdicts or reasons differ (detector by detector) and a count; exit 1 when flags or
verdicts differ. The references in ``tests/engine/reference/`` were recorded at 5235d47 with
``mpm compare --random 200 --random-seed S --detectors sensitivity --json --out-dir DIR``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


def differences(ref: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """One line per draw and field that differs (``flagged``, ``verdicts``, ``reasons``)."""
    lines = []
    by_index = {r["index"]: r for r in new["records"]}
    for old in ref["records"]:
        cur = by_index.get(old["index"])
        if cur is None:
            lines.append(f"draw {old['index']}: missing")
            continue
        for field in ("flagged", "verdicts", "reasons"):
            for det, value in old.get(field, {}).items():
                other = cur.get(field, {}).get(det)
                if value != other:
                    lines.append(f"draw {old['index']} {det} {field}: {value} -> {other}")
    return lines


def main() -> int:
    ref, new = (json.loads(Path(path).read_text()) for path in sys.argv[1:3])
    lines = differences(ref, new)
    print("\n".join(lines))
    hard = [ln for ln in lines if " reasons:" not in ln]
    print(
        f"{len(ref['records'])} draws: {len(hard)} flag/verdict differences, "
        f"{len(lines) - len(hard)} reason differences"
    )
    return 1 if hard else 0


if __name__ == "__main__":
    sys.exit(main())
