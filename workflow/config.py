"""Case files: one source of truth for every parameter.

``cases/defaults.toml`` declares every key as an inline table ``{default, unit, doc, bounds}``;
``cases/<name>.toml`` overlays plain values; ``key=value`` overrides (``SET=`` in make) come last.
Everything is validated before any solver starts: an unknown key, a wrong type or a value outside its
bounds raises :class:`CaseError` whose message names the key, the value and what is allowed.
Nothing is clamped. ``case.settings`` holds the same values as typed, frozen objects, one per section
(``case.settings.flow.h_closed_fraction``; lists become tuples); adapters receive those sections,
never the case itself.

Presets: ``scene.preset = "<name>"`` (``PRESET=<name>`` in make) lays ``cases/presets/<name>.toml``, plain
values of the numerical sections only (PRESET_SECTIONS), over the case file and under the overrides:
defaults < case file < preset < ``key=value``. The name must be a file there; the resolved values (not
the name) make the case (case_hash).
"""
from __future__ import annotations

import copy
import functools
import math
import re
import tomllib
from dataclasses import dataclass, make_dataclass
from pathlib import Path
from typing import Any

from adapters.network import FACES

CASES_DIR = Path(__file__).resolve().parent.parent / "cases"
DEFAULTS_FILE = CASES_DIR / "defaults.toml"
PRESETS_DIR = CASES_DIR / "presets"
# a preset trades accuracy for time: it may set the numerical settings, never the scene, the material,
# the microstructure or where and how results are written
PRESET_SECTIONS = ("mechanics", "coupling", "flow", "watchdog")
_SPEC_KEYS = {"default", "unit", "doc", "min", "max", "gt", "lt", "choices", "len"}


class CaseError(ValueError):
    """A case file or override that cannot run; the message is one line for the user."""


@dataclass(frozen=True)
class Field:
    section: str
    name: str
    default: Any
    unit: str = ""
    doc: str = ""
    min: float | None = None
    max: float | None = None
    gt: float | None = None
    lt: float | None = None
    choices: tuple | None = None
    length: int | None = None

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}"

    def allowed(self) -> str:
        text = self.bounds()
        return f"{_kind(self.default)}{' ' + text if text else ''}"

    def bounds(self) -> str:
        """The bounds and choices in words, without the kind ("> 0 and < 1")."""
        parts = []
        if self.choices is not None:
            parts.append("one of " + ", ".join(repr(c) for c in self.choices))
        if self.gt is not None:
            parts.append(f"> {self.gt:g}")
        if self.min is not None:
            parts.append(f">= {self.min:g}")
        if self.lt is not None:
            parts.append(f"< {self.lt:g}")
        if self.max is not None:
            parts.append(f"<= {self.max:g}")
        return " and ".join(parts)

    def check(self, value: Any) -> Any:
        """Return the value (ints widened to floats where a float is declared) or raise CaseError."""
        where = f"{self.key} = {value!r}"
        if isinstance(self.default, list):
            if not isinstance(value, list):
                elem = _kind(self.default[0]) if self.default else ("string" if self.choices else "number")
                raise CaseError(f"{where}: expected a list of {elem}s{' ' + self.bounds() if self.bounds() else ''}")
            if self.length is not None and len(value) != self.length:
                raise CaseError(f"{where}: expected {self.length} entries, got {len(value)}")
            elem = self.default[0] if self.default else (0.0 if self.choices is None else "")
            return [self._scalar(v, elem, where) for v in value]
        return self._scalar(value, self.default, where)

    def _b(self) -> str:
        return " " + self.bounds() if self.bounds() else ""

    def _scalar(self, value: Any, like: Any, where: str) -> Any:
        if isinstance(like, bool):
            if not isinstance(value, bool):
                raise CaseError(f"{where}: expected true or false")
        elif isinstance(like, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise CaseError(f"{where}: expected an integer{self._b()}")
        elif isinstance(like, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise CaseError(f"{where}: expected a number{self._b()}")
            value = float(value)
            if not math.isfinite(value):
                raise CaseError(f"{where}: expected a finite number{self._b()}")
        elif isinstance(like, str):
            if not isinstance(value, str):
                raise CaseError(f"{where}: expected a string{self._b()}")
        if self.choices is not None and value not in self.choices:
            raise CaseError(f"{where}: allowed values are {', '.join(repr(c) for c in self.choices)}")
        if not isinstance(value, (bool, str)):
            bad = ((self.gt is not None and not value > self.gt)
                   or (self.lt is not None and not value < self.lt)
                   or (self.min is not None and not value >= self.min)
                   or (self.max is not None and not value <= self.max))
            if bad:
                raise CaseError(f"{where}: out of range, allowed {self.allowed()}")
        return value


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, int):
        return "integer"
    if isinstance(v, float):
        return "number"
    if isinstance(v, str):
        return "string"
    if isinstance(v, list):
        return "list"
    return type(v).__name__


def load_schema(path: Path = DEFAULTS_FILE) -> dict[str, dict[str, Field]]:
    raw = tomllib.loads(path.read_text())
    schema: dict[str, dict[str, Field]] = {}
    for section, fields in raw.items():
        schema[section] = {}
        for name, spec in fields.items():
            extra = set(spec) - _SPEC_KEYS
            if extra or "default" not in spec:
                raise CaseError(f"defaults.toml: {section}.{name} has a malformed spec {spec!r}")
            schema[section][name] = Field(
                section, name, spec["default"], spec.get("unit", ""), spec.get("doc", ""),
                spec.get("min"), spec.get("max"), spec.get("gt"), spec.get("lt"),
                tuple(spec["choices"]) if "choices" in spec else None, spec.get("len"))
    return schema


class Case(dict):
    """Validated parameters: ``case["flow"]["solver"]``; ``case.name`` is the case file's stem."""

    name: str = "case"

    def get_key(self, dotted: str) -> Any:
        section, name = dotted.split(".", 1)
        return self[section][name]

    @property
    def settings(self):
        """The case as frozen typed settings, one dataclass per section (:func:`settings_type`):
        ``case.settings.coupling.rel_tol``. Built from the values as they are now."""
        sections = {s: settings_type(s, tuple((k, _field_type(v)) for k, v in fields.items()))(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}) for s, fields in self.items()}
        return settings_type("case", tuple((s, type(v)) for s, v in sections.items()))(**sections)


def _field_type(value: Any) -> type:
    return tuple if isinstance(value, list) else type(value)


@functools.cache
def settings_type(section: str, fields: tuple) -> type:
    """The frozen dataclass of a section (``FlowSettings`` for [flow], fields and types as in
    defaults.toml) or, for ``section = "case"``, of the whole case (one field per section)."""
    return make_dataclass("".join(w.title() for w in section.split("_")) + "Settings", list(fields), frozen=True)


def parse_override(text: str) -> tuple[str, Any]:
    """``section.key=value`` with a TOML value; a bare word is taken as a string."""
    if "=" not in text:
        raise CaseError(f"override {text!r}: expected section.key=value")
    key, value = text.split("=", 1)
    key, value = key.strip(), value.strip()
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError as exc:
        if value[:1] in "[{\"'" and value:
            raise CaseError(f"{key} = {value}: not a valid TOML value ({exc})") from None
        parsed = value
    return key, parsed


_OVERRIDE_START = re.compile(r"\s+(?=[A-Za-z_][A-Za-z0-9_]*\.[A-Za-z0-9_]+\s*=)")


def split_overrides(items) -> list[str]:
    """``section.key=value`` items from command-line words: a value may hold spaces or quotes (the shell
    and make split ``geometry.box=[3e-4, 3e-4, 3e-4]`` into three words); a new item starts only at a
    word that begins with ``section.key=``."""
    text = " ".join(items).strip()
    return [t for t in _OVERRIDE_START.split(text) if t] if text else []


def build_case(values: dict, overrides: list[str] | tuple = (), name: str = "case",
               schema: dict | None = None) -> Case:
    schema = schema or load_schema()
    merged: dict[str, dict[str, Any]] = {s: {} for s in schema}
    layers = [values]
    for text in overrides:
        key, value = parse_override(text)
        if "." not in key:
            raise CaseError(f"override {key!r}: expected section.key, sections are {', '.join(schema)}")
        section, field = key.split(".", 1)
        layers.append({section: {field: value}})
    preset = None
    for layer in layers:                          # the last layer that names a preset decides
        scene = layer.get("scene")
        if isinstance(scene, dict) and "preset" in scene:
            preset = scene["preset"]
    if preset:
        layers.insert(1, load_preset(preset))
    for layer in layers:
        for section, fields in layer.items():
            if section not in schema:
                raise CaseError(f"unknown section [{section}]: allowed sections are {', '.join(schema)}")
            if not isinstance(fields, dict):
                raise CaseError(f"[{section}] must be a table of keys")
            for field, value in fields.items():
                if field not in schema[section]:
                    raise CaseError(f"unknown key {section}.{field}: allowed keys in [{section}] are "
                                    f"{', '.join(schema[section])}")
                merged[section][field] = schema[section][field].check(value)
    case = Case()
    for section, fields in schema.items():
        case[section] = {n: copy.deepcopy(merged[section].get(n, f.default)) for n, f in fields.items()}
    case.name = name
    _resolve_choices(case)
    _check_consistency(case)
    from .guards import check_output_directory, check_semantics
    check_output_directory(values.get("output", {}).get("directory") if isinstance(values.get("output"), dict) else None,
                           case["output"]["directory"])
    check_semantics(case)
    return case


# mechanics.solver = "auto": the solver each grain model runs on unless the case names one. YADE's bonded
# DEM costs ~7 h to fracture at 100 grains (2000-4000 steps per increment for 2-1%), its static
# reference ~3-6 min for the same model (docs/deformation.md)
AUTO_MECHANICS_SOLVER = {"lumped": "yade", "bonded": "reference"}


def _resolve_choices(case: Case) -> None:
    """Replace the ``auto`` choices that depend on other keys by what they stand for, so that every check
    after this and the run's record see the solver that runs."""
    mech = case["mechanics"]
    if mech["solver"] == "auto":
        mech["solver"] = AUTO_MECHANICS_SOLVER[mech["grain_model"]]


def _check_consistency(case: Case) -> None:
    mat = case["material"]
    if not mat["T_eut"] < mat["T_m"] + mat["m_l"] * mat["C0"]:
        raise CaseError(f"material.T_eut = {mat['T_eut']!r}: must lie below the liquidus temperature "
                        f"T_m + m_l*C0 = {mat['T_m'] + mat['m_l'] * mat['C0']:g} K")
    if not mat["C_eut"] > mat["C0"]:
        raise CaseError(f"material.C_eut = {mat['C_eut']!r}: must exceed C0 = {mat['C0']!r}")
    mech, cp = case["mechanics"], case["coupling"]
    if mech["grain_model"] == "bonded":
        from adapters.mechanics.bonded import cubic_lattice_error
        geo = case["geometry"]
        # the Voronoi cells tile the box: their mean volume is the box's over the grains
        why = cubic_lattice_error(geo["box"], math.prod(geo["box"]) / geo["n_grains"], mech["sub_particles"])
        if why:
            raise CaseError(f"geometry.box = {list(geo['box'])!r}: {why}")
    if mech["member_axis"] != "lattice" and (mech["grain_model"] != "bonded" or mech["solver"] != "reference"):
        raise CaseError(f"mechanics.member_axis = {mech['member_axis']!r}: the bonded model's static reference only "
                        f"(mechanics.grain_model = 'bonded', mechanics.solver = 'reference'; YADE's members act along "
                        f"their centre line, the lumped model's lie on the facet normal), allowed value is 'lattice'")
    if mech["grain_model"] != "lumped" and cp["scheme"] == "monolithic":
        raise CaseError(f"mechanics.grain_model = {mech['grain_model']!r}: coupling.scheme = 'monolithic' implements "
                        f"the lumped grain model only, allowed value is 'lumped'")
    if case["flow"]["closed_channels"] == "film" and not case["flow"]["h_closed_fraction"] > 0:
        raise CaseError(f"flow.h_closed_fraction = {case['flow']['h_closed_fraction']!r}: must be > 0 with "
                        f"flow.closed_channels = 'film' (the film's conductance), or use 'dry'")
    if mech["stepping"] == "equilibrium":
        if mech["grain_model"] != "lumped":
            raise CaseError(f"mechanics.stepping = 'equilibrium': implemented and measured for the lumped grain model "
                            f"only (mechanics.grain_model = {mech['grain_model']!r}), allowed value is 'fixed'")
        if mech["settle_steps"] < mech["equilibrium_check_steps"]:
            raise CaseError(f"mechanics.settle_steps = {mech['settle_steps']!r}: equilibrium stepping steps on after the "
                            f"ramp for at most settle_steps, allowed >= mechanics.equilibrium_check_steps = "
                            f"{mech['equilibrium_check_steps']!r}")
    if cp["reuse_across_tears"] and (cp["acceleration"] != "iqn-ils" or cp["scheme"] != "partitioned"):
        raise CaseError(f"coupling.reuse_across_tears = true: carries the partitioned loop's IQN-ILS secant columns, "
                        f"allowed with coupling.scheme = 'partitioned' and coupling.acceleration = 'iqn-ils' only "
                        f"(got {cp['scheme']!r}, {cp['acceleration']!r})")
    size = case["flow"]["mesh_size"]
    if 0.0 < size < 0.05:
        raise CaseError(f"flow.mesh_size = {size!r}: allowed 0 (the centroid fan) or a number >= 0.05 and <= 4")
    eff = case["effects"]
    if eff["shrinkage"] and not (eff["solidification"] and eff["flow"]):
        raise CaseError("effects.shrinkage = true: the 2 beta v* source needs effects.solidification = true (v* is the "
                        "speed of the cooling) and effects.flow = true")
    kind = case["scene"]["kind"]
    if kind == "tensile" and eff["solidification"]:
        if eff["flow"] and case["coupling"]["scheme"] != "partitioned":
            raise CaseError(f"coupling.scheme = {case['coupling']['scheme']!r}: solidification during the test "
                            f"(effects.solidification) is implemented in the partitioned loop only, allowed value "
                            f"is 'partitioned'")
        if mech["grain_model"] != "lumped":
            raise CaseError(f"mechanics.grain_model = {mech['grain_model']!r}: solidification during the test "
                            f"(effects.solidification) is implemented for the lumped grain model only, allowed "
                            f"value is 'lumped'")
    if kind == "feeding":
        if case["flow"]["closed_channels"] != "dry":
            raise CaseError(f"flow.closed_channels = {case['flow']['closed_channels']!r}: the feeding scene's channels "
                            f"close by solidifying (their liquid has become solid), allowed value is 'dry'")
        bc = [case["flow"][f"bc_{f}"] for f in FACES]
        if bc.count("pressure") != 1 or bc.count("flux") != 0:
            raise CaseError("scene.kind = 'feeding': needs one face with flow.bc_* = 'pressure' (the fed face) and "
                            "every other face 'closed'")
        if not case["feeding"]["end_gs"] > case["solidification"]["target_gs"]:
            raise CaseError(f"feeding.end_gs = {case['feeding']['end_gs']!r}: must exceed solidification.target_gs = "
                            f"{case['solidification']['target_gs']!r} (the g_s the cooling starts from)")
    if kind == "permeability":
        faces = [f for f in FACES if case["flow"][f"bc_{f}"] == "pressure"]
        fluxes = [f for f in FACES if case["flow"][f"bc_{f}"] == "flux"]
        if not faces or not fluxes:
            raise CaseError("scene.kind = 'permeability': needs one face with flow.bc_* = 'pressure' and one "
                            "with 'flux'")
        if case["flow"]["bc_" + case["flow"]["flux_face"]] != "flux":
            raise CaseError(f"flow.flux_face = {case['flow']['flux_face']!r}: that face must have "
                            f"flow.bc_{case['flow']['flux_face']} = 'flux'")



def presets() -> list[str]:
    """The preset names: the stems of cases/presets/*.toml."""
    return sorted(p.stem for p in PRESETS_DIR.glob("*.toml"))


def load_preset(name: Any) -> dict:
    """The values of cases/presets/<name>.toml; CaseError (one line) for an unknown name or a preset that
    sets anything outside PRESET_SECTIONS. Keys and values are validated with the case they join."""
    if not isinstance(name, str) or name not in presets():
        raise CaseError(f"scene.preset = {name!r}: allowed values are {', '.join(map(repr, presets()))} "
                        f"(the files in cases/presets/), or '' for none")
    path = PRESETS_DIR / f"{name}.toml"
    try:
        values = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"cases/presets/{path.name}: not valid TOML ({exc})") from None
    for section in values:
        if section not in PRESET_SECTIONS:
            raise CaseError(f"cases/presets/{path.name}: sets [{section}]; a preset holds numerical settings only, "
                            f"allowed sections are {', '.join(PRESET_SECTIONS)}")
    return values


def load_case(name_or_path: str | Path, overrides: list[str] | tuple = ()) -> Case:
    from .rundir import check_name
    path = Path(name_or_path)
    if path.suffix != ".toml":
        why = check_name(str(name_or_path))
        if why is not None:
            raise CaseError(f"case {str(name_or_path)!r}: {why} (or give the path of a .toml file)")
        path = CASES_DIR / f"{name_or_path}.toml"
    elif (why := check_name(path.stem)) is not None:
        raise CaseError(f"case file {str(name_or_path)!r}: its name {path.stem!r} names the result folder, {why}")
    if not path.is_file():
        known = sorted(p.stem for p in CASES_DIR.glob("*.toml") if p.stem != "defaults")
        raise CaseError(f"case {str(name_or_path)!r} not found: known cases are {', '.join(known)}")
    try:
        values = tomllib.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise CaseError(f"{path.name}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}); "
                        f"case files are UTF-8 TOML") from None
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{path.name}: not valid TOML ({exc})") from None
    return build_case(values, overrides, name=path.stem)


def case_hash(case: Case) -> str:
    """Identity of a resolved case: sha256 (16 hex digits) of its name and every value, less the [sweep]
    and [accuracy] tables, output.directory and output.keep_previous, which say how and where a run is
    made and kept, not what it computes, and less scene.preset, whose values are already among the
    resolved ones."""
    import hashlib
    import json
    data = {s: v for s, v in case.items() if s not in ("sweep", "accuracy")}
    data["output"] = {k: v for k, v in data["output"].items() if k not in ("directory", "keep_previous")}
    data["scene"] = {k: v for k, v in data["scene"].items() if k != "preset"}
    text = json.dumps({"name": case.name, "case": data}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
