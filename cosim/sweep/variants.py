"""A sweep's variants resolved: each one a scenario file of its own, checked, keyed by a hash.

Contract:
* a variant's scenario file (`text`) is the sweep's scenario as its `base` with the
  variant's values written over it: [scenario] settings, [parameters], [shared]
  quantities and [components] swaps; every path in it is absolute, so it runs the same
  from anywhere: `cosim run DIR/variants/<id>.toml` is that variant alone;
* its id is a hash of its resolved inputs: that text, the contents of every file of the
  scenario's chain and system, and the sha256 of every FMU it loads; an edited
  scenario or a rebuilt FMU makes new ids, so a resumed sweep never reuses a run made
  from other inputs;
* `resolve` checks every variant as `cosim run` would before it steps (load_scenario,
  then the FMUs against their slots, cosim.execution.Master) and raises ScenarioError
  naming the sweep file and the sweep key of the value at fault; a fault of the
  scenario itself is named in its own file.
"""
from __future__ import annotations

import hashlib
import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..components import Component, file_sha256
from ..config import PATH_TYPE, Scenario, ScenarioError, load_scenario
from .spec import SweepSpec


@dataclass(frozen=True)
class Variant:
    id: str
    index: int                    # its place in the sweep's expansion
    values: dict[str, Any]        # varied name -> value, as the sweep file gives it
    text: str                     # its scenario file
    keymap: dict[str, str] = field(default_factory=dict, compare=False)   # its file's key -> the sweep key

    def blame(self, spec_file: Path, file: str, key: str) -> tuple[str, str]:
        """The (file, key) to name for a fault at `key` of this variant's scenario file: the
        sweep key that set the value; any other file's key as it is."""
        if Path(file).name == f"{self.id}.toml":
            for vkey, skey in self.keymap.items():
                if key == vkey or key.startswith((vkey + ".", vkey + "[")):
                    return str(spec_file), skey
            return str(spec_file), f"variant {self.index}: {key}"
        return file, key

    def sweep_error(self, spec_file: Path, file: str, key: str, message: str) -> str:
        return str(ScenarioError(*self.blame(spec_file, file, key), message))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)           # the shortest text that reads back as the same float
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)   # a TOML basic string
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML for {v!r}")


def _key(k: str) -> str:
    return json.dumps(k, ensure_ascii=False)


class _Resolver:
    """What resolving needs once per sweep: the base scenario, the FMUs' variables and hashes."""

    def __init__(self, spec: SweepSpec):
        self.spec = spec
        self.base = load_scenario(spec.scenario)
        self._fmus: dict[Path, Component] = {}
        self._hashes = {str(f): file_sha256(f) for f in self.base.files}

    def component(self, fmu: Path) -> Component:
        if fmu not in self._fmus:
            self._fmus[fmu] = Component(fmu.stem, fmu)      # reads the model description only
        return self._fmus[fmu]

    def swap(self, name: str, value: Any, key: str) -> dict:
        """The [components] entry of a swap: { fmu = absolute path[, step] }."""
        spec, base = self.spec, self.base
        if name not in base.components:
            raise ScenarioError(spec.path, key, f"{name!r} is neither a component of {base.name} "
                                                f"({', '.join(base.components)}) nor a setting "
                                                f"(one of {', '.join(_settings())}); a parameter is 'Component.variable'")
        entry = dict(value) if isinstance(value, dict) else {"fmu": value}
        if not isinstance(entry["fmu"], str) or not entry["fmu"]:
            raise ScenarioError(spec.path, key, f"a swap names an FMU (a name or a path to an .fmu file), "
                                                f"got {value!r}")
        text = entry["fmu"]
        if text.endswith(".fmu") or "/" in text:
            fmu = (spec.path.parent / text).resolve()
        else:
            fmu = base.components[name].fmu.parent / f"{text}.fmu"
        if not fmu.is_file():
            raise ScenarioError(spec.path, key, f"FMU file not found: {fmu}")
        entry["fmu"] = str(fmu)
        if "step" in entry:
            entry["step"] = float(entry["step"])
        return entry

    def is_path(self, fmu: Path, var: str) -> bool:
        v = self.component(fmu).variables.get(var)
        return v is not None and v.declared_type == PATH_TYPE

    def variant(self, index: int, values: dict[str, Any], sources: dict[str, str]) -> tuple[Variant, dict]:
        """The variant and its map: key in its scenario file -> the sweep key that set it."""
        spec, base = self.spec, self.base
        sections: dict[str, dict[str, Any]] = {"scenario": {}, "components": {}, "parameters": {}, "shared": {}}
        keymap: dict[str, str] = {}
        fmus = {n: c.fmu for n, c in base.components.items()}
        for name, value in values.items():
            if spec.kind(name) == "component":
                entry = self.swap(name, value, sources[name])
                sections["components"][name] = entry
                fmus[name] = Path(entry["fmu"])
                keymap[f"components.{name}"] = sources[name]
        for name, value in values.items():
            kind, key = spec.kind(name), sources[name]
            if kind == "setting":
                sections["scenario"][name] = value
                keymap[f"scenario.{name}"] = key
            elif kind == "shared":
                sections["shared"][name[len("shared."):]] = value
                keymap[f"shared.{name[len('shared.'):]}"] = key
            elif kind == "parameter":
                comp, var = name.split(".", 1)
                if (isinstance(value, str) and value and comp in fmus and not Path(value).is_absolute()
                        and self.is_path(fmus[comp], var)):
                    value = str((spec.path.parent / value).resolve())   # a file relative to the sweep file
                sections["parameters"][name] = value
                keymap[f"parameters.{name}"] = key
        lines = ["[scenario]", f"base = {_toml_value(str(base.path.resolve()))}", f"name = {_toml_value(base.name)}"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in sections["scenario"].items()]
        for section in ("components", "parameters", "shared"):
            if sections[section]:
                lines += ["", f"[{section}]"] + [f"{_key(k)} = {_toml_value(v)}" for k, v in sections[section].items()]
        body = "\n".join(lines) + "\n"
        h = hashlib.sha256(body.encode())       # what it runs; not the comment naming the sweep
        for f, digest in sorted(self._hashes.items()):
            h.update(f"{f}\0{digest}\0".encode())
        for n, fmu in sorted(fmus.items()):
            h.update(f"{n}\0{self.fmu_hash(fmu)}\0".encode())
        text = f"# variant {index} of the sweep {spec.path} (written by cosim sweep): {spec.name}\n" + body
        return Variant(h.hexdigest()[:16], index, dict(values), text, keymap), keymap

    def fmu_hash(self, fmu: Path) -> str:
        if str(fmu) not in self._hashes:
            self._hashes[str(fmu)] = file_sha256(fmu)
        return self._hashes[str(fmu)]


def _settings() -> tuple[str, ...]:
    from .spec import SETTINGS
    return SETTINGS


def resolve(spec: SweepSpec) -> list[Variant]:
    """Every variant of the sweep, checked (see the module's contract)."""
    from ..execution import Master
    r = _Resolver(spec)
    out: list[Variant] = []
    seen: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="cosim-sweep-check-") as tmp:
        for j, (values, sources) in enumerate(zip(spec.variants, spec.sources, strict=True)):
            v, _ = r.variant(j, values, sources)
            if v.id in seen:
                raise ScenarioError(spec.path, "", f"variants {seen[v.id]} and {j} resolve to the same run "
                                                   f"({values})")
            seen[v.id] = j
            file = Path(tmp) / f"{v.id}.toml"
            file.write_text(v.text)
            try:
                scenario = load_scenario(file)
                Master(scenario).close()     # the FMUs against their slots, the parameters against the FMUs
            except ScenarioError as e:
                raise ScenarioError(*v.blame(spec.path, e.file, e.key), f"{e.message} (variant {j})") from None
            out.append(v)
    return out


def fmu_hashes(scenario: Scenario) -> dict[str, str]:
    """Component -> sha256 of its FMU (as summary.json has them)."""
    return {name: file_sha256(c.fmu) for name, c in scenario.components.items()}
