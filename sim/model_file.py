"""The model file: a controller's model, operating point and limits in one document.

A site describes the model its MPC runs in this file (JSON or TOML, format
``mpm-model`` version 1); the monitor reads it instead of a model announced by our
simulator, and the gate writes an approved model back in the same format. Element
``gij`` maps MV ``j`` to CV ``i`` as ``k / (s + a) * exp(-th s)``, given either as
``k``/``a``/``th`` or as ``gain``/``time_constant``/``delay`` (``k = gain / time_constant``,
``a = 1 / time_constant``), in the file's ``time_unit``; an integrating element has
``a = 0`` or a small pole. Internally time is in hours.

The plain model JSON that ``mpm identify --json`` writes (``sample_time_h``, ``cv``,
``mv``, ``elements``) is read too, without operating point or limits.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from monitor.errors import ConfigError
from monitor.tomlcheck import read_text
from sim.model import Element, ModelMatrix
from sim.operating_point import OperatingPoint

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MAX_SIZE",
    "TIME_UNITS_H",
    "ModelFile",
    "MpcWeights",
    "builtin_model_path",
    "element_names",
    "model_file_dict",
    "read_model_file",
    "write_model_file",
]

FORMAT = "mpm-model"
FORMAT_VERSION = 1
MAX_SIZE = 6
"""Most CVs or MVs a model file may have (element names carry one digit per index)."""
TIME_UNITS_H: Mapping[str, float] = {"h": 1.0, "min": 1.0 / 60.0, "s": 1.0 / 3600.0}
"""Length of each accepted ``time_unit`` in hours."""

_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")
_TOP_KEYS = {
    "format",
    "format_version",
    "plant",
    "description",
    "version",
    "sample_time_s",
    "time_unit",
    "cvs",
    "mvs",
    "elements",
    "approval",
}


WEIGHT_KEYS = {"cvs": ("weight",), "mvs": ("move_weight", "target_weight")}
"""Optional MPC weights per signal (in the signal's unit), and their defaults below."""
DEFAULT_WEIGHTS = {"weight": 1.0, "move_weight": 3.0, "target_weight": 0.01}
MAX_WEIGHT = 1e12


@dataclass(frozen=True)
class MpcWeights:
    """The controller's weights for this model, one per CV (``wy``) or MV (``wdu``,
    ``wu``): the file's ``weight``, ``move_weight``, ``target_weight``, else defaults."""

    wy: tuple[float, ...]
    wdu: tuple[float, ...]
    wu: tuple[float, ...]


@dataclass(frozen=True)
class ModelFile:
    """What a model file holds: the model, and (for a full file) its operating point.

    ``operating_point`` is ``None`` only for a plain model JSON; ``approval`` is the
    record an exported approved model carries beside it (proposal, evidence, signature).
    """

    model: ModelMatrix
    operating_point: OperatingPoint | None
    plant: str = ""
    description: str = ""
    approval: Mapping[str, Any] = field(default_factory=dict)
    weights: MpcWeights | None = None

    def mpc_weights(self) -> MpcWeights:
        """The file's weights, or the defaults sized to its CVs and MVs."""
        if self.weights is not None:
            return self.weights
        n_cv, n_mv = self.model.shape
        d = DEFAULT_WEIGHTS
        return MpcWeights(
            (d["weight"],) * n_cv, (d["move_weight"],) * n_mv, (d["target_weight"],) * n_mv
        )


def element_names(n_cv: int, n_mv: int) -> tuple[str, ...]:
    """Element names ``g11 .. g{n_cv}{n_mv}`` row by row."""
    return tuple(f"g{i + 1}{j + 1}" for i in range(n_cv) for j in range(n_mv))


def builtin_model_path(name: str = "milling") -> Path:
    """The path of a model file shipped with the package (``milling``: the paper's)."""
    path = Path(__file__).with_name("models") / f"{name}.toml"
    if not path.is_file():
        raise ConfigError(f"no built-in model {name!r}")
    return path


class _Reader:
    """Checks one decoded document; every error names the file and the key."""

    def __init__(self, path: str, data: Any) -> None:
        self.path = path
        if not isinstance(data, dict):
            self.fail("", "the file must hold a table/object")
        self.data: dict[str, Any] = data

    def fail(self, key: str, problem: str) -> NoReturn:
        where = f"{self.path}: {key}: " if key else f"{self.path}: "
        raise ConfigError(where + problem)

    def number(self, table: Mapping[str, Any], key: str, where: str) -> float:
        value = table.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(where, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            self.fail(where, f"must be finite, got {value!r}")
        return float(value)

    def text(self, table: Mapping[str, Any], key: str, where: str, default: str = "") -> str:
        value = table.get(key, default)
        if not isinstance(value, str):
            self.fail(where, f"expected a string, got {value!r}")
        return value

    def signals(self, key: str, centre: str) -> list[dict[str, Any]]:
        rows = self.data.get(key)
        if not isinstance(rows, list) or not 1 <= len(rows) <= MAX_SIZE:
            self.fail(key, f"expected a list of 1 to {MAX_SIZE} tables")
        out = []
        for n, row in enumerate(rows):
            where = f"{key}[{n}]"
            if not isinstance(row, dict):
                self.fail(where, "expected a table")
            unknown = set(row) - {"name", "unit", centre, "min", "max", *WEIGHT_KEYS[key]}
            if unknown:
                self.fail(f"{where}.{sorted(unknown)[0]}", "unknown key")
            name = self.text(row, "name", f"{where}.name")
            if not _NAME.fullmatch(name):
                self.fail(
                    f"{where}.name", f"{name!r} is not a name (letter, then letters/digits/_)"
                )
            lo = self.number(row, "min", f"{where}.min")
            hi = self.number(row, "max", f"{where}.max")
            mid = self.number(row, centre, f"{where}.{centre}")
            if not lo <= mid <= hi:
                self.fail(where, f"needs min <= {centre} <= max, got {lo} <= {mid} <= {hi}")
            weights = {}
            for w in WEIGHT_KEYS[key]:
                weights[w] = self.number(row, w, f"{where}.{w}") if w in row else DEFAULT_WEIGHTS[w]
                if not 0.0 <= weights[w] <= MAX_WEIGHT:
                    self.fail(f"{where}.{w}", f"expected 0 to {MAX_WEIGHT:g}, got {weights[w]}")
            out.append(
                {"name": name, "unit": self.text(row, "unit", f"{where}.unit"), "lo": lo}
                | {"hi": hi, "mid": mid}
                | weights
            )
        if key == "mvs" and not any(r["move_weight"] for r in out):
            self.fail(f"{key}[0].move_weight", "at least one MV-move weight must be > 0")
        return out

    def element(self, name: str, raw: Any, unit_h: float) -> Element:
        where = f"elements.{name}"
        if not isinstance(raw, dict):
            self.fail(where, "expected a table")
        keys = set(raw)
        if keys <= {"k", "a", "th"} and {"k", "a"} <= keys:
            k = self.number(raw, "k", f"{where}.k")
            a = self.number(raw, "a", f"{where}.a")
        elif keys <= {"gain", "time_constant", "delay"} and {"gain", "time_constant"} <= keys:
            gain = self.number(raw, "gain", f"{where}.gain")
            tc = self.number(raw, "time_constant", f"{where}.time_constant")
            if tc <= 0:
                self.fail(f"{where}.time_constant", f"must be > 0, got {tc}")
            k, a = gain / tc, 1.0 / tc
        else:
            self.fail(where, "give k, a (and th), or gain, time_constant (and delay)")
        delay_key = "th" if "k" in raw else "delay"
        th = self.number(raw, delay_key, f"{where}.{delay_key}") if delay_key in raw else 0.0
        try:
            # k is CV unit per (MV unit * time unit), a is 1/time unit, th is in time units.
            return Element(k=k / unit_h, a=a / unit_h, th=th * unit_h)
        except ValueError as err:
            self.fail(where, str(err))

    def full(self) -> ModelFile:
        d = self.data
        unknown = set(d) - _TOP_KEYS
        if unknown:
            self.fail(sorted(unknown)[0], "unknown key")
        if d.get("format_version") != FORMAT_VERSION:
            self.fail(
                "format_version", f"expected {FORMAT_VERSION}, got {d.get('format_version')!r}"
            )
        unit = self.text(d, "time_unit", "time_unit", "h")
        if unit not in TIME_UNITS_H:
            self.fail("time_unit", f"expected one of {', '.join(TIME_UNITS_H)}, got {unit!r}")
        sample_s = self.number(d, "sample_time_s", "sample_time_s")
        if not 0.01 <= sample_s <= 3600.0:
            self.fail("sample_time_s", f"expected 0.01 to 3600 s, got {sample_s}")
        version = d.get("version", 1)
        if isinstance(version, bool) or not isinstance(version, int) or version < 1:
            self.fail("version", f"expected a positive integer, got {version!r}")
        cvs, mvs = self.signals("cvs", "y0"), self.signals("mvs", "u0")
        names = [s["name"] for s in cvs + mvs]
        if len(set(names)) != len(names):
            self.fail("cvs/mvs", f"signal names must be unique, got {', '.join(names)}")
        elements = d.get("elements")
        if not isinstance(elements, dict):
            self.fail("elements", "expected a table of g11, g12, ...")
        expected = element_names(len(cvs), len(mvs))
        extra = sorted(set(elements) - set(expected))
        if extra:
            self.fail(f"elements.{extra[0]}", f"not an element of a {len(cvs)}x{len(mvs)} model")
        missing = [n for n in expected if n not in elements]
        if missing:
            self.fail(f"elements.{missing[0]}", "missing (every element is given; k = 0 for none)")
        unit_h = TIME_UNITS_H[unit]
        rows = tuple(
            tuple(
                self.element(f"g{i + 1}{j + 1}", elements[f"g{i + 1}{j + 1}"], unit_h)
                for j in range(len(mvs))
            )
            for i in range(len(cvs))
        )
        approval = d.get("approval", {})
        if not isinstance(approval, dict):
            self.fail("approval", "expected a table")
        model = ModelMatrix(
            elements=rows,
            cv_names=tuple(s["name"] for s in cvs),
            mv_names=tuple(s["name"] for s in mvs),
            cv_units={s["name"]: s["unit"] for s in cvs},
            mv_units={s["name"]: s["unit"] for s in mvs},
            sample_time_h=sample_s / 3600.0,
            version=version,
        )

        def arr(rows: Sequence[dict[str, Any]], key: str) -> np.ndarray:
            return np.array([r[key] for r in rows], dtype=np.float64)

        op = OperatingPoint(
            u0=arr(mvs, "mid"),
            u_min=arr(mvs, "lo"),
            u_max=arr(mvs, "hi"),
            y0=arr(cvs, "mid"),
            y_min=arr(cvs, "lo"),
            y_max=arr(cvs, "hi"),
        )
        return ModelFile(
            model=model,
            operating_point=op,
            plant=self.text(d, "plant", "plant"),
            description=self.text(d, "description", "description"),
            approval=approval,
            weights=MpcWeights(
                tuple(r["weight"] for r in cvs),
                tuple(r["move_weight"] for r in mvs),
                tuple(r["target_weight"] for r in mvs),
            ),
        )

    def plain(self) -> ModelFile:
        d = self.data
        cvs, mvs = d.get("cv"), d.get("mv")
        for key, names in (("cv", cvs), ("mv", mvs)):
            if not isinstance(names, list) or not 1 <= len(names) <= MAX_SIZE:
                self.fail(key, f"expected a list of 1 to {MAX_SIZE} names")
            if not all(isinstance(n, str) and _NAME.fullmatch(n) for n in names):
                self.fail(key, f"expected signal names, got {names!r}")
        assert isinstance(cvs, list) and isinstance(mvs, list)
        elements = d.get("elements")
        if not isinstance(elements, dict):
            self.fail("elements", "expected a table of g11, g12, ...")
        rows = []
        for i in range(len(cvs)):
            row = []
            for j in range(len(mvs)):
                name = f"g{i + 1}{j + 1}"
                raw = elements.get(name)
                if not isinstance(raw, dict):
                    self.fail(f"elements.{name}", "missing")
                # identify --json adds se/rms beside k/a/th; only the parameters count.
                params = {p: raw[p] for p in ("k", "a", "th") if p in raw}
                row.append(self.element(name, params, 1.0))
            rows.append(tuple(row))
        units = {"cv_units": cvs, "mv_units": mvs}
        unit_maps = {}
        for key, names in units.items():
            given = d.get(key, {})
            if not isinstance(given, dict):
                self.fail(key, "expected a table of name = unit")
            unit_maps[key] = {n: str(given.get(n, "")) for n in names}
        sample_h = self.number(d, "sample_time_h", "sample_time_h")
        if not 0.01 / 3600 <= sample_h <= 1.0:
            self.fail("sample_time_h", f"expected 0.01 s to 1 h, got {sample_h} h")
        return ModelFile(
            model=ModelMatrix(
                elements=tuple(rows),
                cv_names=tuple(cvs),
                mv_names=tuple(mvs),
                cv_units=unit_maps["cv_units"],
                mv_units=unit_maps["mv_units"],
                sample_time_h=sample_h,
                version=int(d.get("version", 1)),
            ),
            operating_point=None,
        )


def read_model_file(path: Path | str) -> ModelFile:
    """Read and check a model file (``.json`` or ``.toml``).

    Raises
    ------
    ConfigError
        One line naming the file and the key, for any problem.
    """
    text = read_text(path)
    name = str(path)
    try:
        data = tomllib.loads(text) if name.endswith(".toml") else json.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{name}: not valid TOML: {err}") from err
    except json.JSONDecodeError as err:
        raise ConfigError(
            f"{name}: not valid JSON: line {err.lineno} column {err.colno}: {err.msg}"
        ) from err
    reader = _Reader(name, data)
    if "format" not in reader.data:
        return reader.plain()
    if reader.data["format"] != FORMAT:
        reader.fail("format", f"expected {FORMAT!r}, got {reader.data['format']!r}")
    return reader.full()


def model_file_dict(
    model: ModelMatrix,
    operating_point: OperatingPoint,
    *,
    plant: str = "",
    description: str = "",
    approval: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The document of a full model file (time in hours, sample time in seconds)."""
    op = operating_point
    cvs = [
        {"name": c, "unit": model.cv_units.get(c, ""), "y0": float(op.y0[i])}
        | {"min": float(op.y_min[i]), "max": float(op.y_max[i])}
        for i, c in enumerate(model.cv_names)
    ]
    mvs = [
        {"name": m, "unit": model.mv_units.get(m, ""), "u0": float(op.u0[j])}
        | {"min": float(op.u_min[j]), "max": float(op.u_max[j])}
        for j, m in enumerate(model.mv_names)
    ]
    doc: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "plant": plant,
        "description": description,
        "version": model.version,
        "sample_time_s": model.sample_time_h * 3600.0,
        "time_unit": "h",
        "cvs": cvs,
        "mvs": mvs,
        "elements": {
            f"g{i + 1}{j + 1}": e.as_dict()
            for i, row in enumerate(model.elements)
            for j, e in enumerate(row)
        },
    }
    if approval:
        doc["approval"] = dict(approval)
    return doc


def write_model_file(path: Path | str, document: Mapping[str, Any]) -> Path:
    """Write a model-file document as JSON, checked by reading it back."""
    out = Path(path)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(document, indent=2) + "\n")
    try:
        read_model_file(tmp)
    except ConfigError:
        tmp.unlink()
        raise
    tmp.replace(out)
    return out
