"""A sweep's [identify] step: a surrogate identified from each variant's results, validated.

    [identify]
    input = "Cobot.F_demand"              # or a list; the columns cosim identify reads
    output = "Task.M1_meas"
    method = "delay-dmdc"
    options = { dt = 0.01, delays = 50, period = "6", rank = 62 }   # cosim identify's options
    validation = "sysid_val"              # a scenario (name, or path relative to the sweep file)
    horizon = 0.5                         # s, cosim validate --horizon

What holds: the validation scenario runs once per sweep (DIR/validation/<id>/, resumed like
a variant); after each variant's run is done, `cosim identify` fits the model on its
results.csv into DIR/models/<id>.npz and `cosim validate` writes its figures on the
validation results to DIR/models/<id>.json; the row gets METRICS from it. The options are
checked as the command line checks them when the sweep file is loaded (ScenarioError
naming the sweep file and identify.<key>); a fit that fails is that variant's error.
"""
from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

from ..config import ScenarioError

METRICS = ("fit_1step", "fit_horizon", "fit_freerun", "model_states")
KEYS = {"input", "output", "method", "options", "validation", "horizon"}


@dataclass(frozen=True)
class Identify:
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    method: str
    options: tuple[str, ...]           # cosim identify's flags and values
    validation: Path                   # the validation scenario file
    horizon: float

    def identify_argv(self, results: str, model: str) -> list[str]:
        argv = ["identify", results, "--method", self.method, "--out", model, "--force", *self.options]
        for i in self.inputs:
            argv += ["--input", i]
        for o in self.outputs:
            argv += ["--output", o]
        return argv

    def validate_argv(self, model: str, results: str, json_out: str) -> list[str]:
        return ["validate", model, results, "--horizon", repr(self.horizon), "--json", json_out]


def _parse_args(argv: list[str]):
    """The CLI's arguments for argv; SystemExit's message (usage errors) as ValueError."""
    from ..cli import build_parser
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            return build_parser().parse_args(argv)
        except SystemExit:
            raise ValueError(err.getvalue().strip().splitlines()[-1] if err.getvalue().strip()
                             else "invalid options") from None


def parse(data: dict, sweep_file: Path) -> Identify:
    from ..config import _Table
    from ..identify import _check_options
    from .spec import _scenario_path
    t = _Table(data, sweep_file, "identify.")
    t.check_keys(KEYS)

    def names(k: str) -> tuple[str, ...]:
        v = t.get(k, (str, list), what="a column name or a list of them")
        v = [v] if isinstance(v, str) else v
        if not v or not all(isinstance(x, str) and x for x in v):
            raise t.error(k, "expected a column name or a list of them")
        return tuple(v)

    opts = t.table("options")
    flags: list[str] = []
    for k, v in opts.data.items():
        if isinstance(v, bool) or not isinstance(v, (int, float, str)):
            raise opts.error(k, f"expected a number or a string, got {v!r}")
        flags += [f"--{k.replace('_', '-')}", str(v)]
    validation = _scenario_path(sweep_file, t.get("validation", str, what="a scenario (a name or a path)"))
    if not validation.is_file():
        raise t.error("validation", f"no such scenario file: {validation}")
    horizon = t.get("horizon", float, 0.5)
    if not horizon > 0:
        raise t.error("horizon", f"expected a number of seconds > 0, got {horizon}")
    spec = Identify(names("input"), names("output"), t.get("method", str, what="a cosim identify --method"),
                    tuple(flags), validation, horizon)
    try:
        args = _parse_args(spec.identify_argv("results.csv", "model.npz"))
        _check_options(args)
    except ValueError as e:
        raise t.error("options", str(e).replace("cosim: error: cosim identify: ", "")) from None
    except ScenarioError as e:
        raise t.error("options", e.message) from None
    return spec


def identify_task(spec: Identify, results: str, validation: str, model: str) -> dict:
    """In a worker: identify from `results`, validate on `validation`; {figures} or {error}."""
    json_out = str(Path(model).with_suffix(".json"))
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            for argv in (spec.identify_argv(results, model), spec.validate_argv(model, validation, json_out)):
                args = _parse_args(argv)
                args.func(args)
        report = json.loads(Path(json_out).read_text())
    except ScenarioError as e:
        return {"error": f"identify: {e}"}
    except Exception as e:
        return {"error": f"identify: {type(e).__name__}: {e}"}
    return {"figures": figures(report)}


def figures(report: dict) -> dict:
    return {"fit_1step": report.get("fit_1step"), "fit_horizon": report.get("fit_horizon"),
            "fit_freerun": report.get("fit_freerun"), "model_states": report.get("states")}


def read_figures(model: Path) -> dict | None:
    """The figures a resumed sweep reuses, if that variant's validation was written."""
    try:
        return figures(json.loads(model.with_suffix(".json").read_text()))
    except (OSError, ValueError):
        return None
